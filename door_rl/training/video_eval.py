"""Videos of a run's deterministic policy in its MJX environment (`record_eval_videos`).

The run's newest checkpoint (seed `policy_seed` of it) is rolled out in the environment its
config names (`run_dir.run_env_fields`: the run's own env fields, `env_overrides` on top), with the
environment's own `reset` and `step` vmapped over `episodes` worlds and a jitted scan over the
episode length: no auto-reset, so each world plays one episode from a fresh reset, and its frames
stop at its first `done` (success, or a non-finite physics state) or at the episode length. The
episodes are those of `door-rl eval --seed SEED` for the same number of episodes (the key is
evaluate_run's). Per step the scan keeps qpos, the success flag and the gripper-to-handle
distance; the door (`info["door_params"]`) and the door frame's mocap pose come from the reset.
Each world's episode is then drawn by `door_rl.sim.video.render_rollout` (the plain CPU model,
its door built and placed as the env's), labelled with the task, the algorithm, the step, the
phase read from the state, the door angle, the distance and whether it has succeeded.

Layer: training (may import jax, door_rl.envs, door_rl.sim (the video renderer), door_rl.robot).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from door_rl.algos import registry
from door_rl.sim import video
from door_rl.training import env_spec
from door_rl.training.kept import policy_functions
from door_rl.training.run_dir import load_configs, run_env_fields

RENDERABLE_TASKS = ("DoorReach", "DoorOpen")


def _success_of(state):
    m = state.metrics  # as door_rl.training.evaluate.make_evaluator reads it
    flag = m["reward/success"] if "reward/success" in m else m["reward/task"]
    return flag > 0.5


def _make_rollout(env, policy: Callable, episodes: int, horizon: int) -> Callable:
    """A jitted `rollout(key) -> (first state's arrays, per-step arrays [T, B, ...])`."""
    reset, step, signals = jax.vmap(env.reset), jax.vmap(env.step), jax.vmap(env.eval_signals)
    mocap = int(env.door_mocap)

    def rollout(key):
        state = reset(jax.random.split(key, episodes))
        data = state.pipeline_state
        first = {"qpos": data.qpos, "door_params": state.info["door_params"],
                 "mocap_pos": data.mocap_pos[:, mocap], "mocap_quat": data.mocap_quat[:, mocap],
                 "distance_m": signals(state)["distance_m"]}

        def body(s, _):
            action = jnp.clip(policy(s.obs), -1.0, 1.0)
            nxt = step(s, action)
            return nxt, {"qpos": nxt.pipeline_state.qpos, "done": nxt.done, "success": _success_of(nxt),
                         "distance_m": signals(nxt)["distance_m"]}

        _, steps = jax.lax.scan(body, state, None, length=horizon)
        return first, steps

    return jax.jit(rollout)


def record_eval_videos(run_dir, out_dir, episodes: int = 3, seed: int = 0, env_overrides: dict | None = None, *,
                       policy_seed: int = 0, width: int = video.DEFAULT_WIDTH, height: int = video.DEFAULT_HEIGHT,
                       format: str | None = None, log: Callable[[str], None] | None = print,
                       which: str = "latest") -> list[Path]:
    """Renders `episodes` evaluation episodes of a run's deterministic policy; returns the video paths
    (`out_dir/episode_000.mp4`, ... or .gif where MP4 cannot be written; see `video.render_rollout`).

    `seed`: which episodes (evaluate_run's key for that seed); `policy_seed`: which of the run's
    seeds' policy. `env_overrides`: EnvConfig fields changed from the run's, as in `door-rl eval`.
    `which`: the newest checkpoint or the run's best policies (`load_policy`).

    Raises:
      door_rl.sim.video.RenderUnavailable: no OpenGL context here (checked before anything is rolled out).
      ValueError: a task without a door scene to draw (PointReach), or bad arguments.
    """
    if not isinstance(episodes, int) or not 1 <= episodes <= 64:
        raise ValueError(f"episodes must be an integer in [1, 64], got {episodes!r}")
    say = log or (lambda line: None)
    config, _ = load_configs(run_dir)
    env_name, fields = run_env_fields(run_dir, env_overrides)
    if env_name not in RENDERABLE_TASKS:
        raise ValueError(f"{run_dir} is a {env_name} run: only {', '.join(RENDERABLE_TASKS)} have a scene to render")
    renderer = video.VideoRenderer(width, height)  # RenderUnavailable before any compilation
    try:
        config = config.replace(env_overrides=fields)
        env = env_spec.make_env(config, num_seeds=0, extra_worlds=episodes)
        deterministic, _, info = policy_functions(run_dir, env, seed=policy_seed, which=which)
        horizon = int(env.config.episode_length)
        key = jax.random.fold_in(jax.random.PRNGKey(10_000 + seed), policy_seed)  # evaluate_run's key
        t0 = time.perf_counter()
        first, steps = jax.device_get(_make_rollout(env, deterministic, episodes, horizon)(key))
        say(f"{env_name}: rolled out {episodes} episode(s) of {horizon} steps in {time.perf_counter() - t0:.1f} s "
            f"(compilation included)")
        algo = registry.name_of(config)
        title = (f"{env_name} / {algo}", f"{Path(run_dir).name}, iteration {info['iteration']}")
        out_dir = Path(out_dir)
        paths = []
        for w in range(episodes):
            done = np.asarray(steps["done"][:, w]) > 0.5
            n_steps = int(np.argmax(done)) + 1 if done.any() else horizon
            qpos = np.concatenate([first["qpos"][w][None], steps["qpos"][:n_steps, w]])
            success = np.concatenate([[False], np.logical_or.accumulate(steps["success"][:n_steps, w])])
            dist = np.concatenate([[first["distance_m"][w]], steps["distance_m"][:n_steps, w]])
            text = [(f"step {t}/{horizon}", f"distance to handle {100 * dist[t]:.1f} cm",
                     f"success: {'yes' if success[t] else 'no'}") for t in range(len(qpos))]
            door_params = {k: v[w] for k, v in first["door_params"].items()}
            rollout = video.rollout_from_mjx_states(qpos, door_params, first["mocap_pos"][w], first["mocap_quat"][w],
                                                    dt_s=float(env.dt), text=text, title=title,
                                                    mobile_base=bool(env.mobile_base))
            t1 = time.perf_counter()
            path = video.render_rollout(rollout, out_dir / f"episode_{w:03d}.mp4", width=width, height=height,
                                        format=format, renderer=renderer)
            say(f"  episode {w}: {n_steps} steps, {'success' if success[-1] else 'no success'}; wrote {path} "
                f"in {time.perf_counter() - t1:.1f} s")
            paths.append(path)
        return paths
    finally:
        renderer.close()


__all__ = ["record_eval_videos", "RENDERABLE_TASKS"]
