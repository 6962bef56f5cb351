"""Time to the first training iteration on a machine without MuJoCo Warp's kernel cache, with the
parallel kernel build (door_rl/envs/warp_kernels.py) on and off.

Each variant is a fresh `door-rl train` process with an empty Warp kernel cache (WARP_CACHE_PATH
in a new temporary folder) and no JAX compilation cache, i.e. what a user's first run on a new
GPU box pays. It trains `--chunks` chunks of `--chunk-iterations` iterations and reads the run's
summary: time to the end of the first chunk (process start excluded, compile and kernel builds
included), the first chunk against the later ones, and the prebuild's own time. Then two reruns
with the Warp cache the previous one left: JAX's compilation cache off, and warm (a rerun of the
same run as the command line makes it, door_rl/training/compile_cache.py).

    python benchmarks/first_iteration.py --out first_iteration.json [--env DoorReach] [--num-envs 2048]
        [--seed-cache DIR]

--seed-cache DIR fills the first run's otherwise empty Warp cache with DIR's contents first: a
cache built ahead of time for this GPU's architecture on another machine
(`benchmarks/warp_cache_aot.py`), as a user would carry it to a new GPU box.

Small mode for a CPU (a few minutes on two cores): --num-envs 16 --unroll-length 8.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from door_rl.io import records


def one(env: str, num_envs: int, unroll: int, chunk_iterations: int, chunks: int, prebuild: bool,
        cache: str, workers: int | None, jax_cache: str = "") -> dict:
    run_dir = Path(tempfile.mkdtemp(prefix="door_rl_first_")) / "run"
    # jax_cache "": JAX's persistent compilation cache off (what a first run on a machine pays).
    # CUDA_CACHE_PATH: the CUDA driver's own JIT cache (~/.nv/ComputeCache by default) outlives a
    # run too; pointed with the Warp cache at this variant's folder, a second run of the script on
    # one machine measures what its first did (2026-12-21: with only the Warp cache fresh, a
    # machine that had built the env's kernels once prebuilt them in 13 s, its first time 56 s).
    environ = dict(os.environ, WARP_CACHE_PATH=cache, CUDA_CACHE_PATH=os.path.join(cache, "cuda"),
                   DOOR_RL_WARP_PREBUILD="1" if prebuild else "0", JAX_COMPILATION_CACHE_DIR=jax_cache)
    if workers is not None:
        environ["DOOR_RL_WARP_PREBUILD_WORKERS"] = str(workers)
    cmd = [sys.executable, "-m", "door_rl.cli", "train", "--env", env, "--num-envs", str(num_envs),
           "--unroll-length", str(unroll), "--num-minibatches", "4", "--chunk-iterations", str(chunk_iterations),
           "--total-steps", str(num_envs * unroll * chunk_iterations * chunks), "--seeds", "1",
           "--eval-episodes", "8", "--tensorboard", "false", "--out", str(run_dir)]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=environ, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    summary = json.loads((run_dir / "summary.json").read_text())
    pre = summary.get("warp_prebuild") or {}
    return {"prebuild": prebuild, "warm_cache": False, "jax_cache": bool(jax_cache), "process_wall_s": wall,
            "to_first_chunk_s": summary["to_first_chunk_s"], "first_chunk_s": summary["first_chunk_s"],
            "later_chunk_median_s": summary["later_chunk_median_s"], "compile_s": summary["compile_s"],
            "prebuild_modules": pre.get("modules"), "prebuild_s": (pre["define_s"] + pre["build_s"]) if pre else None,
            "prebuild_workers": pre.get("workers"), "device": summary["device"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--env", default="DoorReach")
    p.add_argument("--num-envs", type=int, default=2048)
    p.add_argument("--unroll-length", type=int, default=32)
    p.add_argument("--chunk-iterations", type=int, default=4)
    p.add_argument("--chunks", type=int, default=3)
    p.add_argument("--workers", type=int, default=None, help="prebuild threads (default: door_rl's)")
    p.add_argument("--seed-cache", help="a Warp kernel cache (warp_cache_aot.py's --cache-dir) copied into the "
                                        "first run's cache before it starts")
    p.add_argument("--skip-no-prebuild", action="store_true",
                   help="skip the row without the parallel prebuild (its ~2 minutes on a GPU machine)")
    a = p.parse_args(argv)
    rows = []
    args = (a.env, a.num_envs, a.unroll_length, a.chunk_iterations, a.chunks)
    # The prebuild (what `door-rl train` does) first: on a fresh machine the first row is the
    # machine's very first run, whatever caches outside WARP_CACHE_PATH / CUDA_CACHE_PATH hold.
    for i, prebuild in enumerate((True,) if a.skip_no_prebuild else (True, False)):
        cache = tempfile.mkdtemp(prefix="door_rl_warpcache_")
        seeded = bool(a.seed_cache) and i == 0
        if seeded:
            shutil.copytree(a.seed_cache, cache, dirs_exist_ok=True)
        rows.append({**one(*args, prebuild=prebuild, cache=cache, workers=a.workers), "seeded_cache": seeded})
        print(json.dumps(rows[-1]), flush=True)
    rows.append({**one(*args, prebuild=True, cache=cache, workers=a.workers), "warm_cache": True})
    print(json.dumps(rows[-1]), flush=True)
    # A rerun on the same machine as `door-rl` makes it: both caches warm (the first fills JAX's).
    jax_cache = tempfile.mkdtemp(prefix="door_rl_jaxcache_")
    one(*args, prebuild=True, cache=cache, workers=a.workers, jax_cache=jax_cache)
    rows.append({**one(*args, prebuild=True, cache=cache, workers=a.workers, jax_cache=jax_cache), "warm_cache": True})
    print(json.dumps(rows[-1]), flush=True)
    record = {"command": "python benchmarks/first_iteration.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "date": records.today(), "host": platform.node(), "cpus": os.cpu_count(),
              "env": a.env, "num_envs": a.num_envs, "unroll_length": a.unroll_length, "rows": rows}
    records.write_json(a.out, record)
    table = []
    for r in rows:
        pre = f"{r['prebuild_s']:.1f} ({r['prebuild_modules']}, {r['prebuild_workers']})" if r["prebuild_s"] is not None else "—"
        later = f"{r['later_chunk_median_s']:.2f}" if r["later_chunk_median_s"] is not None else "—"
        state = "warm" if r["warm_cache"] else ("carried" if r.get("seeded_cache") else "empty")
        table.append([state, "warm" if r["jax_cache"] else "off", "on" if r["prebuild"] else "off", pre,
                      f"{r['to_first_chunk_s']:.1f}", f"{r['compile_s']:.1f}", f"{r['first_chunk_s']:.1f}", later,
                      f"{r['process_wall_s']:.1f}"])
    lines = [f"{rows[0]['device']}, {record['date']}, {os.cpu_count()} CPUs: `{record['command']}`", "",
             records.markdown_table(["Warp cache", "JAX cache", "parallel prebuild", "prebuild s (modules, threads)",
                                     "s to first chunk", "compile s", "first chunk s", "later chunks s", "process s"],
                                    table)]
    Path(a.out).with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
