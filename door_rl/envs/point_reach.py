"""PointReach: a goal-conditioned point that must reach a random target (no physics engine).

A small, fast task with the door tasks' interfaces (Brax `Env`/`State`, the goal contract,
reward terms and metrics, `EpisodeAutoReset`), for testing learners on the CPU in seconds and
for checking an algorithm before spending GPU time on the door. The "gripper" is a point in a
1 m cube moved by velocity commands: action (3, in [-1, 1]) times `POINT_SPEED_M` per step.
Success: within `success_distance_m` of the target.

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State
from flax import struct

from door_rl.envs import observation, rewards
from door_rl.envs.config import EnvConfig, Randomization, RewardScales

POINT_SPEED_M = 0.05  # displacement per step at action ±1 [m]
HALF_EXTENT_M = 0.5  # the workspace is the cube [-0.5, 0.5]^3 m

POINT_FIELDS = (
    observation.ObsField("point_pos", 3, "m", "the point's position (the achieved goal)"),
    observation.ObsField("gripper_to_target", 3, "m", "target minus the point's position"),
)


@struct.dataclass
class PointState:
    """The whole 'physics' state of one world."""

    pos: jnp.ndarray  # [3] m
    vel: jnp.ndarray  # [3] m/s (the last commanded velocity)


class PointReach(Env):
    """Reach a uniformly drawn target with a velocity-controlled point."""

    def __init__(self, config: EnvConfig = EnvConfig(), randomization: Randomization | None = None,
                 reward_scales: RewardScales | None = None):
        self.config = config
        self.randomization = randomization if randomization is not None else Randomization()
        self.reward_scales = reward_scales if reward_scales is not None else RewardScales()
        self.obs_layout = observation.ObservationLayout(POINT_FIELDS)

    @property
    def action_size(self) -> int:
        return 3

    @property
    def observation_size(self) -> int:
        return self.obs_layout.size

    @property
    def backend(self) -> str:
        return "jax"

    @property
    def dt(self) -> float:
        return self.config.control_dt_s

    def reset(self, rng: jax.Array) -> State:
        return self.reset_with(rng, self.randomization)

    def reset_with(self, rng: jax.Array, randomization: Randomization) -> State:
        del randomization  # nothing of the door to randomize
        rng, k_pos, k_goal = jax.random.split(rng, 3)
        pos = jax.random.uniform(k_pos, (3,), minval=-HALF_EXTENT_M, maxval=HALF_EXTENT_M)
        goal = jax.random.uniform(k_goal, (3,), minval=-HALF_EXTENT_M, maxval=HALF_EXTENT_M)
        ps = PointState(pos=pos, vel=jnp.zeros(3))
        info = {"rng": rng, "achieved_goal": pos, "desired_goal": goal, "prev_action": jnp.zeros(3)}
        terms = self.goal_reward_terms(pos, goal, {"action": jnp.zeros(3), "prev_action": jnp.zeros(3)})
        metrics = self._metrics(terms)
        return State(ps, self._observe(pos, goal), jnp.zeros(()), jnp.zeros(()), metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        if action.shape != (3,):
            raise ValueError(f"action must have shape (3,) per world (values in [-1, 1]), got {action.shape}")
        action = jnp.clip(jnp.where(jnp.isfinite(action), action, 0.0), -1.0, 1.0)
        ps = state.pipeline_state
        vel = action * POINT_SPEED_M / self.config.control_dt_s
        pos = jnp.clip(ps.pos + action * POINT_SPEED_M, -HALF_EXTENT_M, HALF_EXTENT_M)
        info = dict(state.info)
        goal = info["desired_goal"]
        terms = self.goal_reward_terms(pos, goal, {"action": action, "prev_action": info["prev_action"]})
        info.update(achieved_goal=pos, prev_action=action)
        reward = self._combine(terms)
        done = terms["task"] * self.config.terminate_on_success
        metrics = {**state.metrics, **self._metrics(terms)}
        return state.replace(pipeline_state=PointState(pos=pos, vel=vel), obs=self._observe(pos, goal),
                             reward=reward, done=done.astype(jnp.float32), metrics=metrics, info=info)

    # ----------------------------------------------------------------- goal interface
    def goal_reward_terms(self, achieved_goal, desired_goal, info) -> dict:
        distance = rewards.distance_term(achieved_goal, desired_goal)
        return {
            "distance": distance,
            "action": jnp.zeros_like(distance),
            "motion": -jnp.sum(jnp.abs(info["action"] - info["prev_action"]), axis=-1) * POINT_SPEED_M,
            "task": (distance < self.config.success_distance_m).astype(jnp.float32),
            "collision": jnp.zeros_like(distance),
        }

    def compute_reward(self, achieved_goal, desired_goal, info):
        return self._combine(self.goal_reward_terms(achieved_goal, desired_goal, info))

    def goal_observation(self, obs, desired_goal):
        s = self.obs_layout.slices
        return obs.at[..., s["gripper_to_target"]].set(desired_goal - obs[..., s["point_pos"]])

    def goal_success(self, achieved_goal, desired_goal, info):
        return self.goal_reward_terms(achieved_goal, desired_goal, info)["task"] > 0.5

    def goal_record(self, state, next_state) -> dict:
        """What `compute_reward` and `goal_success` need about the step from `state` to `next_state`."""
        return {"achieved_goal": next_state.info["achieved_goal"], "desired_goal": next_state.info["desired_goal"],
                "action": next_state.info["prev_action"], "prev_action": state.info["prev_action"]}

    # ----------------------------------------------------------------- pieces
    def _combine(self, terms):
        return rewards.combine(terms, self.reward_scales, self.config.sparse_reward)

    def _observe(self, pos, goal):
        return self.obs_layout.flatten({"point_pos": pos, "gripper_to_target": goal - pos})

    def _metrics(self, terms) -> dict:
        m = {f"reward/{k}": v.astype(jnp.float32) for k, v in terms.items()}
        m["nan_physics"] = jnp.zeros(())
        m["nan_action"] = jnp.zeros(())
        return m

    def select_physics(self, use_first, first, second, info):
        del info
        return jax.tree_util.tree_map(lambda a, b: jnp.where(use_first, a, b), first, second)

    def physics_checkpoint(self, data) -> dict:
        return {"pos": data.pos, "vel": data.vel}

    def physics_restore(self, template, saved: dict, info):
        del template, info
        return PointState(**saved)

    def eval_signals(self, state: State) -> dict:
        """Per-world quantities an evaluation reports: distance to the target [m], 'joint' velocities."""
        return {"distance_m": jnp.linalg.norm(state.info["achieved_goal"] - state.info["desired_goal"]),
                "joint_vel": state.pipeline_state.vel}
