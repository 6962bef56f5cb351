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


# The suite runs on two workers, a file's tests on one (README: -n 2 --dist loadfile, with
# --no-loadscope-reorder in pyproject.toml's addopts so that this order is the order the files
# are handed out in). Handing out the longest files first keeps the two workers busy to the end
# instead of leaving one to run a long file alone (longest-first scheduling). Seconds per file,
# measured on the 2-core CI-like machine with `pytest -n 2 --dist loadfile --durations=0`;
# files not listed follow in collection order.
FILE_SECONDS = {
    "test_notebooks.py": 180,
    "test_parallel.py": 110,
    "test_checkpoint.py": 95,
    "test_detector_training.py": 85,
    "test_strict_success.py": 80,
    "test_envs.py": 75,
    "test_adapters.py": 70,
    "test_sweep.py": 60,
    "test_ppo.py": 55,
    "test_learners_cli.py": 50,
    "test_door_open_curriculum.py": 50,
    "test_export.py": 45,
}


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, (name, _) in enumerate(sorted(FILE_SECONDS.items(), key=lambda kv: -kv[1]))}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: within a file, as collected
