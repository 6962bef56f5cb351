"""Shared fixtures: one compiled scene and one jitted expert for the whole session.

JAX's persistent compilation cache is switched on for the session (a fresh folder each time),
before JAX is imported: the notebooks' kernels and the command-line subprocesses inherit it and
reuse what the tests compiled with the same shapes (it changes no result, only compile time).
"""

import os
import tempfile

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="door_rl_jax_cache_")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import pytest  # noqa: E402

from door_rl.sim import DoorScene  # noqa: E402


@pytest.fixture(scope="session")
def scene() -> DoorScene:
    # Tests reset the scene before use; sharing it saves recompiling the model per test.
    return DoorScene()
