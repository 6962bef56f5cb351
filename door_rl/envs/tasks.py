"""The two door tasks: DoorReach (the paper's RL task) and DoorOpen (the whole manipulation).

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import jax.numpy as jnp

from door_rl.envs import observation, rewards
from door_rl.envs.door_env import DoorEnv
from door_rl.robot.kinematics import normalize_joint_angles
from door_rl.robot.scene_model import planar_from_world


class DoorReach(DoorEnv):
    """Bring the gripper to the grasp point (3/4 of the lever from its pivot) and close on the handle.

    The platform is parked (welded) at a randomized pose in front of a randomized door. Goal-
    conditioned: `info["desired_goal"]` is the handle's grasp point and `info["achieved_goal"]`
    the gripper's, both in the world frame. Success: distance under `success_distance_m` with the
    fingers closed on the lever. Action (7, in [-1, 1]): increments of the six joint targets
    (scaled by `joint_step_rad`) and the gripper (-1 closed, +1 open).
    """

    mobile_base = False
    layout_fields = observation.REACH_FIELDS

    def _observe(self, data, info):
        return self.obs_layout.flatten(self._common_obs(data, info))

    def _reward_terms(self, data, info, action, prev_q_target) -> dict:
        q_norm = normalize_joint_angles(data.qpos[self.arm_qpos], self.q_lo, self.q_hi)
        return self.goal_reward_terms(
            info["achieved_goal"], info["desired_goal"],
            {"fingers_closed": info["fingers_closed"], "collision": info["collision"],
             "q_normalized": q_norm, "q_target": info["q_target"], "prev_q_target": prev_q_target},
        )

    def goal_reward_terms(self, achieved_goal, desired_goal, info) -> dict:
        """The raw terms for any goal: pure, no simulator (the relabeller's entry point)."""
        distance = rewards.distance_term(achieved_goal, desired_goal)
        success = (distance < self.config.success_distance_m) & info["fingers_closed"]
        return {
            "distance": distance,
            "action": rewards.action_term(info["q_normalized"]),
            "motion": rewards.motion_term(info["q_target"], info["prev_q_target"]),
            "task": success.astype(jnp.float32),
            "collision": jnp.asarray(info["collision"], jnp.float32),
        }

    def compute_reward(self, achieved_goal, desired_goal, info):
        """Reward for a (possibly substituted) goal. `info` needs the keys `goal_reward_terms` reads:
        fingers_closed, collision, q_normalized, q_target, prev_q_target."""
        terms = self.goal_reward_terms(achieved_goal, desired_goal, info)
        return rewards.combine(terms, self.reward_scales, self.config.sparse_reward)

    def _reward(self, terms, info):
        return rewards.combine(terms, self.reward_scales, self.config.sparse_reward), terms["task"]

    def goal_observation(self, obs, desired_goal):
        """The observation as it would be had `desired_goal` (world frame) been the target.

        Only the gripper-to-target entry depends on the goal; the base is welded, so frame 0 is
        a fixed translation of the world frame and the achieved goal is in the observation.
        """
        if self.config.observe_as_right_hinged:
            raise ValueError("goal_observation needs the world-frame observation: "
                             "EnvConfig.observe_as_right_hinged must be false for goal relabelling")
        s = self.obs_layout.slices
        achieved_world = obs[..., s["ee_pos"]] + self.frame0_pos
        return obs.at[..., s["gripper_to_target"]].set(desired_goal - achieved_world)

    def goal_success(self, achieved_goal, desired_goal, info):
        """Whether a step succeeds for `desired_goal` (the task term's test: near it, fingers closed)."""
        return self.goal_reward_terms(achieved_goal, desired_goal, info)["task"] > 0.5

    def goal_record(self, state, next_state) -> dict:
        """What `compute_reward` and `goal_success` need about the step from `state` to
        `next_state` (the state it reached, before any reset), with the goals it achieved and had."""
        info = next_state.info
        return {"achieved_goal": info["achieved_goal"], "desired_goal": info["desired_goal"],
                "fingers_closed": info["fingers_closed"], "collision": info["collision"],
                "q_normalized": normalize_joint_angles(next_state.pipeline_state.qpos[self.arm_qpos], self.q_lo,
                                                       self.q_hi),
                "q_target": info["q_target"], "prev_q_target": state.info["q_target"]}


class DoorOpen(DoorEnv):
    """Grasp the handle, turn it past the unlatch angle and swing the door to `door_target_rad`.

    The base is mobile here: a pull door that swings 60° sweeps through the spot in front of it,
    so the platform must give way (the scripted expert drives it along the door's arc). Action
    (10, in [-1, 1]): the 7 of DoorReach, then the base's x, y and yaw velocities in its own
    frame (scaled by `base_speed`). Staged shaping (documented in docs/rewards.md): the task term
    pays the change of a progress potential (grasping, turning, swinging) and a bonus at success.
    With `EnvConfig.expert_start_probability` > 0 some training episodes start part-way along the
    scripted expert's plan (`door_rl.envs.curriculum`); `reset` never does.
    """

    mobile_base = True
    layout_fields = observation.OPEN_FIELDS

    def _observe(self, data, info):
        parts = self._common_obs(data, info)
        parts["handle_angle"] = data.qpos[self.handle_qpos][None]
        parts["door_angle"] = data.qpos[self.door_qpos][None]
        parts["handle_door_vel"] = jnp.stack([data.qvel[self.handle_dof], data.qvel[self.door_dof]])
        parts["base_vel"] = planar_from_world(data.qvel[self.base_dof], data.qpos[self.base_qpos[2]], xp=jnp)
        return self.obs_layout.flatten(parts)

    def _reward_terms(self, data, info, action, prev_q_target) -> dict:
        q_norm = normalize_joint_angles(data.qpos[self.arm_qpos], self.q_lo, self.q_hi)
        handle = data.qpos[self.handle_qpos]
        door_angle = data.qpos[self.door_qpos]
        grasped = info["fingers_closed"].astype(jnp.float32)
        turned = jnp.clip(handle / self.latch.unlatch_angle_rad, 0.0, 1.0)
        swung = jnp.clip(door_angle / self.config.door_target_rad, 0.0, 1.0)
        success = (door_angle >= self.config.door_target_rad).astype(jnp.float32)
        # Stages as a potential: grasp (0.2), turn while grasped (0.3), swing (0.5). The task term
        # pays its *change* each step, plus 1 at success (which ends the episode): paying the
        # level instead would make holding the door half open worth more than opening it.
        held = grasped
        held_turned = turned * grasped
        if self.config.stages_done_when_door_open:
            # Off the latch (past its catch zone) the grasp and the turn have done their job: count
            # them as done, so a grasp that slips while the door swings does not cost 0.5.
            off_latch = jnp.clip(door_angle / self.latch.closed_tolerance_rad, 0.0, 1.0)
            held, held_turned = jnp.maximum(held, off_latch), jnp.maximum(held_turned, off_latch)
        progress = 0.2 * held + 0.3 * held_turned + 0.5 * swung
        task = progress - info["progress"] + success
        return {
            "distance": rewards.distance_term(info["achieved_goal"], info["desired_goal"]),
            "action": rewards.action_term(q_norm),
            "motion": rewards.motion_term(info["q_target"], prev_q_target),
            "task": task,
            "collision": jnp.asarray(info["collision"], jnp.float32),
            "success": success,
            "progress": progress,
        }

    def _reward(self, terms, info):
        t = {k: v for k, v in terms.items() if k not in ("success", "progress")}
        if self.config.sparse_reward:
            t["task"] = terms["success"]
        return rewards.combine(t, self.reward_scales, self.config.sparse_reward), terms["success"]
