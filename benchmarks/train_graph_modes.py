"""Training iterations at one shape under each of MuJoCo Warp's CUDA graph capture modes.

At the paper's regime (16 worlds per seed, 8 seeds vmapped: 128 worlds in all) an env step took
17-24 ms on an H200 (docs/paper_comparison.md, "Budget"), against about 11 ms for 16,384 worlds:
the step's cost there is its kernel launches, not its arithmetic. `EnvConfig.warp_graph_mode`
changes how those launches reach the GPU. For each mode this runs one ordinary `door-rl train`
process (a fresh process, XLA's persistent cache off, so its compile is measured too) of
`--chunks` chunks and reads its summary: the median chunk after the first gives the time per
env step of all the seeds together.

    python benchmarks/train_graph_modes.py --algo trpo --num-envs 16 --seeds 8 --out graph_modes.json
    python benchmarks/train_graph_modes.py --algo ppo --num-envs 2048 --seeds 8 --out graph_modes_ppo.json

Small mode for a CPU (where every mode is MJX's own and the rows only check the script):
--num-envs 4 --seeds 2 --unroll-length 4 --chunk-iterations 2 --graph-modes auto.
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

from door_rl.envs.config import WARP_GRAPH_MODES
from door_rl.io import records


def one(a: argparse.Namespace, mode: str) -> dict:
    run_dir = Path(tempfile.mkdtemp(prefix="door_rl_graph_")) / "run"
    iters = a.chunk_iterations * a.chunks
    cmd = [sys.executable, "-m", "door_rl.cli", "train", "--algo", a.algo, "--env", a.env,
           "--num-envs", str(a.num_envs), "--unroll-length", str(a.unroll_length),
           "--chunk-iterations", str(a.chunk_iterations), "--seeds", str(a.seeds),
           "--total-steps", str(a.num_envs * a.unroll_length * iters), "--eval-episodes", "8",
           "--tensorboard", "false", "--env-set", f"warp_graph_mode={mode}", "--out", str(run_dir)]
    for item in a.env_set or []:
        cmd += ["--env-set", item]
    environ = dict(os.environ, JAX_COMPILATION_CACHE_DIR="")  # XLA's cache off: each row compiles
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=environ, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        return {"graph_mode": mode, "error": (done.stderr or done.stdout)[-1500:]}
    s = json.loads((run_dir / "summary.json").read_text())
    steps_per_chunk = a.chunk_iterations * a.unroll_length  # sequential env steps (each of every world)
    later = s["later_chunk_median_s"]
    return {"graph_mode": mode, "process_wall_s": wall, "compile_s": s["compile_s"],
            "to_first_chunk_s": s["to_first_chunk_s"], "first_chunk_s": s["first_chunk_s"],
            "later_chunk_median_s": later,
            "ms_per_env_step": 1e3 * later / steps_per_chunk if later else None,
            "env_steps_per_s": a.num_envs * a.seeds * steps_per_chunk / later if later else None,
            "device": s.get("device")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--algo", default="trpo")
    p.add_argument("--env", default="DoorReach")
    p.add_argument("--num-envs", type=int, default=16, help="worlds per seed")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--unroll-length", type=int, default=32)
    p.add_argument("--chunk-iterations", type=int, default=10)
    p.add_argument("--chunks", type=int, default=3)
    p.add_argument("--graph-modes", nargs="+", default=["auto", "warp_staged", "none"], choices=WARP_GRAPH_MODES)
    p.add_argument("--env-set", action="append", metavar="NAME=VALUE", help="more env fields, as door-rl train takes")
    a = p.parse_args(argv)
    rows = []
    for mode in a.graph_modes:
        rows.append(one(a, mode))
        print(json.dumps(rows[-1]), flush=True)
        record = {"command": "python benchmarks/train_graph_modes.py " + " ".join(argv if argv is not None else sys.argv[1:]),
                  "date": records.today(), "host": platform.node(), "algo": a.algo, "env": a.env,
                  "num_envs": a.num_envs, "seeds": a.seeds, "unroll_length": a.unroll_length, "rows": rows}
        records.write_json(a.out, record)  # after every row: a killed call keeps what it measured
    device = next((r["device"] for r in rows if r.get("device")), "?")
    lines = [f"{device}, {record['date']}: `{record['command']}`", "",
             f"{a.algo}, {a.env}, {a.seeds} seeds x {a.num_envs} worlds, {a.unroll_length}-step unrolls, "
             f"chunks of {a.chunk_iterations} iterations", ""]
    table = []
    for r in rows:
        if "error" in r:
            table.append([r["graph_mode"], f"failed: {r['error'][-200:]!r}", "", "", "", ""])
            continue
        ms = f"{r['ms_per_env_step']:.2f}" if r["ms_per_env_step"] else "—"
        sps = f"{r['env_steps_per_s']:,.0f}" if r["env_steps_per_s"] else "—"
        table.append([r["graph_mode"], f"{r['compile_s']:.1f}", f"{r['to_first_chunk_s']:.1f}",
                      f"{r['later_chunk_median_s']:.2f}", ms, sps])
    lines.append(records.markdown_table(["graph mode", "compile s", "s to first chunk", "later chunk s",
                                         "ms per env step", "env steps/s"], table))
    Path(a.out).with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
