"""The two door tasks: DoorReach (the paper's RL task) and DoorOpen (the whole manipulation).

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import jax.numpy as jnp

from door_rl.envs import observation, rewards
from door_rl.envs.config import SUCCESS_RULES, EnvConfig, Randomization, RewardScales
from door_rl.envs.door_env import DoorEnv, site_linear_velocity
from door_rl.robot.kinematics import normalize_joint_angles
from door_rl.robot.scene_model import planar_from_world


class DoorReach(DoorEnv):
    """Bring the gripper to the grasp point (3/4 of the lever from its pivot) and close on the handle.

    The platform is parked (welded) at a randomized pose in front of a randomized door. Goal-
    conditioned: `info["desired_goal"]` is the handle's grasp point and `info["achieved_goal"]`
    the gripper's, both in the world frame. Success (`EnvConfig.reach_success`): "grasp" (the
    default) the distance under `success_distance_m` with the fingers closed on the lever;
    "position" the distance alone (the paper's reaching task, which a relabelled goal can meet).
    Action (7, in [-1, 1]): increments of the six joint targets (scaled by `joint_step_rad`) and
    the gripper (-1 closed, +1 open).
    """

    mobile_base = False
    layout_fields = observation.REACH_FIELDS

    def _observe(self, data, info):
        return self.obs_layout.flatten(self._common_obs(data, info))

    @property
    def _penalizes_action_rate(self) -> bool:
        # Only with a weight: a run without one keeps the terms (and metrics) it always had.
        return float(self.reward_scales.action_rate) != 0.0

    def _reward_terms(self, data, info, action, prev_q_target) -> dict:
        q_norm = normalize_joint_angles(data.qpos[self.arm_qpos], self.q_lo, self.q_hi)
        goal_info = {"fingers_closed": info["fingers_closed"], "collision": info["collision"],
                     "q_normalized": q_norm, "q_target": info["q_target"], "prev_q_target": prev_q_target}
        if self._penalizes_action_rate:
            goal_info["action_rate"] = rewards.action_rate_term(action, info["prev_action"])
        return self.goal_reward_terms(info["achieved_goal"], info["desired_goal"], goal_info)

    def goal_reward_terms(self, achieved_goal, desired_goal, info) -> dict:
        """The raw terms for any goal: pure, no simulator (the relabeller's entry point)."""
        distance = rewards.distance_term(achieved_goal, desired_goal)
        near = distance < self.config.success_distance_m
        # One test for the task term, termination, evaluation and relabelled goals alike: under
        # "position" a point the gripper passed through is a goal it met, fingers open or not.
        success = near if self.config.reach_success == "position" else near & info["fingers_closed"]
        return {
            "distance": distance,
            "action": rewards.action_term(info["q_normalized"]),
            "motion": rewards.motion_term(info["q_target"], info["prev_q_target"]),
            "task": success.astype(jnp.float32),
            "collision": jnp.asarray(info["collision"], jnp.float32),
            # ||a_t - a_{t-1}||² (RewardScales.action_rate; goal-free: the relabeller reuses the step's)
            **({"action_rate": info["action_rate"]} if "action_rate" in info else {}),
        }

    def compute_reward(self, achieved_goal, desired_goal, info):
        """Reward for a (possibly substituted) goal. `info` needs the keys `goal_reward_terms` reads:
        fingers_closed (unused under `reach_success` = "position"), collision, q_normalized,
        q_target, prev_q_target."""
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
        """Whether a step succeeds for `desired_goal` (the task term's test: near it, and the fingers
        closed under `reach_success` = "grasp")."""
        return self.goal_reward_terms(achieved_goal, desired_goal, info)["task"] > 0.5

    def goal_record(self, state, next_state) -> dict:
        """What `compute_reward` and `goal_success` need about the step from `state` to
        `next_state` (the state it reached, before any reset), with the goals it achieved and had."""
        info = next_state.info
        return {"achieved_goal": info["achieved_goal"], "desired_goal": info["desired_goal"],
                "fingers_closed": info["fingers_closed"], "collision": info["collision"],
                "q_normalized": normalize_joint_angles(next_state.pipeline_state.qpos[self.arm_qpos], self.q_lo,
                                                       self.q_hi),
                "q_target": info["q_target"], "prev_q_target": state.info["q_target"],
                **({"action_rate": next_state.metrics["reward/action_rate"]} if self._penalizes_action_rate else {})}


class DoorOpen(DoorEnv):
    """Grasp the handle, turn it past the unlatch angle and swing the door to `door_target_rad`.

    The base is mobile here: a pull door that swings 60° sweeps through the spot in front of it,
    so the platform must give way (the scripted expert drives it along the door's arc). Action
    (10, in [-1, 1]): the 7 of DoorReach, then the base's x, y and yaw velocities in its own
    frame (scaled by `base_speed`). Staged shaping (documented in docs/rewards.md): the task term
    pays the change of a progress potential (grasping, turning, swinging) and a bonus at success.
    With `EnvConfig.expert_start_probability` > 0 some training episodes start part-way along the
    scripted expert's plan (`door_rl.envs.curriculum`); `reset` never does.

    Success (`EnvConfig.success_rule`): "strict" (default) asks for the door at the target with
    a clean episode: `info["episode_violations"]` holds three flags (1.0 once seen this episode,
    fresh at every reset): "contact" (the collision test), "door_speed" (|door velocity| over
    `success_max_door_vel_rad_s`) and "grasp_speed" (grasp-point speed over
    `success_max_grasp_speed_m_s`); any of them set means no success. "door_angle": the door
    angle alone. DoorReach's `EnvConfig.reach_success` does not apply: a config setting it to
    anything but "grasp" is refused.
    """

    mobile_base = True
    layout_fields = observation.OPEN_FIELDS
    # Env-state keys added since older checkpoints were written: a restore fills a missing one
    # with zeros (no violation seen), see `training.loop.Trainer.restore`.
    added_info_keys = ("episode_violations", "door_speed", "grasp_speed")
    VIOLATIONS = ("contact", "door_speed", "grasp_speed")

    def __init__(self, config: EnvConfig = EnvConfig(), randomization: Randomization | None = None,
                 reward_scales: RewardScales | None = None):
        # Checked before the model is built: a reach-only success would silently not apply here
        # (DoorOpen's success is the door's, `success_rule`), so a config asking for it is refused.
        if config.reach_success != "grasp":
            raise ValueError(f"EnvConfig.reach_success applies to DoorReach only (DoorOpen's success test is "
                             f"EnvConfig.success_rule, one of {SUCCESS_RULES}): it must be \"grasp\" for DoorOpen, "
                             f"got {config.reach_success!r}")
        super().__init__(config, randomization, reward_scales)

    def _door_speed(self, data):
        return jnp.abs(data.qvel[self.door_dof])

    def _grasp_speed(self, data):
        return jnp.linalg.norm(site_linear_velocity(data, self.grasp_site, self.mj_model))

    def _goal_info(self, data, info) -> dict:
        out = super()._goal_info(data, info)
        # This step's speeds [rad/s], [m/s] (the overspeed terms read them here, as the potential reads angles).
        out["door_speed"], out["grasp_speed"] = self._door_speed(data), self._grasp_speed(data)
        now = {"contact": jnp.asarray(out["collision"], jnp.float32),
               "door_speed": (out["door_speed"] > self.config.success_max_door_vel_rad_s).astype(jnp.float32),
               "grasp_speed": (out["grasp_speed"] > self.config.success_max_grasp_speed_m_s).astype(jnp.float32)}
        before = info.get("episode_violations")  # absent at reset: a fresh episode
        out["episode_violations"] = now if before is None else {k: jnp.maximum(before[k], now[k]) for k in now}
        return out

    def success_test(self, door_angle, violations):
        """Whether the door counts as opened (float 1/0) under `EnvConfig.success_rule`:
        `door_angle` [rad] at or past the target, and under "strict" no episode violation."""
        at_target = door_angle >= self.config.door_target_rad
        if self.config.success_rule == "strict":
            clean = sum(violations[k] for k in self.VIOLATIONS) < 0.5
            at_target = at_target & clean
        return at_target.astype(jnp.float32)

    def eval_signals(self, state) -> dict:
        out = super().eval_signals(state)
        data = state.pipeline_state
        out["latch_released"] = ((data.qpos[self.handle_qpos] >= self.latch.unlatch_angle_rad)
                                 | (data.qpos[self.door_qpos] >= self.latch.closed_tolerance_rad))
        out["door_at_target"] = data.qpos[self.door_qpos] >= self.config.door_target_rad
        out["violations"] = {k: state.info["episode_violations"][k] > 0.5 for k in self.VIOLATIONS}
        return out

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
        # (An info without the flags or speeds, as a caller of the potential alone may pass: none seen.)
        zero = jnp.zeros(())
        violations = info.get("episode_violations", {k: zero for k in self.VIOLATIONS})
        success = self.success_test(door_angle, violations)
        # Stages as a potential: grasp (0.2), turn while grasped (0.3), swing (0.5). The task term
        # pays its *change* each step, plus 1 at success (which ends the episode): paying the
        # level instead would make holding the door half open worth more than opening it.
        held = grasped
        held_turned = turned * grasped
        off_latch = jnp.clip(door_angle / self.latch.closed_tolerance_rad, 0.0, 1.0)
        if self.config.stages_done_when_door_open:
            # Off the latch (past its catch zone) the grasp and the turn have done their job: count
            # them as done, so a grasp that slips while the door swings does not cost 0.5.
            held, held_turned = jnp.maximum(held, off_latch), jnp.maximum(held_turned, off_latch)
        progress = 0.2 * held + 0.3 * held_turned + 0.5 * swung
        task = progress - info["progress"] + success
        prev_action = info.get("prev_action", jnp.zeros_like(action))
        return {
            "distance": rewards.distance_term(info["achieved_goal"], info["desired_goal"]),
            "action": rewards.action_term(q_norm),
            "motion": rewards.motion_term(info["q_target"], prev_q_target),
            "task": task,
            "collision": jnp.asarray(info["collision"], jnp.float32),
            "door_overspeed": rewards.overspeed_term(info.get("door_speed", zero),
                                                     self.config.success_max_door_vel_rad_s),
            "grasp_overspeed": rewards.overspeed_term(info.get("grasp_speed", zero),
                                                      self.config.success_max_grasp_speed_m_s),
            "action_rate": rewards.action_rate_term(action, prev_action),
            # Against the last command sent where the env clamps it as the runner does (base_accel_clamp).
            "base_overaccel": rewards.base_overaccel_term(action[7:10], info.get("base_cmd", prev_action[7:10]),
                                                          self.config.base_speed,
                                                          self.config.base_accel_limit, self.dt),
            "ungrasped_turn": rewards.ungrasped_turn_term(turned, grasped, off_latch),
            "off_axis_turn": rewards.off_axis_turn_term(turned, self.grasp_test_parts(data)["axis_distance_m"],
                                                        off_latch, self.lever_radius_m, self.axis_bound_m),
            "success": success,
            "progress": progress,
        }

    def _reward(self, terms, info):
        t = {k: v for k, v in terms.items() if k not in ("success", "progress")}
        if self.config.sparse_reward:
            t["task"] = terms["success"]
        return rewards.combine(t, self.reward_scales, self.config.sparse_reward), terms["success"]
