"""What a policy (or the scripted expert) does in DoorOpen episodes: stages reached and reward by term.

    python -m door_rl.training.episode_stats runs/door_open_ppo_200M_h200 --worlds 16
    python -m door_rl.training.episode_stats --expert-only --worlds 16 --start-time 5.0

Every world plays one episode from the normal reset (`env.reset`, never a curriculum start), for
the full episode length (or `--steps`) or until it succeeds; a run's policy plays in the env its
config names (its own env fields, e.g. the mirror frame of a kept policy), `--env-set` on top; with `--start-time T` every world starts instead
where the expert's plan is at T seconds (`door_rl.envs.curriculum`), and the expert continues
its plan from T. Reported per mode (the run's deterministic policy,
its stochastic policy, the expert with `expert.ExpertConfig()`'s schedule), as means over worlds:
success, the return and each weighted reward term summed over the episode (under the run's own
reward weights, its `reward_overrides`, for the expert as for the policy; the defaults with
`--expert-only`), the smallest
gripper-to-grasp-point distance, the share of steps with the fingers closed on the lever, the
largest handle and door angles, the first step with the fingers closed and the first with the
handle past the unlatch angle, the return before and after that step, and the share of steps at
its bound per action entry (which entries the saturation is in). Comparing the expert's
return with the policy's says whether the reward or the exploration is at fault: a policy that
stops where the expert goes on, with the expert's rest of the episode worth more than the
policy's, is stuck in exploration, not at the reward's optimum.

Layer: training (may import door_rl.algos, door_rl.envs, door_rl.expert, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from door_rl import envs, expert
from door_rl.envs import rewards, scripted
from door_rl.envs.config import StartCurriculum, check_start_times
from door_rl.validation import parse_assignments

# DoorOpen's reward terms, the penalties of the strict rule included (door_rl.envs.rewards).
TERMS = ("distance", "action", "motion", "task", "collision", *rewards.EXTRA_PENALTIES)


def start_states(env, key, num_worlds: int, start_time_s: float | None = None):
    """The worlds' first states: the normal reset, or placed at `start_time_s` of the expert's plan."""
    keys = jax.random.split(key, num_worlds)
    if start_time_s is None:
        return jax.vmap(env.reset)(keys)
    c = StartCurriculum(probability=jnp.asarray(1.0), plan_time_s=jnp.asarray([start_time_s, start_time_s]))
    return jax.vmap(lambda k: env.reset_with(k, env.randomization, c))(keys)


def rollout(env, action_fn, key, num_worlds: int, num_steps: int | None = None,
            start_time_s: float | None = None) -> dict:
    """Per-step records [T, worlds] of one episode per world; `action_fn(state, t, key) -> [worlds, act]`.

    Also `start/progress` and `start/expert_start` [worlds]: the potential and the kind of start.
    """
    num_steps = int(num_steps or env.config.episode_length)
    state = start_states(env, key, num_worlds, start_time_s)

    def body(carry, t):
        st, alive, k = carry
        k, k_act = jax.random.split(k)
        action = jnp.clip(action_fn(st, t, k_act), -1.0, 1.0)
        nxt = jax.vmap(env.step)(st, action)
        rec = {"alive": alive, "reward": nxt.reward, "distance_m": nxt.metrics["reward/distance"],
               "fingers_closed": nxt.info["fingers_closed"], "handle_rad": nxt.pipeline_state.qpos[:, env.handle_qpos],
               "door_rad": nxt.pipeline_state.qpos[:, env.door_qpos], "success": nxt.metrics["reward/success"],
               "progress": nxt.metrics["reward/progress"], "saturated": jnp.abs(action) >= 0.99,
               **{f"term/{name}": nxt.metrics[f"reward/{name}"] for name in TERMS}}
        return (nxt, alive & (nxt.done < 0.5), k), rec

    _, recs = jax.lax.scan(body, (state, jnp.ones(num_worlds, bool), key), jnp.arange(num_steps))
    recs["start/progress"] = state.info["progress"]
    recs["start/expert_start"] = state.info.get("expert_start", jnp.zeros(num_worlds))
    recs["start/door_rad"] = state.pipeline_state.qpos[:, env.door_qpos]
    recs["start/handle_rad"] = state.pipeline_state.qpos[:, env.handle_qpos]
    recs["start/right_hinged"] = right_hinged(state.info["door_params"])
    return recs


def right_hinged(door_params: dict):
    """The door's hinge-side bit (1: right-hinged) under the name the env's state has: `right_hinged`,
    or `mirror` as envs before the rename called it."""
    return door_params["right_hinged"] if "right_hinged" in door_params else door_params["mirror"]


def summarize(env, recs: dict) -> dict:
    """Means over worlds of the quantities in the module docstring (angles in degrees, distances in cm)."""
    r = {k: np.asarray(v, np.float64) for k, v in jax.device_get(recs).items()}
    alive = r["alive"]
    steps = alive.sum(0)
    sc = env.reward_scales
    weight = {"distance": float(sc.distance), "action": float(sc.action), "motion": float(sc.motion),
              "task": float(sc.task), "collision": -float(sc.collision),
              **{k: -float(getattr(sc, k)) for k in rewards.EXTRA_PENALTIES}}
    ret = (r["reward"] * alive).sum(0)
    closed = r["fingers_closed"] > 0.5
    first_closed = np.where(closed.any(0), np.argmax(closed, 0), -1)
    unlatched = r["handle_rad"] > env.latch.unlatch_angle_rad
    first_unlatched = np.where(unlatched.any(0), np.argmax(unlatched, 0), -1)
    cum = np.cumsum(r["reward"] * alive, 0)
    cols = np.arange(alive.shape[1])
    before = np.where(first_unlatched >= 0, cum[np.maximum(first_unlatched, 0), cols], ret)
    reached = first_unlatched >= 0
    succeeded = (r["success"] * alive).sum(0) > 0
    right = r["start/right_hinged"] > 0.5
    side_rate = lambda mask: float(succeeded[mask].mean()) if mask.any() else float("nan")
    out = {
        "worlds": int(alive.shape[1]),
        "right_hinged_worlds": int(right.sum()),
        "success_rate_left_hinge": side_rate(~right),
        "success_rate_right_hinge": side_rate(right),
        "placed_starts": float(r["start/expert_start"].mean()),
        "start_progress": float(r["start/progress"].mean()),
        "start_handle_deg": float(np.degrees(r["start/handle_rad"]).mean()),
        "start_door_deg": float(np.degrees(r["start/door_rad"]).mean()),
        "success_rate": float(succeeded.mean()),
        "episode_length": float(steps.mean()),
        "return": float(ret.mean()),
        **{f"return/{k}": float(((r[f"term/{k}"] * alive).sum(0) * w).mean()) for k, w in weight.items()},
        "min_distance_cm": float(np.where(alive, r["distance_m"], np.inf).min(0).mean() * 100),
        "fingers_closed_fraction": float(((closed * alive).sum(0) / steps).mean()),
        "worlds_ever_grasped": float((first_closed >= 0).mean()),
        "max_handle_deg": float(np.degrees(np.where(alive, r["handle_rad"], -np.inf).max(0)).mean()),
        "max_door_deg": float(np.degrees(np.where(alive, r["door_rad"], -np.inf).max(0)).mean()),
        "max_door_deg_worst_world": float(np.degrees(np.where(alive, r["door_rad"], -np.inf).max(0)).min()),
        "max_door_deg_best_world": float(np.degrees(np.where(alive, r["door_rad"], -np.inf).max(0)).max()),
        "final_progress": float(r["progress"][np.maximum(steps.astype(int) - 1, 0), cols].mean()),
        "worlds_unlatched": float(reached.mean()),
        # Per action entry (joints 1-6, gripper, base x, y, yaw): the share of the episodes' steps
        # at its bound (|a| >= 0.99, the evaluation's saturation), over all worlds' steps.
        "saturated_share_by_entry": [round(float(v), 4) for v in
                                     (r["saturated"] * alive[..., None]).sum((0, 1)) / max(alive.sum(), 1)],
        "first_grasp_step": float(first_closed[first_closed >= 0].mean()) if (first_closed >= 0).any() else -1.0,
        "first_unlatch_step": float(first_unlatched[reached].mean()) if reached.any() else -1.0,
        "return_until_unlatch": float(before[reached].mean()) if reached.any() else float("nan"),
        "return_after_unlatch": float((ret - before)[reached].mean()) if reached.any() else float("nan"),
        "steps_after_unlatch": float((steps - first_unlatched - 1)[reached].mean()) if reached.any() else float("nan"),
    }
    return out


def policy_modes(run_dir, env):
    """{name: action_fn} for a run's first seed: deterministic (`clip(mean)`) and stochastic policy."""
    from door_rl.training.kept import policy_functions

    deterministic, stochastic, info = policy_functions(run_dir, env)
    return {"policy_deterministic": lambda st, t, k: deterministic(st.obs),
            "policy_stochastic": lambda st, t, k: stochastic(k, st.obs)}, info


