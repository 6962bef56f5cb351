"""MuJoCo Warp's kernels for the door tasks compiled for a GPU architecture, on any machine.

A fresh GPU machine spends most of its first minutes building MuJoCo Warp's kernel modules from
source (docs/benchmarks.md: 109 s of a 168 s first iteration on an H200, the slowest module
bounding it). The modules depend on the model, its options and warp-lang's version, not on the
machine, and warp-lang compiles CUDA code with NVRTC, which needs no GPU. So this builds them
ahead of time: it records which modules the tasks' step and forward launch (as
`door_rl.envs.warp_kernels.prebuild` does), compiles each for `--arch` (90: H100 and H200) into
Warp's kernel-cache layout under `--cache-dir`, on `--workers` threads, and reports each
module's compile time and the cache's size. Copy the folder to a GPU machine and point
`WARP_CACHE_PATH` at it (or merge it into `~/.cache/warp`): its first run then loads the
binaries instead of building them.

    python benchmarks/warp_cache_aot.py --arch 90 --cache-dir warp_cache_sm90 [--tasks DoorReach DoorOpen]
        [--out warp_cache_sm90.json]

Modules that only come into being under the training's batch (specialised per world count) are
not in the recorded set and still build at first launch, as with the prebuild.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import os
import platform
import sys
import time
from pathlib import Path

from door_rl.io import records


def _modules(task: str) -> dict:
    """{(module name, block_dim): module} that `task`'s env step launches, as the prebuild finds them."""
    from door_rl import envs
    from door_rl.envs import warp_kernels

    env = envs.make(task, impl="warp", max_worlds=1)  # defines the one-call substeps' latch kernel too
    return warp_kernels.step_modules(env.mj_model, env.mjx_model.opt._impl, env.config.naconmax, env.config.njmax)


def compile_module(module, block_dim, arch: int) -> float:
    """Seconds to compile `module` (its `block_dim` variant; None: the module's default) for `arch`
    into the kernel cache, named as a launch on such a GPU looks it up (about 0 when it is there).

    `wp.compile_aot_module` takes no block_dim, and MuJoCo Warp launches some modules with their
    own, which is part of the module's hash: so the variant is compiled through warp-lang 1.20's
    `Module._compile` with the options that launch resolves (`Module.resolve_options`)."""
    import warp as wp

    bd = module.options["block_dim"] if block_dim is None else block_dim
    t0 = time.perf_counter()
    module._compile(None, output_arch=arch, options=module.resolve_options(wp.config, bd))
    return time.perf_counter() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability x10 (90: H100, H200)")
    p.add_argument("--cache-dir", required=True, help="the kernel cache to fill (WARP_CACHE_PATH on the GPU machine)")
    p.add_argument("--tasks", nargs="+", default=["DoorReach", "DoorOpen"])
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--out", help="also write the per-module times as JSON here")
    a = p.parse_args(argv)
    if not 50 <= a.arch <= 200:
        p.error(f"--arch must be a compute capability x10 between 50 and 200, got {a.arch}")
    if a.workers < 1:
        p.error(f"--workers must be at least 1, got {a.workers}")
    # Before warp is imported: the cache to fill, and no prebuild for the CPU when the envs are made.
    os.environ["WARP_CACHE_PATH"] = str(Path(a.cache_dir).resolve())
    os.environ["DOOR_RL_WARP_PREBUILD"] = "0"
    import warp as wp

    wp.config.quiet = True
    wp.init()
    from door_rl import envs

    unknown = [t for t in a.tasks if t not in envs.names()]
    if unknown:
        p.error(f"--tasks: unknown task(s) {unknown}; known: {list(envs.names())}")
    t0 = time.perf_counter()
    launches = {}
    for task in a.tasks:
        launches.update(_modules(task))
    record_s = time.perf_counter() - t0
    rows = []
    t1 = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(max_workers=a.workers) as pool:
        futures = {pool.submit(compile_module, mod, bd, a.arch): (name, bd) for (name, bd), mod in launches.items()}
        for fut in concurrent.futures.as_completed(futures):
            name, bd = futures[fut]
            rows.append({"module": name, "block_dim": bd, "compile_s": fut.result()})
    build_s = time.perf_counter() - t1
    files = [f for f in Path(a.cache_dir).rglob("*") if f.is_file()]
    binaries = [f for f in files if f.name.endswith((f".sm{a.arch}.cubin", f".sm{a.arch}.ptx"))]
    rows.sort(key=lambda r: -r["compile_s"])
    record = {"date": records.today(), "host": platform.node(), "cpus": os.cpu_count(),
              "warp": wp.config.version, "arch": a.arch, "tasks": a.tasks, "workers": a.workers,
              "modules": len(rows), "record_s": record_s, "build_s": build_s,
              "compile_s_sum": sum(r["compile_s"] for r in rows), "binaries": len(binaries),
              "binary_bytes": sum(f.stat().st_size for f in binaries),
              "cache_bytes": sum(f.stat().st_size for f in files), "slowest": rows[:10], "rows": rows}
    print(f"{len(rows)} modules for sm_{a.arch} in {build_s:.1f} s on {a.workers} threads "
          f"(sum {record['compile_s_sum']:.1f} s; slowest {rows[0]['module'][:60]} {rows[0]['compile_s']:.1f} s); "
          f"{len(binaries)} binaries, {record['binary_bytes'] / 1e6:.1f} MB ({record['cache_bytes'] / 1e6:.1f} MB "
          f"with sources) in {a.cache_dir}")
    if a.out:
        records.write_json(a.out, record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
