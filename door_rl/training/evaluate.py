"""Evaluating a deterministic policy on fresh randomized episodes.

Each evaluation world plays exactly one episode (no auto-reset): from a fresh reset until it
terminates or reaches the episode length. Reported per episode: success, the gripper-to-target
distance when the episode ended [m], and two jitter measures over its steps: the mean squared
change of the action between consecutive steps, and the mean squared joint acceleration
[rad²/s⁴], estimated from joint velocities one control step apart (the paper claims improved PPO
moves more smoothly).

Layer: training (may import door_rl.algos, door_rl.envs, door_rl.expert, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np


def make_evaluator(env, policy: Callable, num_episodes: int, episode_length: int | None = None) -> Callable:
    """A jitted `evaluate(params, obs_stats, key) -> per-episode arrays` for `num_episodes` worlds.

    policy(params, obs_stats, obs [B, obs]) -> actions [B, act] (deterministic).
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")
    horizon = int(episode_length if episode_length is not None else env.config.episode_length)
    dt = float(env.dt)
    reset = jax.vmap(env.reset)
    step = jax.vmap(env.step)
    signals = jax.vmap(env.eval_signals)

    def success_of(state):
        m = state.metrics
        flag = m["reward/success"] if "reward/success" in m else m["reward/task"]
        return flag > 0.5

    def evaluate(params, obs_stats, key):
        state = reset(jax.random.split(key, num_episodes))
        sig0 = signals(state)
        zeros = jnp.zeros(num_episodes)
        carry0 = {
            "state": state,
            "alive": jnp.ones(num_episodes, bool),
            "success": jnp.zeros(num_episodes, bool),
            "length": zeros,
            "final_distance": sig0["distance_m"],
            "prev_action": jnp.zeros((num_episodes, env.action_size)),
            "prev_joint_vel": sig0["joint_vel"],
            "action_change_sq": zeros,
            "joint_accel_sq": zeros,
        }

        def body(c, t):
            action = jnp.clip(policy(params, obs_stats, c["state"].obs), -1.0, 1.0)
            nxt = step(c["state"], action)
            sig = signals(nxt)
            alive = c["alive"]
            a = alive.astype(jnp.float32)
            change = jnp.sum((action - c["prev_action"]) ** 2, axis=-1) * (t > 0)
            accel = jnp.sum(((sig["joint_vel"] - c["prev_joint_vel"]) / dt) ** 2, axis=-1)
            ended = alive & ((nxt.done > 0.5) | (t == horizon - 1))
            return {
                "state": nxt,
                "alive": alive & (nxt.done < 0.5),
                "success": c["success"] | (alive & success_of(nxt)),
                "length": c["length"] + a,
                "final_distance": jnp.where(alive, sig["distance_m"], c["final_distance"]),
                "prev_action": action,
                "prev_joint_vel": sig["joint_vel"],
                "action_change_sq": c["action_change_sq"] + a * change,
                "joint_accel_sq": c["joint_accel_sq"] + a * accel,
            }, ended

        c, _ = jax.lax.scan(body, carry0, jnp.arange(horizon))
        n = jnp.maximum(c["length"], 1.0)
        return {
            "success": c["success"],
            "final_distance_m": c["final_distance"],
            "episode_length": c["length"],
            "action_change_sq": c["action_change_sq"] / jnp.maximum(c["length"] - 1.0, 1.0),
            "joint_accel_sq": c["joint_accel_sq"] / n,
        }

    return jax.jit(evaluate)


def summarize(per_episode: dict) -> dict:
    """Means (and the distance's std) over episodes, as plain floats, under `eval/` names."""
    e = {k: np.asarray(v, np.float64) for k, v in per_episode.items()}
    return {
        "eval/episodes": int(e["success"].size),
        "eval/success_rate": float(e["success"].mean()),
        "eval/final_distance_mean_m": float(e["final_distance_m"].mean()),
        "eval/final_distance_std_m": float(e["final_distance_m"].std()),
        "eval/episode_length_mean": float(e["episode_length"].mean()),
        "eval/action_change_sq_mean": float(e["action_change_sq"].mean()),
        "eval/joint_accel_sq_mean": float(e["joint_accel_sq"].mean()),
    }


def random_policy_success_rate(env, num_worlds: int, num_steps: int, key) -> float:
    """Share of the episodes finished in `num_steps` steps of `num_worlds` auto-resetting worlds
    that succeed under uniform random actions in [-1, 1]: the baseline a learned policy beats."""
    from door_rl.envs.wrappers import make_batched

    reset, step, _ = make_batched(env, num_worlds)

    def rollout(key):
        def body(s, k):
            s = step(s, jax.random.uniform(k, (num_worlds, env.action_size), minval=-1, maxval=1))
            return s, (s.metrics["episode_done"].sum(), s.metrics["episode_success"].sum())

        _, (done, succ) = jax.lax.scan(body, reset(key), jax.random.split(key, num_steps))
        return succ.sum() / done.sum()

    return float(jax.jit(rollout)(key))
