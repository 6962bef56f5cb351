"""An env step's physics substeps, and the latch between them, in one MuJoCo Warp call.

Each `mjx.step` with impl="warp" is one XLA FFI call into MuJoCo Warp, and every call costs the
host time of its own: warp-lang's handler reads the device pointer of each of the call's ~930
buffers (every field of the model and the data) and hashes them to find its CUDA graph, before
it launches that graph (`benchmarks/ffi_callback_overhead.py`: 0.17-0.39 ms per call on a
2-core CPU). Stepping the `n_substeps` physics steps of one control period as `n_substeps` such
calls, with the latch torque computed in JAX between them, made six calls per env step; at the
paper's small batches the GPU's kernels fill only about 3.6 ms of each 4.7 ms env step, and the
host's work is the likeliest thing it waits on (docs/benchmarks.md). Here the latch is a Warp kernel and the whole control period is one call:
the same MuJoCo Warp step, launched `n_substeps` times inside the call, each after the latch's
torque is written for the state it starts from, as the JAX loop did.

How: MJX's generated `_step_shim` (which rebuilds MuJoCo Warp's Model and Data from the FFI
buffers and calls `mjwarp.step`) is rebuilt from its code object with `mjwarp` replaced by a
stepper that runs the substeps, and MJX's `_step_jax_impl` (which marshals an `mjx.Data` into
that call) is rebuilt to call it. What `mjx.step` does to the call's result before returning it
is done here too (`_after_warp_step`: nothing on mujoco-mjx 3.17; on 4.2 the rotation matrices
derived from MuJoCo Warp's quaternions, which left out froze every `xmat` at its value before the
step: the arm's observation and the grasp test read them). All of it is private to mujoco-mjx:
`available()` checks that it is there as expected, and `DoorEnv` falls back to the per-substep loop (with a warning) when
they are not. The latch writes into a buffer of its own, copied from the call's `qfrc_applied`,
never into an input that XLA owns, so the returned data's `qfrc_applied` is the one it was given
(its hinge entry is recomputed before every substep, so nothing reads it).

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import functools
import inspect
import threading
import types

import jax

from door_rl.robot.door import LatchParams


# Every name `mjx.step`'s code refers to in the mujoco-mjx versions this module knows. Its Warp
# branch returns `mjxw_forward.step(m, d)` as it is (mujoco-mjx 3.17) or through
# `support.sync_warp_xmat` (4.2: MuJoCo Warp keeps orientations as quaternions, and MJX derives
# `xmat`, `ximat`, `geom_xmat` and `site_xmat` from them after the call). A name outside this set
# means `mjx.step` does something this module does not repeat, so the one-call step is not offered.
_KNOWN_STEP_NAMES = frozenset({
    "impl", "Impl", "WARP", "mjxw", "WARP_INSTALLED", "mujoco.mjx.warp", "forward", "step",
    "opt", "integrator", "IntegratorType", "EULER", "euler", "RK4", "rungekutta4", "IMPLICITFAST", "implicit",
    "NotImplementedError", "support", "sync_warp_xmat",
})


def _after_warp_step():
    """What `mjx.step` does to the Warp step's result before returning it, as a function of the data;
    None where its code refers to anything this module does not know."""
    try:
        from mujoco.mjx._src import forward as mjx_src_forward
        from mujoco.mjx._src import support
    except Exception:
        return None
    step = getattr(mjx_src_forward, "step", None)
    code = getattr(inspect.unwrap(step), "__code__", None) if callable(step) else None  # under its named_scope
    if code is None:
        return None
    names = set(code.co_names)
    if not names <= _KNOWN_STEP_NAMES:
        return None
    if "sync_warp_xmat" in names:
        return getattr(support, "sync_warp_xmat", None)
    return lambda d: d


def _mjx_parts():
    """MJX's Warp step pieces this module rebuilds, or None where this mujoco-mjx lays them out otherwise."""
    try:
        from mujoco.mjx.warp import ffi as mjx_ffi
        from mujoco.mjx.warp import forward as mjx_forward
    except Exception:  # no MuJoCo Warp in this install
        return None
    after = _after_warp_step()
    if after is None:
        return None
    shim = getattr(getattr(mjx_forward, "_step_shim", None), "__wrapped__", None)
    impl = getattr(mjx_forward, "_step_jax_impl", None)
    needed = ("format_args_for_warp", "marshal_jax_warp_callable", "marshal_custom_vmap")
    if not (isinstance(shim, types.FunctionType) and isinstance(impl, types.FunctionType)
            and "mjwarp" in shim.__code__.co_names and "_step_shim" in impl.__code__.co_names
            and all(hasattr(mjx_ffi, n) for n in needed)):
        return None
    return mjx_ffi, shim, impl, after


