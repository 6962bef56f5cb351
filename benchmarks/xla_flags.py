"""XLA's GPU compile options against the training step's compile time and its speed.

A training step's compile on a GPU is XLA's pipeline plus its autotuning: XLA times candidate
kernels for every matrix multiply (Triton tilings and cuBLAS algorithms) and checks their results.
Each variant below is one `benchmarks/profile_iteration.py` process with that `XLA_FLAGS` (JAX's
persistent cache off, so every compile is a cold one), which reports the compile time, the ms per
env step of the compiled program, and its matrix multiplies' share of the kernel time. A variant
is worth keeping only if it compiles faster and runs as fast: the record's "chosen" is the
fastest-compiling variant whose every algorithm's ms per env step is within `--tolerance` of the
default's ("default" when none is); `--choose-from` prints that choice over several runs' rows.

    python benchmarks/xla_flags.py --out xla_flags.json [--algos ppo improved_ppo trpo]
        [--variants default cublas autotune0 ...] [--num-envs 2048] [--seeds 1]
    python benchmarks/xla_flags.py --choose-from a.json b.json   # the choice over several runs' rows

A variant that failed for one algorithm, or was not measured for it, is not a candidate: on an
H100 (2026-12-24) "cublas" compiled PPO 1.6x faster at its speed and then failed at run time for
TRPO (cublasLt: "the requested functionality is not supported").

Small mode for a CPU (the flags are accepted and change nothing there): --algos ppo --variants
default cublas --num-envs 4 --unroll-length 4 --iterations 1 --set num_minibatches=2.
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

from door_rl.io import records

HERE = Path(__file__).resolve().parent

VARIANTS = {
    "default": "",
    # Autotuning without filling the candidates' buffers and checking their results.
    "autotune1": "--xla_gpu_autotune_level=1",
    # Matrix multiplies by cuBLAS only: no Triton tilings to generate and time.
    "cublas": "--xla_gpu_enable_triton_gemm=false",
    "cublas_autotune0": "--xla_gpu_enable_triton_gemm=false --xla_gpu_autotune_level=0",
    # cuBLAS without its Lt interface: "cublas" failed at run time inside cublasLtMatmul for TRPO on
    # an H100 (2026-12-24), so the plain cuBLAS path is the next candidate.
    "cublas_legacy": "--xla_gpu_enable_triton_gemm=false --xla_gpu_enable_cublaslt=false",
    # No autotuning at all (measured 2026-12-24 on an H200: 16.3 -> 9.9 s, but 15 % slower).
    "autotune0": "--xla_gpu_autotune_level=0",
}


def run_variant(a, algo: str, variant: str) -> dict:
    out = Path(tempfile.mkdtemp(prefix="door_rl_xla_")) / f"{algo}_{variant}.json"
    cmd = [sys.executable, str(HERE / "profile_iteration.py"), "--algo", algo, "--num-envs", str(a.num_envs),
           "--seeds", str(a.seeds), "--unroll-length", str(a.unroll_length), "--iterations", str(a.iterations),
           "--out", str(out)]
    for item in a.set:
        cmd += ["--set", item]
    flags = " ".join(f for f in (os.environ.get("XLA_FLAGS", ""), VARIANTS[variant]) if f)
    env = dict(os.environ, XLA_FLAGS=flags, JAX_ENABLE_COMPILATION_CACHE="false")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    t0 = time.perf_counter()
    try:
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=a.timeout_s)
    except subprocess.TimeoutExpired:
        return {"algo": algo, "variant": variant, "flags": VARIANTS[variant], "error": f"over {a.timeout_s} s"}
    process_s = time.perf_counter() - t0
    if done.returncode != 0 or not out.exists():
        # MuJoCo Warp logs every module it loads, and at exit too: without those lines the tail shows
        # the cause (on the H100 the kept tail of one failure was only such lines).
        lines = (done.stderr or done.stdout).splitlines()
        text = "\n".join(ln for ln in lines if not ln.startswith(("Module ", "Warp ")))
        return {"algo": algo, "variant": variant, "flags": VARIANTS[variant], "returncode": done.returncode,
                "error": text[-1500:]}
    rec = json.loads(out.read_text())
    groups = rec["trace"].get("groups", {})
    total = sum(g["ns"] for g in groups.values()) or None
    matmul = groups.get("matmul", {}).get("ns", 0)
    return {"algo": algo, "variant": variant, "flags": VARIANTS[variant], "device": rec["device"],
            "compile_s": rec["compile_s"], "ms_per_env_step": rec["ms_per_env_step"],
            "env_steps_per_s": rec["env_steps_per_s"], "matmul_share": matmul / total if total else None,
            "matmul_ms_per_call": matmul / 1e6 if total else None, "process_s": process_s}


def choose(rows: list[dict], tolerance: float) -> dict:
    """The variant that compiles fastest (summed over the algorithms) among those whose every
    algorithm runs within `tolerance` of the default's ms per env step; the default if none."""
    by_variant: dict[str, dict[str, dict]] = {}
    for r in rows:
        if "error" not in r:
            by_variant.setdefault(r["variant"], {})[r["algo"]] = r
    base = by_variant.get("default")
    if not base:
        raise ValueError("choose: no default row measured to compare against")
    fit = []
    for variant, algos in by_variant.items():
        if set(algos) != set(base):
            continue  # a variant that failed for one algorithm is not a candidate
        if all(algos[k]["ms_per_env_step"] <= (1 + tolerance) * base[k]["ms_per_env_step"] for k in base):
            fit.append((sum(r["compile_s"] for r in algos.values()), variant))
    compile_s, variant = min(fit)
    return {"variant": variant, "flags": VARIANTS[variant], "compile_s_sum": compile_s,
            "default_compile_s_sum": sum(r["compile_s"] for r in base.values()), "tolerance": tolerance}


