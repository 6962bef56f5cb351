"""The host's cost of one MuJoCo Warp FFI call that replays a cached CUDA graph, without a GPU.

Each env step calls MuJoCo Warp through XLA's FFI once per physics substep plus once more (six
calls with the default five substeps), and each call passes every field of the model and data as
its own buffer: 761 inputs and 168 in-place outputs at the paper's shape. On the replay path
(graph mode "auto"/"warp" with the graph already captured), warp-lang's Python handler reads every
buffer's device pointer through ctypes and hashes them to find the graph, before it launches it.
This re-creates that work with the same ctypes structures and times it on the host:

    python benchmarks/ffi_callback_overhead.py [--inputs 761] [--outputs 168] [--calls-per-step 6]

It prints microseconds per call and per env step. If that approaches the GPU's own work per env
step (docs/benchmarks.md: about 3.6 ms at 8 seeds x 16 worlds on an H200), the host bounds
training at small batches, and fewer calls per env step (the substeps in one call) would pay.
"""

from __future__ import annotations

import argparse
import ctypes
import platform
import time

from door_rl.io import records


class _Buffer(ctypes.Structure):
    """The head of XLA's FFI buffer record, as warp-lang reads it (only `data` is used here)."""

    _fields_ = [("struct_size", ctypes.c_size_t), ("extension_start", ctypes.c_void_p), ("dtype", ctypes.c_int),
                ("data", ctypes.c_void_p), ("rank", ctypes.c_int64), ("dims", ctypes.POINTER(ctypes.c_int64))]


def _buffers(n: int):
    records = [_Buffer(data=i + 1) for i in range(n)]
    table = (ctypes.POINTER(_Buffer) * n)(*[ctypes.pointer(r) for r in records])
    return records, table, ctypes.cast(table, ctypes.POINTER(ctypes.POINTER(_Buffer)))


def measure(inputs: int, outputs: int, calls: int = 200, repeats: int = 5) -> float:
    """Seconds per call (best of `repeats` runs of `calls`) to read and hash the buffers' pointers."""
    keep_in, _, ins = _buffers(inputs)  # the records must outlive the pointers to them
    keep_out, _, outs = _buffers(outputs)
    in_index, out_index = list(range(inputs)), list(range(outputs))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            ip = [ins[i].contents.data for i in in_index]
            op = [outs[i].contents.data for i in out_index]
            hash((0, 1, *ip, *op))
        best = min(best, (time.perf_counter() - t0) / calls)
    del keep_in, keep_out
    return best


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--inputs", type=int, default=761)
    p.add_argument("--outputs", type=int, default=168)
    p.add_argument("--calls-per-step", type=int, default=6, help="FFI calls per env step (substeps + 1)")
    p.add_argument("--calls", type=int, default=200)
    p.add_argument("--out", help="also write the result as JSON here")
    a = p.parse_args(argv)
    for name in ("inputs", "outputs", "calls_per_step", "calls"):
        if getattr(a, name) < (1 if name != "outputs" else 0):
            p.error(f"--{name.replace('_', '-')} must be at least {1 if name != 'outputs' else 0}")
    per_call = measure(a.inputs, a.outputs, a.calls)
    record = {"date": records.today(), "host": platform.node(), "python": platform.python_version(),
              "processor": platform.processor() or platform.machine(), "inputs": a.inputs, "outputs": a.outputs,
              "us_per_call": per_call * 1e6, "calls_per_step": a.calls_per_step,
              "ms_per_env_step": per_call * a.calls_per_step * 1e3}
    print(f"{record['us_per_call']:.0f} µs per call ({a.inputs} inputs, {a.outputs} outputs), "
          f"{record['ms_per_env_step']:.2f} ms per env step at {a.calls_per_step} calls (Python {record['python']})")
    if a.out:
        records.write_json(a.out, record)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
