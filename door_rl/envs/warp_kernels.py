"""MuJoCo Warp's kernels built in parallel before the first step.

MuJoCo Warp compiles each kernel module the first time one of its kernels is launched, and a
step launches its kernels one after another, so on a machine without Warp's kernel cache the
first step compiles some forty modules in series (minutes on a GPU machine, docs/benchmarks.md). Warp can compile a list of modules on a thread pool (`wp.force_load(...,
max_workers=N)`), but many of MuJoCo Warp's kernels only come into being during a step: they are
made by factory functions specialised on the model's options and array sizes.

`prebuild` therefore runs MuJoCo Warp's own `step` and `forward` once on a one-world copy of the
model with every kernel launch *recorded instead of executed* (and the solver's graph-conditional
loop body run once), which defines the same kernels the step will launch, then compiles their
modules on `max_workers` threads. The recorded pass reads no results, so the garbage it leaves in
its private data does not matter; nothing outside this function sees that data. Modules whose
specialisation differs in the batched run (arrays that become per-world under vmap) are simply
compiled on first launch, as without the prebuild. With Warp's kernel cache warm, the prebuild
only loads binaries (well under a second).

Switch it off with DOOR_RL_WARP_PREBUILD=0; DOOR_RL_WARP_PREBUILD_WORKERS sets the thread count
(default: the CPU count, at most 16).

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import threading
import time
import warnings

_DONE: dict[tuple, "PrebuildReport"] = {}
_LOCK = threading.Lock()


@dataclasses.dataclass(frozen=True)
class PrebuildReport:
    modules: int  # distinct kernel modules the step and forward launch
    define_s: float  # the recorded pass
    build_s: float  # compiling (or loading from Warp's cache) on the thread pool
    workers: int


def enabled() -> bool:
    return os.environ.get("DOOR_RL_WARP_PREBUILD", "1") not in ("0", "false", "no")


def default_workers() -> int:
    value = os.environ.get("DOOR_RL_WARP_PREBUILD_WORKERS")
    if value is not None:
        try:
            workers = int(value)
        except ValueError:
            raise ValueError(f"DOOR_RL_WARP_PREBUILD_WORKERS must be an integer >= 1, got {value!r}") from None
        if workers < 1:
            raise ValueError(f"DOOR_RL_WARP_PREBUILD_WORKERS must be an integer >= 1, got {workers}")
        return workers
    return max(1, min(os.cpu_count() or 1, 16))


@contextlib.contextmanager
def _recorded_launches():
    """Within the block, kernel launches from this thread are recorded (module, block_dim) and not
    run; a graph-conditional loop or branch runs its body once so its launches are recorded too.
    Other threads launch as usual."""
    import warp as wp

    me = threading.get_ident()
    launches: dict[tuple[str, int | None], object] = {}
    saved = {name: getattr(wp, name) for name in ("launch", "launch_tiled", "capture_while", "capture_if")}

    def recorder(name):
        def launch(kernel, *args, **kwargs):
            if threading.get_ident() != me:
                return saved[name](kernel, *args, **kwargs)
            launches[(kernel.module.name, kwargs.get("block_dim"))] = kernel.module

        return launch

    launch, launch_tiled = recorder("launch"), recorder("launch_tiled")

    def capture_while(condition, while_body, stream=None, **kwargs):
        if threading.get_ident() != me:
            return saved["capture_while"](condition, while_body, stream=stream, **kwargs)
        if callable(while_body):
            while_body(**kwargs)

    def capture_if(condition, on_true=None, on_false=None, stream=None, **kwargs):
        if threading.get_ident() != me:
            return saved["capture_if"](condition, on_true=on_true, on_false=on_false, stream=stream, **kwargs)
        for branch in (on_true, on_false):
            if callable(branch):
                branch(**kwargs)

    with _LOCK:
        wp.launch, wp.launch_tiled, wp.capture_while, wp.capture_if = launch, launch_tiled, capture_while, capture_if
        try:
            yield launches
        finally:
            for name, fn in saved.items():
                setattr(wp, name, fn)


def prebuild(mj_model, impl_options=None, naconmax: int | None = None, njmax: int | None = None,
             workers: int | None = None, key=None) -> PrebuildReport | None:
    """Compiles the kernel modules MuJoCo Warp's step and forward launch for `mj_model` on
    `workers` threads (once per process per `key`). `impl_options`: the MJX model's warp options
    (`mjx_model.opt._impl`), copied onto the one-world model so that the same kernel variants are
    made; `naconmax` / `njmax` as the env allocates them. Returns None when switched off, or
    (with a warning) when it fails: the kernels then build at first launch."""
    if not enabled():
        return None
    if key is not None and key in _DONE:
        return _DONE[key]
    workers = default_workers() if workers is None else workers
    try:
        report = _prebuild(mj_model, impl_options, naconmax, njmax, workers)
    except Exception as err:  # noqa: BLE001 (an optimisation: without it the kernels build at first launch)
        warnings.warn(f"MuJoCo Warp's kernels could not be prebuilt ({type(err).__name__}: {err}); they build "
                      "one by one at first launch instead", RuntimeWarning, stacklevel=2)
        report = None
    if key is not None:
        _DONE[key] = report
    return report


def step_modules(mj_model, impl_options=None, naconmax: int | None = None, njmax: int | None = None) -> dict:
    """{(module name, block_dim): module} of the kernels an env step launches for `mj_model`:
    MuJoCo Warp's step and forward (recorded on a one-world copy, arguments as for `prebuild`),
    MJX's own kernels around them, and the one-call substeps' latch kernel where an env defined it."""
    import warp as wp
    from mujoco.mjx.third_party import mujoco_warp as mjwarp

    m = mjwarp.put_model(mj_model)
    if impl_options is not None:
        names = {f.name for f in dataclasses.fields(m.opt)}
        for f in dataclasses.fields(impl_options):
            if f.name in names:
                setattr(m.opt, f.name, getattr(impl_options, f.name))
    d = mjwarp.make_data(mj_model, nworld=1, naconmax=naconmax, njmax=njmax)
    with _recorded_launches() as launches:
        mjwarp.step(m, d)
        mjwarp.forward(m, d)
    import mujoco.mjx.warp.ffi  # noqa: F401 (MJX's own kernels around the step, compiled with the rest)

    launches[("mujoco.mjx.warp.ffi", None)] = wp.get_module("mujoco.mjx.warp.ffi")
    # The one-call substeps' latch kernel (door_rl/envs/warp_substeps.py), defined when the env
    # was made, launched inside the step's call: built here too rather than during the capture.
    if "door_rl.envs.warp_substeps" in sys.modules:
        latch = wp.get_module("door_rl.envs.warp_substeps")
        if latch.kernels:
            launches[("door_rl.envs.warp_substeps", None)] = latch
    return launches


def _prebuild(mj_model, impl_options, naconmax, njmax, workers: int) -> PrebuildReport:
    import warp as wp

    t0 = time.perf_counter()
    launches = step_modules(mj_model, impl_options, naconmax, njmax)
    t1 = time.perf_counter()
    by_block_dim: dict[int | None, list] = {}
    for (_, block_dim), module in launches.items():
        by_block_dim.setdefault(block_dim, []).append(module)
    device = wp.get_device()
    for block_dim, modules in by_block_dim.items():
        wp.force_load(device=device, modules=modules, block_dim=block_dim, max_workers=workers)
    return PrebuildReport(modules=len({name for name, _ in launches}), define_s=t1 - t0,
                          build_s=time.perf_counter() - t1, workers=workers)


def last_report() -> PrebuildReport | None:
    """The report of this process's first prebuild that ran (None if none did)."""
    return next((r for r in _DONE.values() if r is not None), None)


def graph_mode(name: str):
    """`EnvConfig.warp_graph_mode` as the value `mjx.put_model(..., graph_mode=)` takes.

    None for "auto" and on a CPU (MJX picks its own default there; a CPU has no CUDA graphs).
    """
    import jax
    if name == "auto" or jax.default_backend() == "cpu":
        return None
    if name == "jax":
        # Measured on a GPU (docs/benchmarks.md): XLA cannot take MuJoCo Warp's
        # step into its own CUDA graph (the solver's loop is a conditional graph node, which a
        # child graph may not hold), and the first run of the step fails deep inside XLA.
        raise ValueError("EnvConfig.warp_graph_mode='jax' does not run the door tasks on a GPU (MuJoCo Warp's solver "
                         "loop is a conditional CUDA graph node, which XLA cannot nest in its graphs: "
                         "CUDA_ERROR_NOT_SUPPORTED); use 'auto', 'warp_staged' or 'none'")
    from mujoco.mjx.warp import types as mjxw_types
    return getattr(mjxw_types.GraphMode, name.upper())
