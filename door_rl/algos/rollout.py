"""Collecting transitions from the batched, auto-resetting environment with one `lax.scan`.

Layer: algos. Imports jax and flax; no environment module: what a learner needs of an
environment is a `VecEnv`, which the training layer builds (`door_rl.training.env_spec`).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

def _no_refresh(state):
    return state


class VecEnv(NamedTuple):
    """What a learner needs of an environment: `num_envs` worlds with time limit and fresh auto-reset.

    reset: key -> State of the worlds; step: (State, actions [num_envs, action_size]) -> State,
    whose `info` carries "truncation" and "final_obs" and whose `metrics` the EPISODE_KEYS below.
    refresh: State -> State, called once per training iteration before the rollout: it redraws
    the starts that worlds finishing during the rollout continue from (the auto-reset's
    `EnvConfig.reset_refresh` = "iteration"); the identity by default.
    """

    reset: Callable
    step: Callable
    num_envs: int
    observation_size: int
    action_size: int
    env: Any = None  # the single-world environment behind it (for tools; learners do not use it)
    goals: "GoalInterface | None" = None  # for learners that relabel goals
    refresh: Callable = _no_refresh


class GoalInterface(NamedTuple):
    """A goal-conditioned environment's pure goal functions, per world (vmap over worlds).

    record(state, next_state) -> dict of what the goal functions need about one step (the
      achieved goal it reached under "achieved_goal", the goal it was after under
      "desired_goal", and the reward's other inputs), from the state before the step and the
      state it reached before any auto-reset; the rollout stores it per step.
    reward(achieved_goal, desired_goal, record) -> the step's reward had `desired_goal` been the goal.
    success(achieved_goal, desired_goal, record) -> whether the step succeeds for that goal.
    observation(obs, desired_goal) -> the observation had `desired_goal` been the goal.
    terminates_on_success: whether a success ends the episode.
    """

    record: Callable
    reward: Callable
    success: Callable
    observation: Callable
    terminates_on_success: bool


# Per-world episode statistics taken from the auto-reset wrapper's metrics at each step.
EPISODE_KEYS = ("episode_done", "episode_return", "episode_length", "episode_success")


@struct.dataclass
class Transition:
    """One step of every world; arrays are [T, B, ...] after a rollout.

    `next_obs` is the observation the step reached before any reset (so a finished episode's
    true last state), `truncation` and `termination` say how (if) the episode ended there.
    """

    obs: jnp.ndarray
    action: jnp.ndarray  # the sampled (unclipped) action
    log_prob: jnp.ndarray
    reward: jnp.ndarray
    termination: jnp.ndarray
    truncation: jnp.ndarray
    next_obs: jnp.ndarray
    episode: dict  # EPISODE_KEYS -> [T, B], plus "nan_physics"
    extras: dict = struct.field(default_factory=dict)  # GoalInterface.record per step, when asked for


def collect(env_step: Callable, act: Callable, env_state, key: jax.Array, unroll_length: int,
            goals: GoalInterface | None = None):
    """Runs `unroll_length` steps of all worlds.

    env_step(state, actions [B, act]) -> state (batched, auto-resetting: `EpisodeAutoReset`);
    act(key, obs [B, obs]) -> (actions [B, act], log_probs [B]). With `goals`, each step's
    goal record (`GoalInterface.record` of the state before the step and the one it reached
    before any reset, which the auto-reset wrapper keeps in `info["goal_record"]`) goes into
    `Transition.extras`.
    Returns (final env state, Transition [T, B, ...]).
    """

    def one_step(state, k):
        action, log_prob = act(k, state.obs)
        nxt = env_step(state, action)
        truncation = nxt.info["truncation"]
        termination = nxt.done * (1.0 - truncation)
        episode = {k_: nxt.metrics[k_] for k_ in EPISODE_KEYS}
        episode["nan_physics"] = nxt.metrics["nan_physics"]
        extras = {} if goals is None else nxt.info["goal_record"]
        tr = Transition(obs=state.obs, action=action, log_prob=log_prob, reward=nxt.reward, termination=termination,
                        truncation=truncation, next_obs=nxt.info["final_obs"], episode=episode, extras=extras)
        return nxt, tr

    return jax.lax.scan(one_step, env_state, jax.random.split(key, unroll_length))


def episode_summary(episode: dict) -> dict:
    """Sums over a rollout [T, B] that the outer loop turns into means over finished episodes."""
    done = episode["episode_done"]
    return {
        "episodes": jnp.sum(done),
        "return_sum": jnp.sum(episode["episode_return"] * done),
        "length_sum": jnp.sum(episode["episode_length"] * done),
        "success_sum": jnp.sum(episode["episode_success"]),
        "nan_physics": jnp.sum(episode["nan_physics"]),
    }
