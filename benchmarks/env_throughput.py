"""Environment throughput: physics and control steps per second versus batch size.

For each task, MJX implementation and batch size: build the env, jit a `lax.scan` rollout of
`--steps` control steps of the auto-reset batched env under random actions, time the first
call (compile + run) and the mean of `--repeats` further calls, and read the device's peak
memory. Prints a table and writes JSON.

    python benchmarks/env_throughput.py --batch-sizes 256 1024 4096 --out env_throughput.json

`--profile` traces one more rollout per row with the JAX profiler and keeps the device's busy share
and the kernels by family and by time (as `benchmarks/profile_iteration.py` reads a trace): what
bounds the env step at that batch.

`--graph-modes auto jax warp_staged none` repeats every impl="warp" row for each of MuJoCo Warp's
CUDA graph capture modes (`EnvConfig.warp_graph_mode`): at small batches a step's cost is its
kernel launches, which is what the capture mode changes.
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

import jax

from door_rl import envs
from door_rl.envs.config import WARP_GRAPH_MODES
from door_rl.envs.wrappers import make_batched
from door_rl.io import records


UNROLL = 32  # steps between two refreshes of the auto-reset's next starts (a training unroll)


def measure(task: str, impl: str, num_envs: int, steps: int, repeats: int, graph_mode: str = "auto",
            profile: bool = False) -> dict:
    env = envs.make(task, impl=impl, max_worlds=num_envs, warp_graph_mode=graph_mode)
    batched = make_batched(env, num_envs)
    reset, step, refresh = batched.reset, batched.step, batched.refresh
    unroll = UNROLL if steps % UNROLL == 0 else steps

    def rollout(state, key):
        def body(carry, k):
            s = carry
            a = jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            s = step(s, a)
            return s, s.reward.mean()

        def chunk(s, k):  # as in training: the next starts redrawn once per unroll (EnvConfig.reset_refresh)
            s, r = jax.lax.scan(body, refresh(s), jax.random.split(k, unroll))
            return s, r.mean()

        s, r = jax.lax.scan(chunk, state, jax.random.split(key, steps // unroll))
        return s, r.mean()

    reset = jax.jit(reset)
    rollout = jax.jit(rollout)
    state = reset(jax.random.PRNGKey(0))
    jax.block_until_ready(state.obs)
    t0 = time.perf_counter()
    state, r = rollout(state, jax.random.PRNGKey(1))
    jax.block_until_ready(r)
    first_s = time.perf_counter() - t0
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        state, r = rollout(state, jax.random.PRNGKey(2 + i))
        jax.block_until_ready(r)
        times.append(time.perf_counter() - t0)
    run_s = sum(times) / len(times)
    env_sps = num_envs * steps / run_s
    traced = traced_rollout(rollout, state, steps, run_s) if profile else None
    mem = None
    stats = jax.devices()[0].memory_stats() if hasattr(jax.devices()[0], "memory_stats") else None
    if stats:
        mem = stats.get("peak_bytes_in_use")
    return {
        "task": task,
        "impl": impl,
        "graph_mode": graph_mode,
        "num_envs": num_envs,
        "ms_per_env_step": 1e3 * run_s / steps,
        "control_steps": steps,
        "substeps": env.config.n_substeps,
        "compile_plus_first_s": first_s,
        "compile_s_estimate": max(0.0, first_s - run_s),
        "rollout_s": run_s,
        "env_steps_per_s": env_sps,
        "physics_steps_per_s": env_sps * env.config.n_substeps,
        "peak_device_bytes": mem,
        "profile": traced,
    }


def traced_rollout(rollout, state, steps: int, run_s: float) -> dict:
    """One more rollout under the JAX profiler: the device's busy share of it and its kernels."""
    here = str(Path(__file__).resolve().parent)
    if here not in sys.path:
        sys.path.insert(0, here)
    from profile_iteration import read_trace

    trace_dir = tempfile.mkdtemp(prefix="door_rl_env_trace_")
    jax.profiler.start_trace(trace_dir)
    t0 = time.perf_counter()
    _, r = rollout(state, jax.random.PRNGKey(99))
    jax.block_until_ready(r)
    traced_s = time.perf_counter() - t0
    jax.profiler.stop_trace()
    trace = read_trace(trace_dir)
    out = {"traced_s": traced_s, "untraced_s": run_s}
    if not trace.get("device_planes"):
        return out | {"device_planes": 0}
    total = max(trace["kernel_ns_sum"], 1)
    return out | {"busy_share": trace["busy_ns"] / 1e9 / traced_s,
                  "launches_per_env_step": trace["kernel_launches"] / steps,
                  "groups": {g: {"launches_per_env_step": v["launches"] / steps, "share": v["ns"] / total}
                             for g, v in trace["groups"].items()},
                  "top_kernels": [{"name": k["name"][:100], "launches_per_env_step": k["launches"] / steps,
                                   "share": k["ns"] / total} for k in trace["top_kernels"][:15]]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tasks", nargs="+", default=["DoorReach", "DoorOpen"])
    p.add_argument("--impls", nargs="+", default=["warp", "jax"])
    p.add_argument("--batch-sizes", nargs="+", type=int, default=[256, 1024, 4096, 16384, 32768])
    p.add_argument("--steps", type=int, default=20, help="control steps per timed rollout")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--graph-modes", nargs="+", default=["auto"], choices=WARP_GRAPH_MODES,
                   help="MuJoCo Warp's CUDA graph modes to measure impl='warp' rows with (default: auto)")
    p.add_argument("--profile", action="store_true", help="trace one more rollout per row (kernels by time)")
    p.add_argument("--out", default="env_throughput.json")
    args = p.parse_args()
    device = jax.devices()[0]
    meta = {"device": str(device.device_kind), "platform": device.platform, "jax": jax.__version__,
            "python": platform.python_version(), "date": records.today()}
    rows = []
    print(f"device: {meta['device']} ({meta['platform']}), jax {meta['jax']}")
    print(f"{'task':>9} {'impl':>4} {'graph':>11} {'worlds':>7} {'compile_s':>9} {'ms/step':>8} {'env_steps/s':>12} "
          f"{'phys_steps/s':>13} {'peak_MiB':>9}")
    for task in args.tasks:
        for impl in args.impls:
            for mode in (args.graph_modes if impl == "warp" else ["auto"]):
                for n in args.batch_sizes:
                    head = f"{task:>9} {impl:>4} {mode:>11} {n:>7}"
                    try:
                        row = measure(task, impl, n, args.steps, args.repeats, mode, args.profile)
                    except Exception as err:  # report and continue (e.g. out of memory at the largest batch)
                        row = {"task": task, "impl": impl, "graph_mode": mode, "num_envs": n,
                               "error": f"{type(err).__name__}: {err}"[:300]}
                        print(f"{head} failed: {row['error']}")
                        rows.append(row)
                        continue
                    rows.append(row)
                    # after every row: a killed run keeps what it measured
                    records.write_json(args.out, {"meta": meta, "rows": rows})
                    mem = f"{row['peak_device_bytes'] / 2**20:9.0f}" if row["peak_device_bytes"] else f"{'-':>9}"
                    print(f"{head} {row['compile_s_estimate']:>9.1f} {row['ms_per_env_step']:>8.2f} "
                          f"{row['env_steps_per_s']:>12.0f} {row['physics_steps_per_s']:>13.0f} {mem}", flush=True)
    records.write_json(args.out, {"meta": meta, "rows": rows})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
