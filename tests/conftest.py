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
# between programs compiled at the same level but one (test_envs.py's jax-against-warp reset runs
# its jax program at level 1, where a call takes 0.1 s instead of 8 s: the difference is rounding,
# far below that test's tolerances); the level changes rounding, not what is computed.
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
# 2026-12-21 to 25 (docs/testing.md has the suite's table per file); files not listed follow in collection order.
FILE_SECONDS = {
    "test_notebooks.py": 181, "test_parallel.py": 81, "test_envs.py": 55, "test_checkpoint.py": 73,
    "test_strict_success.py": 30, "test_adapters.py": 62, "test_ppo.py": 50, "test_door_open_curriculum.py": 43,
    "test_kinematics.py": 42, "test_export.py": 41, "test_independent_checks.py": 40,
    "test_obs_perturbation.py": 40, "test_reset_refresh.py": 39, "test_learners_cli.py": 38, "test_video.py": 36,
    "test_trpo.py": 33, "test_mission.py": 32, "test_detector_training.py": 59, "test_chunks.py": 24, "test_warm_start.py": 23,
    "test_physics_fidelity.py": 60, "test_sweep.py": 55, "test_kept_models.py": 45, "test_brax_optional.py": 20,
    "test_cross_checks.py": 18, "test_cli_user.py": 50, "test_cli_output.py": 35, "test_goal_pool.py": 50,
    "test_reach_success.py": 25,
}


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, (name, _) in enumerate(sorted(FILE_SECONDS.items(), key=lambda kv: -kv[1]))}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: within a file, as collected


# Where the suite's time goes, per test: wall time (setup, call and teardown) and XLA's work in
# this process (compilations, their seconds, and tracing and lowering seconds), written as JSON
# lines to $DOOR_RL_TEST_PROFILE.<worker> when that variable is set (`benchmarks/suite_time.py`
# runs the suite so and writes the per-file table; docs/testing.md has it). Compilations in the
# subprocesses a test starts (the CLI, the notebooks' kernels) count in its wall time only.
_PROFILE = os.environ.get("DOOR_RL_TEST_PROFILE")
_current = {"test": None}
_xla: dict = {}
_XLA_EVENTS = {"/jax/core/compile/backend_compile_duration": "compile",
               "/jax/core/compile/jaxpr_trace_duration": "trace",
               "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower"}


def _on_jax_event(event, duration_secs, **kwargs):
    what = _XLA_EVENTS.get(event)
    if what is None or _current["test"] is None:
        return
    entry = _xla.setdefault(_current["test"], {"compiles": 0, "compile_s": 0.0, "trace_s": 0.0, "lower_s": 0.0})
    entry[f"{what}_s"] += duration_secs
    entry["compiles"] += what == "compile"


def pytest_configure(config):
    if _PROFILE:
        import jax.monitoring

        jax.monitoring.register_event_duration_secs_listener(_on_jax_event)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current["test"] = item.nodeid
    yield
    _current["test"] = None


def pytest_runtest_logreport(report):
    if not _PROFILE:
        return
    import json

    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    record = {"test": report.nodeid, "when": report.when, "wall_s": report.duration, "outcome": report.outcome}
    if report.when == "teardown":
        record.update(_xla.pop(report.nodeid, {}))
    with open(f"{_PROFILE}.{worker}", "a") as f:
        f.write(json.dumps(record) + "\n")