def available() -> bool:
    """Whether this mujoco-mjx's Warp step can be rebuilt with the substeps inside."""
    return _mjx_parts() is not None


def _latch_kernel(door_qpos: int, door_dof: int, handle_qpos: int, latch: LatchParams):
    """A Warp kernel writing `door.latch_torque` of each world's state into its hinge entry of `qfrc`."""
    import warp as wp

    stiffness, damping = float(latch.stiffness), float(latch.damping)
    closed, unlatch = float(latch.closed_tolerance_rad), float(latch.unlatch_angle_rad)

    @wp.kernel
    def latch_torque(qpos: wp.array2d(dtype=float), qvel: wp.array2d(dtype=float), qfrc: wp.array2d(dtype=float)):
        world = wp.tid()
        angle = qpos[world, door_qpos]
        engaged = float(0.0)
        if angle < closed and qpos[world, handle_qpos] < unlatch:  # door.latch_engaged
            engaged = float(1.0)
        qfrc[world, door_dof] = engaged * (-stiffness * angle - damping * qvel[world, door_dof])

    return latch_torque


@functools.lru_cache(maxsize=None)
def make_step(n_substeps: int, door_qpos: int, door_dof: int, handle_qpos: int, latch: LatchParams = LatchParams()):
    """`step(model, data) -> data`: `n_substeps` MuJoCo Warp steps with the latch torque set before
    each, in one FFI call; vmaps as `mjx.step` does (the worlds of every batch axis in one call).

    Same result as, per substep, `qfrc_applied[door_dof] = door.latch_torque(...)` then
    `mjx.step(model, data)`, except that the returned `qfrc_applied` is the one passed in.
    """
    parts = _mjx_parts()
    if parts is None:
        raise RuntimeError("this mujoco-mjx's Warp step cannot be rebuilt (warp_substeps.available() is False)")
    if n_substeps < 1:
        raise ValueError(f"n_substeps must be at least 1, got {n_substeps}")
    mjx_ffi, shim_code, impl_code, after_step = parts
    import warp as wp

    mjwarp = shim_code.__globals__["mjwarp"]
    latch_torque = _latch_kernel(int(door_qpos), int(door_dof), int(handle_qpos), latch)
    scratch: dict = {}  # (device, shape) -> the latch's qfrc_applied buffer, kept for the graphs that use it
    lock = threading.Lock()

    class _Substeps:
        """Stands in for the `mjwarp` module inside the rebuilt shim: its `step` runs the substeps."""

        @staticmethod
        def step(m, d):
            given = d.qfrc_applied
            with lock:
                key = (str(given.device), tuple(given.shape))
                if key not in scratch:
                    scratch[key] = wp.empty(given.shape, dtype=given.dtype, device=given.device)
                qfrc = scratch[key]
            wp.copy(qfrc, given)
            d.qfrc_applied = qfrc
            for _ in range(n_substeps):
                wp.launch(latch_torque, dim=d.nworld, inputs=[d.qpos, d.qvel, qfrc], device=given.device)
                mjwarp.step(m, d)

    name = f"_step_shim_{n_substeps}_substeps_with_latch"
    shim = types.FunctionType(shim_code.__code__, {**shim_code.__globals__, "mjwarp": _Substeps}, name,
                              shim_code.__defaults__, shim_code.__closure__)
    shim.__annotations__ = dict(shim_code.__annotations__)  # Warp reads the buffers' types from these
    shim.__kwdefaults__ = shim_code.__kwdefaults__
    shim = mjx_ffi.format_args_for_warp(shim)
    impl = types.FunctionType(impl_code.__code__, {**impl_code.__globals__, "_step_shim": shim},
                              f"_step_jax_impl_{n_substeps}_substeps", impl_code.__defaults__, impl_code.__closure__)

    @jax.custom_batching.custom_vmap
    @mjx_ffi.marshal_jax_warp_callable
    def warp_call(m, d):
        return impl(m, d)

    @warp_call.def_vmap
    @mjx_ffi.marshal_custom_vmap
    def warp_call_vmap(unused_axis_size, is_batched, m, d):
        return warp_call(m, d), is_batched[1]

    def step(m, d):
        # As `mjx.step` does after its own Warp call (on mujoco-mjx 4.2 the rotation matrices
        # derived from the quaternions; without it they keep the values of the state passed in).
        return after_step(warp_call(m, d))

    return step
