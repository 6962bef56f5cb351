"""door_rl.compat: the jax.device_put_replicated stand-in that Brax's trainers need (no training here)."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl import compat

_MISSING = object()


@pytest.fixture
def jax_as_installed():
    """jax without any stand-in set earlier in the session (by another test); restored afterwards."""
    saved = vars(jax).pop("device_put_replicated", _MISSING)
    yield
    vars(jax).pop("device_put_replicated", None)
    if saved is not _MISSING:
        jax.device_put_replicated = saved


def _has_working_device_put_replicated() -> bool:
    try:
        return callable(jax.device_put_replicated)
    except AttributeError:
        return False


def _shard_devices(y):
    """The device of each slice along the leading axis, in order."""
    return [s.device for s in sorted(y.addressable_shards, key=lambda s: s.index[0].start or 0)]


def test_ensure_brax_compat_is_idempotent(jax_as_installed):
    missing = not _has_working_device_put_replicated()
    assert compat.ensure_brax_compat() is missing
    installed = jax.device_put_replicated
    assert callable(installed)
    assert compat.ensure_brax_compat() is False
    assert compat.ensure_brax_compat() is False
    assert jax.device_put_replicated is installed


def test_ensure_brax_compat_leaves_a_working_jax_alone(jax_as_installed, monkeypatch):
    def working(x, devices):
        return x

    monkeypatch.setattr(jax, "device_put_replicated", working, raising=False)
    assert compat.ensure_brax_compat() is False
    assert jax.device_put_replicated is working


def test_device_put_replicated_stacks_x_once_per_device(jax_as_installed):
    compat.ensure_brax_compat()
    devices = jax.devices()
    x = jnp.arange(6.0, dtype=jnp.float32).reshape(2, 3)
    y = jax.device_put_replicated(x, devices)
    assert y.shape == (len(devices), *x.shape)
    assert y.dtype == x.dtype
    np.testing.assert_array_equal(np.asarray(y), np.stack([np.asarray(x)] * len(devices)))
    assert _shard_devices(y) == devices


def test_device_put_replicated_on_a_pytree(jax_as_installed):
    compat.ensure_brax_compat()
    devices = jax.devices()
    n = len(devices)
    tree = {"w": np.ones((3, 2), np.float32), "b": (jnp.zeros(4, jnp.int32), 1.5), "step": 7,
            "key": jax.random.PRNGKey(0)}
    y = jax.device_put_replicated(tree, devices)
    assert jax.tree.structure(y) == jax.tree.structure(tree)
    for leaf, out in zip(jax.tree.leaves(tree), jax.tree.leaves(y)):
        leaf = np.asarray(leaf)
        assert out.shape == (n, *leaf.shape)
        np.testing.assert_array_equal(np.asarray(out), np.stack([leaf] * n))
    # jax.device_put's dtype rules for Python scalars.
    assert y["step"].dtype == jnp.asarray(7).dtype and y["b"][1].dtype == jnp.asarray(1.5).dtype


def test_slice_i_lands_on_device_i_across_several_devices():
    # Four CPU devices need a fresh process (XLA reads the flag when the backend starts).
    code = textwrap.dedent("""
        import jax, jax.numpy as jnp, numpy as np
        from door_rl import compat
        compat.ensure_brax_compat()
        devices = jax.devices()
        assert len(devices) == 4, devices
        x = {"a": jnp.arange(6.0).reshape(2, 3), "s": 2.0, "key": jax.random.key(1)}
        for devs in (devices, devices[::-1], devices[1:3]):
            y = jax.device_put_replicated(x, devs)
            for out in jax.tree.leaves(y):
                shards = sorted(out.addressable_shards, key=lambda s: s.index[0].start or 0)
                assert [s.device for s in shards] == list(devs), (shards, devs)
            np.testing.assert_array_equal(y["a"], np.stack([np.asarray(x["a"])] * len(devs)))
            assert y["s"].shape == (len(devs),) and y["key"].shape == (len(devs),)
        # What Brax does with the result: feed it to a pmapped step over the same devices.
        out = jax.pmap(lambda t: t["a"] * t["s"])(jax.device_put_replicated(x, devices))
        np.testing.assert_array_equal(out, np.stack([np.arange(6.0).reshape(2, 3) * 2] * 4))
        print("ok")
    """)
    flags = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr[-3000:]
