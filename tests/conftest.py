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

# XLA's CPU backend at LLVM optimisation level 0 for the tests (and the subprocesses and notebook
# kernels they start, which inherit it): most of this suite's time is compiling small programs
# that then run briefly. Measured on this workplace's 2-core CPU, 2026-12-24: test_ppo.py 41 -> 33 s,
# test_strict_success.py with test_chunks.py 100 -> 72 s. Every comparison the suite makes is
# between programs compiled at the same level; the level changes rounding, not what is computed.
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import pytest  # noqa: E402

from door_rl.sim import DoorScene  # noqa: E402


@pytest.fixture(scope="session")
def scene() -> DoorScene:
    # Tests reset the scene before use; sharing it saves recompiling the model per test.
    return DoorScene()


# The suite runs on two workers, a file's tests on one (README: -n 2 --dist loadfile, with
# --no-loadscope-reorder in pyproject.toml's addopts so that this order is the order the files
# are handed out in). Handing out the longest files first keeps the two workers busy to the end
# instead of leaving one to run a long file alone (longest-first scheduling). Seconds per file
# (the sum of its tests' times in `--junitxml`), measured on this workplace's 2-core machine,
# 2026-12-21 (test_mission.py 2026-12-22, from --durations); files not listed follow in collection order.
FILE_SECONDS = {
    "test_notebooks.py": 219, "test_parallel.py": 129, "test_envs.py": 78, "test_checkpoint.py": 73,
    "test_strict_success.py": 30, "test_adapters.py": 62, "test_ppo.py": 50, "test_door_open_curriculum.py": 43,
    "test_kinematics.py": 42, "test_export.py": 41, "test_independent_checks.py": 40,
    "test_obs_perturbation.py": 40, "test_reset_refresh.py": 39, "test_learners_cli.py": 38, "test_video.py": 36,
    "test_trpo.py": 33, "test_mission.py": 32, "test_detector_training.py": 25, "test_chunks.py": 24, "test_warm_start.py": 23,
    "test_physics_fidelity.py": 60, "test_sweep.py": 55, "test_kept_models.py": 45, "test_brax_optional.py": 20,
    "test_cross_checks.py": 18,
}


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, (name, _) in enumerate(sorted(FILE_SECONDS.items(), key=lambda kv: -kv[1]))}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: within a file, as collected