def table(rows: list[dict]) -> str:
    cells = []
    for r in rows:
        if "error" in r:
            cells.append([r["algo"], r["variant"], f"`{r['flags']}`", f"failed: {r['error'][-120:]!r}", "", "", ""])
            continue
        share = f"{r['matmul_share']:.1%}" if r["matmul_share"] is not None else "-"
        cells.append([r["algo"], r["variant"], f"`{r['flags'] or '(none)'}`", f"{r['compile_s']:.1f}",
                      f"{r['ms_per_env_step']:.2f}", share, f"{r['process_s']:.0f}"])
    return records.markdown_table(["algorithm", "variant", "XLA_FLAGS", "compile s", "ms per env step", "matmul share",
                                   "process s"], cells)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--algos", nargs="+", default=["ppo", "improved_ppo", "trpo"])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--num-envs", type=int, default=2048, help="worlds per seed")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--unroll-length", type=int, default=32)
    p.add_argument("--iterations", type=int, default=2, help="iterations per timed call")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="passed to profile_iteration.py")
    p.add_argument("--timeout-s", type=float, default=120.0, help="per process")
    p.add_argument("--tolerance", type=float, default=0.03, help="slowdown allowed against the default's speed")
    p.add_argument("--choose-from", nargs="+", metavar="JSON",
                   help="measure nothing: print the variant chosen over these earlier outputs' rows together")
    a = p.parse_args(argv)
    if a.choose_from:
        rows = [r for f in a.choose_from for r in json.loads(Path(f).read_text())["rows"]]
        chosen = choose(rows, a.tolerance)
        records.write_json(a.out, {"choose_from": a.choose_from, "chosen": chosen})
        print(chosen["variant"])
        return 0
    if "default" not in a.variants:
        p.error("--variants: include 'default', the speed every other variant is compared with")
    rows = []
    record = {"command": "python benchmarks/xla_flags.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "date": records.today(), "host": platform.node(), "rows": rows}
    for algo in a.algos:
        for variant in a.variants:
            rows.append(run_variant(a, algo, variant))
            records.write_json(a.out, record)  # a killed call keeps what it measured
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    if any("error" not in r and r["variant"] == "default" for r in rows):
        record["chosen"] = choose(rows, a.tolerance)
    records.write_json(a.out, record)
    device = next((r["device"] for r in rows if "device" in r), "?")
    lines = [f"{device}, {record['date']}: `{record['command']}`", "", table(rows)]
    if "chosen" in record:
        c = record["chosen"]
        lines += ["", f"chosen: {c['variant']} (`{c['flags'] or '(none)'}`): compile {c['compile_s_sum']:.1f} s "
                      f"summed against the default's {c['default_compile_s_sum']:.1f} s, every algorithm within "
                      f"{c['tolerance']:.0%} of the default's speed"]
    Path(a.out).with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0 if rows and all("error" not in r for r in rows if r["variant"] == "default") else 1


if __name__ == "__main__":
    raise SystemExit(main())