def expert_mode(env, num_worlds: int, key, schedule: expert.ExpertConfig = expert.ExpertConfig(),
                start_time_s: float | None = None):
    """The expert's action_fn for the worlds that `rollout(env, ..., key, num_worlds)` resets.

    Its plan is read from the normal reset of the same door (the door at rest); with
    `start_time_s` it continues from that time of its plan.
    """
    start = jax.vmap(env.reset)(jax.random.split(key, num_worlds))
    plans = jax.vmap(lambda d: scripted.plan(env, d, schedule))(start.pipeline_state)
    t0 = 0.0 if start_time_s is None else float(start_time_s)

    def act(st, t, k):
        return jax.vmap(lambda p, s: scripted.action(env, p, t0 + t * env.dt, s, schedule))(plans, st)

    return act


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", nargs="?", help="a DoorOpen run directory (config.json + checkpoints)")
    p.add_argument("--worlds", type=int, default=16)
    p.add_argument("--seed", type=int, default=123)
    p.add_argument("--expert-only", action="store_true", help="only the scripted expert")
    p.add_argument("--no-expert", action="store_true")
    p.add_argument("--start-time", type=float, metavar="T",
                   help="start every world at T seconds of the expert's plan (a curriculum start) instead of the "
                        "normal reset")
    p.add_argument("--env-set", action="append", default=[], metavar="NAME=VALUE",
                   help="EnvConfig override (JSON values), e.g. stages_done_when_door_open=true")
    p.add_argument("--json", help="write the summaries to this file")
    p.add_argument("--steps", type=int, default=None, help="control steps per episode (default: the env's episode "
                                                            "length)")
    a = p.parse_args(argv)
    try:
        overrides = parse_assignments(a.env_set, "--env-set")
    except ValueError as err:
        p.error(str(err))
    if a.start_time is not None:
        check_start_times("--start-time", (a.start_time, a.start_time))
        overrides.setdefault("expert_start_probability", 1.0)
    if not a.expert_only and not a.run_dir:
        p.error("give a run directory, or --expert-only")
    from door_rl.training import env_spec

    fields, scales, ranges = dict(overrides), None, None
    if a.run_dir:
        from door_rl.training import loop as train

        # The run's own env fields (say, the mirror frame a kept policy runs in), --env-set on top,
        # and its reward weights: the returns are the ones it was trained on, the expert's too.
        env_name, fields = train.run_env_fields(a.run_dir, overrides)
        if env_name != "DoorOpen":
            p.error(f"{a.run_dir} is a {env_name} run; this tool reports DoorOpen's stages")
        config, _ = train.load_configs(a.run_dir)
        scales = env_spec.reward_scales(env_name, getattr(config, "reward_overrides", ()))
        ranges = env_spec.training_ranges(config)  # the doors it was trained on
    env = envs.make("DoorOpen", max_worlds=a.worlds, reward_scales=scales, randomization=env_spec.randomization(ranges),
                    **fields)
    key = jax.random.PRNGKey(a.seed)
    modes, record = {}, {"worlds": a.worlds, "seed": a.seed, "env_overrides": overrides, "env_fields": fields,
                         "randomization_overrides": ranges or {},
                         "start_time_s": a.start_time,
                         "reward_scales": {k: float(getattr(env.reward_scales, k))
                                           for k in env.reward_scales.__dataclass_fields__}}
    if not a.expert_only:
        policies, record["policy"] = policy_modes(a.run_dir, env)
        modes.update(policies)
    if not a.no_expert:
        modes["expert"] = expert_mode(env, a.worlds, key, start_time_s=a.start_time)
    record["modes"] = {}
    for name, fn in modes.items():
        t0 = time.perf_counter()
        recs = jax.jit(lambda k, fn=fn: rollout(env, fn, k, a.worlds, num_steps=a.steps,
                                                start_time_s=a.start_time))(key)
        s = summarize(env, recs)
        record["modes"][name] = s
        print(f"\n{name} ({time.perf_counter() - t0:.0f} s)")
        for k, v in s.items():
            print(f"  {k:28s} {v:10.3f}" if isinstance(v, float) else f"  {k:28s} {v}")
    if a.json:
        Path(a.json).write_text(json.dumps(record, indent=2))
    return record


if __name__ == "__main__":
    main()
