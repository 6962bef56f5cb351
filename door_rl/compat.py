"""Compatibility shims between the versions of our dependencies: one call, `ensure_brax_compat()`.

Why it exists: Brax's trainers (brax 0.14.2: `brax.training.agents.ppo.train`, also SAC, APG and
`brax.training.pmap.bcast_local_devices`) call `jax.device_put_replicated` to copy the training
state onto each local device. JAX deprecated that function (with `jax.device_put_sharded`) in
0.8.1 and removed it from the public namespace in 0.10.0: reading `jax.device_put_replicated`
now raises AttributeError ("... is deprecated; use jax.device_put instead"), so Brax's PPO
fails before its first step (google/brax#671). Our own trainer (`door_rl.algos`) does not use
Brax's trainers; only code that runs them (tests/test_adapters.py,
benchmarks/train_throughput.py) needs this.

What it does: where `jax.device_put_replicated` is missing, `ensure_brax_compat()` installs
`device_put_replicated` below in its place, with the semantics of the removed function (each
leaf stacked once per device along a new leading axis, slice i on device i). Where jax still has
a working one, it does nothing. It never changes the behaviour of a jax that has the function.

When it can be removed: once the brax version in constraints.txt no longer calls
`jax.device_put_replicated` (`grep -rn device_put_replicated .venv/lib/python3*/site-packages/brax`
prints nothing), or jax's lower bound in pyproject.toml is below 0.10 again. Then delete this
module and its calls (tests/test_adapters.py, benchmarks/train_throughput.py) and
tests/test_compat.py.

Layer: compat (imports nothing of door_rl).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["device_put_replicated", "ensure_brax_compat"]

_AXIS = "_device_put_replicated"


def _jax_attr(name: str):
    """`jax.<name>`, or None where reading it raises (jax >= 0.10 for the removed device_put_*)."""
    with warnings.catch_warnings():
        # jax 0.8.1 - 0.9.x still have both functions but warn when they are read.
        warnings.simplefilter("ignore", DeprecationWarning)
        try:
            return getattr(jax, name)
        except AttributeError:
            return None


def device_put_replicated(x: Any, devices: Sequence[jax.Device]) -> Any:
    """Stand-in for the removed `jax.device_put_replicated(x, devices)`, from public jax API only.

    Returns `x` (an array, scalar or pytree of them) with every leaf broadcast along a new leading
    axis of size `len(devices)`, slice i placed on `devices[i]` (a sharded `jax.Array` over a 1-D
    mesh of `devices`), as the removed function did. The devices must be addressable by this
    process (Brax passes `jax.local_devices()[:n]`).
    """
    devices = list(devices)
    if not devices:
        raise ValueError("`devices` argument to `device_put_replicated` must be a non-empty sequence.")
    put_sharded = _jax_attr("device_put_sharded")
    if put_sharded is not None:
        # Where jax still has device_put_sharded, the old function was exactly this.
        return put_sharded([x] * len(devices), devices)
    sharding = NamedSharding(Mesh(np.array(devices), (_AXIS,)), PartitionSpec(_AXIS))

    def replicate(leaf):
        if not isinstance(leaf, (np.ndarray, jax.Array)) or getattr(leaf, "weak_type", False):
            # A Python or NumPy scalar (jax.device_put's dtype rules), or a weakly typed jax array
            # (in practice a scalar): it stays weakly typed, as in the old function, which
            # make_array_from_single_device_arrays would drop. Small, so stacked in one place first.
            value = jax.device_put(leaf, devices[0])
            return jax.device_put(jnp.broadcast_to(value, (len(devices), *value.shape)), sharding)
        # An array: one copy per device, never the whole stack on one device.
        first = jax.device_put(leaf[None], devices[0])
        shards = [first] + [jax.device_put(first, d) for d in devices[1:]]
        return jax.make_array_from_single_device_arrays((len(devices), *leaf.shape), sharding, shards)

    return jax.tree.map(replicate, x)


def ensure_brax_compat() -> bool:
    """Make the installed jax usable by Brax's trainers; returns whether it changed anything.

    Idempotent: installs `device_put_replicated` (above) as `jax.device_put_replicated` only
    where jax has no working one, so a second call, or a call on a jax that still has the
    function, returns False and leaves jax alone. Call it before `brax.training.agents.*.train`.
    """
    if callable(_jax_attr("device_put_replicated")):
        return False
    jax.device_put_replicated = device_put_replicated
    return True
