"""Wall-clock time to a working policy: `door-rl train` in a fresh process, and the first chunk at
which the mean training success over seeds reaches a threshold (95 % by default).

Each row is its own process with JAX's persistent compilation cache in a new folder: the first
row pays XLA's compile ("JAX cache empty", a user's first run of these shapes on a machine), the
second reruns the same command on the cache the first filled (what every later run pays). With
`--jax-cache-dir` holding a cache filled on another machine, the first row measures that cache
carried; the JSON records the cache's size (`jax_cache_bytes`), to tell whether it is worth
carrying. MuJoCo Warp's kernel cache is whatever WARP_CACHE_PATH names (warm, or carried from
`benchmarks/warp_cache_aot.py`); its prebuild time is reported. "Wall s to 95 %" is the run's own
clock (`wall_s` in metrics.csv: from the start of `door_rl.training.train`, so env creation, kernel
loading and compile included) at the end of that chunk; the process's imports come on top and
are reported as the difference between the process's wall clock and the run's.

    python benchmarks/time_to_success.py --out time_to_95.json [--algo improved_ppo] [--env DoorReach]
        [--num-envs 2048] [--seeds 1] [--total-steps 6000000] [--chunk-iterations 8] [--threshold 0.95]
        [--set NAME=VALUE ...] [--jax-cache-dir DIR] [--first-only]

Small mode for a CPU (PointReach, a few seconds of training): --env PointReach --num-envs 64
--unroll-length 16 --num-minibatches 4 --total-steps 20480 --chunk-iterations 7 --threshold 0.0.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

from learners_door_reach import rows_by_chunk, time_to  # noqa: E402

from door_rl.io import records  # noqa: E402


def train_command(a, run_dir: Path) -> list[str]:
    cmd = [sys.executable, "-m", "door_rl.cli", "train", "--algo", a.algo, "--env", a.env,
           "--num-envs", str(a.num_envs), "--unroll-length", str(a.unroll_length),
           "--num-minibatches", str(a.num_minibatches), "--update-epochs", str(a.update_epochs),
           "--total-steps", str(a.total_steps), "--seeds", str(a.seeds), "--chunk-iterations", str(a.chunk_iterations),
           "--eval-episodes", str(a.eval_episodes), "--tensorboard", "false", "--out", str(run_dir)]
    for item in a.set:
        name, _, value = item.partition("=")
        cmd += [f"--{name.replace('_', '-')}", value]
    return cmd


def one(a, jax_cache: str, label: str) -> dict:
    from door_rl.training.run_log import read_csv

    run_dir = Path(tempfile.mkdtemp(prefix="door_rl_t95_")) / "run"
    environ = dict(os.environ, JAX_COMPILATION_CACHE_DIR=jax_cache)
    t0 = time.perf_counter()
    done = subprocess.run(train_command(a, run_dir), env=environ, capture_output=True, text=True)
    process_s = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"door-rl train failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    summary = json.loads((run_dir / "summary.json").read_text())
    by_chunk = rows_by_chunk(read_csv(run_dir / "metrics.csv"))
    steps, wall = time_to(by_chunk, a.threshold, a.seeds)
    # The learning curve against the run's clock, one point per chunk (mean over seeds).
    curve = [{"env_steps": int(rs[0]["env_steps"]), "wall_s": float(rs[0]["wall_s"]),
              "train_success": sum(r["train/success_rate"] for r in rs) / len(rs)} for rs in by_chunk.values()]
    pre = summary.get("warp_prebuild") or {}
    return {"run": label, "device": summary.get("device"), "env_steps_to_threshold": steps, "wall_s_to_threshold": wall,
            "compile_s": summary["compile_s"], "to_state_s": summary.get("to_state_s"),
            "to_first_chunk_s": summary.get("to_first_chunk_s"), "first_chunk_s": summary.get("first_chunk_s"),
            "compiled_in_background": summary.get("compiled_in_background"),
            "background_compile_from_s": summary.get("background_compile_from_s"),
            "prebuild_s": (pre["define_s"] + pre["build_s"]) if pre else None, "run_wall_s": summary["wall_s_total"],
            "process_s": process_s, "eval_success": summary["eval"]["eval/success_rate"],
            "env_steps_per_seed": summary["env_steps_per_seed"], "curve": curve}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--algo", default="improved_ppo", choices=("ppo", "improved_ppo"))
    p.add_argument("--env", default="DoorReach")
    p.add_argument("--num-envs", type=int, default=2048)
    p.add_argument("--unroll-length", type=int, default=32)
    p.add_argument("--num-minibatches", type=int, default=32)
    p.add_argument("--update-epochs", type=int, default=4)
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--total-steps", type=int, default=6_000_000)
    p.add_argument("--chunk-iterations", type=int, default=8,
                   help="iterations per chunk: at least one episode's steps (shorter chunks read success "
                        "falsely high early on, and are refused)")
    p.add_argument("--eval-episodes", type=int, default=64)
    p.add_argument("--threshold", type=float, default=0.95)
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="another `door-rl train` option, e.g. --set learning_rate=1e-3")
    p.add_argument("--jax-cache-dir", help="JAX's cache for both runs (default: a new empty folder); one that "
                   "holds a cache filled elsewhere (same card, driver and versions) makes the first row 'carried'")
    p.add_argument("--first-only", action="store_true",
                   help="only the first row (no rerun on the cache it filled)")
    a = p.parse_args(argv)
    if not 0.0 <= a.threshold <= 1.0:
        raise SystemExit(f"--threshold must be in [0, 1], got {a.threshold}")
    if a.seeds < 1 or a.num_envs < 1 or a.total_steps < a.num_envs * a.unroll_length:
        raise SystemExit("--seeds and --num-envs must be at least 1 and --total-steps at least one iteration "
                         f"(num_envs x unroll_length = {a.num_envs * a.unroll_length})")
    # Every world starts at step 0, and a success ends an episode early: a chunk shorter than an
    # episode sees only the early (successful) endings of the worlds' second episodes and reads a
    # success rate near 1 long before the policy earns it (2026-12-24: 4 chunks of 32 steps on
    # DoorReach read 95 % at 786 k env steps, where 12-iteration chunks read 0).
    from door_rl import envs

    episode = envs.default_config(a.env).episode_length
    if a.chunk_iterations * a.unroll_length < episode:
        raise SystemExit(f"--chunk-iterations x --unroll-length ({a.chunk_iterations * a.unroll_length} steps) must be at "
                         f"least {a.env}'s episode length ({episode} steps), or early chunks read success falsely high")
    jax_cache = a.jax_cache_dir or tempfile.mkdtemp(prefix="door_rl_t95_jax_")
    Path(jax_cache).mkdir(parents=True, exist_ok=True)
    first = "JAX cache carried" if any(Path(jax_cache).iterdir()) else "JAX cache empty"
    rows = []
    for label in (first,) if a.first_only else (first, "JAX cache warm"):  # the second reuses what the first compiled
        rows.append(one(a, jax_cache, label))
        print(json.dumps(rows[-1]), flush=True)
    command = "python benchmarks/time_to_success.py " + " ".join(argv if argv is not None else sys.argv[1:])
    record = {"command": command, "date": records.today(), "host": platform.node(), "cpus": os.cpu_count(),
              "warp_cache": os.environ.get("WARP_CACHE_PATH", ""), "algo": a.algo, "env": a.env,
              "num_envs": a.num_envs, "seeds": a.seeds, "threshold": a.threshold, "rows": rows,
              "jax_cache_bytes": sum(f.stat().st_size for f in Path(jax_cache).rglob("*") if f.is_file())}
    records.write_json(a.out, record)
    pct = f"{a.threshold:.0%}"
    table = []
    for r in rows:
        steps = f"{r['env_steps_to_threshold']:,}" if r["env_steps_to_threshold"] is not None else "not reached"
        wall = f"{r['wall_s_to_threshold']:.1f}" if r["wall_s_to_threshold"] is not None else "—"
        pre = f"{r['prebuild_s']:.1f}" if r["prebuild_s"] is not None else "—"
        state = f"{r['to_state_s']:.1f}" if r.get("to_state_s") is not None else "—"
        table.append([r["run"], steps, wall, f"{r['compile_s']:.1f}", pre, state, f"{r['to_first_chunk_s']:.1f}",
                      f"{r['process_s'] - r['run_wall_s']:.1f}", f"{r['eval_success']:.3f}"])
    lines = [f"{rows[0]['device']}, {record['date']}: `{command}`", "",
             records.markdown_table(["run", f"env steps to {pct}", f"wall s to {pct} (run clock)", "compile s",
                                     "Warp prebuild s", "s to the state", "s to first chunk", "imports s",
                                     "eval success"], table)]
    Path(a.out).with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
