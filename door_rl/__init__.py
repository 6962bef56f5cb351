"""door_rl: a mobile robotic arm learns to open doors (MJX environments, D-H kinematics, pure-JAX RL).

The package is layered, each layer a folder that may import only the ones before it:

    io/          atomic checkpoints and the names of a run folder's files (below every layer)
    robot/       the arm's D-H model, its MJCF, the door and latch, scene names and placement
    expert/      the paper's scripted §2.4 opening as a pure-jax plan
    sim/         the scene in plain MuJoCo on the CPU and the scripted opening run in it
    envs/        the MJX tasks (DoorReach, DoorOpen, PointReach)
    algos/       the learners and what they share (no environment imports)
    training/    the run loop, checkpoints, devices, evaluation, logs, kept policies
    perception/  the handle detector, its dataset and the positioning protocol

beside `validation` (input checks), `compat` (shims between dependency versions), `versions`
(the tested range of the simulator stack, checked once at import) and `cli`.
tests/test_architecture.py holds the rules.

Modules moved to a layer keep their old import path for one release (a DeprecationWarning
names the new one): `door_rl.kinematics` is `door_rl.robot.kinematics`, and so on (_MOVED).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

# old module path -> new one (added 2026-12-15; remove in the release after next)
_MOVED = {
    "door_rl.kinematics": "door_rl.robot.kinematics",
    "door_rl.arm_mjcf": "door_rl.robot.arm_mjcf",
    "door_rl.door": "door_rl.robot.door",
    "door_rl.assets": "door_rl.robot.assets",
    "door_rl.train": "door_rl.training",
    "door_rl.checkpoint": "door_rl.io.checkpoint",
    "door_rl.training.checkpoint": "door_rl.io.checkpoint",  # added 2026-12-25
    "door_rl.mission_batched": "door_rl.mission.batched",  # added 2026-12-25
    "door_rl.parallel": "door_rl.training.parallel",
    "door_rl.evaluate": "door_rl.training.evaluate",
    "door_rl.run_log": "door_rl.training.run_log",
    "door_rl.plotting": "door_rl.training.plotting",
    "door_rl.envs.episode_stats": "door_rl.training.episode_stats",
}


class _MovedModule(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds a moved module under its old name and hands out the module at its new one."""

    def find_spec(self, name, path=None, target=None):
        if name in _MOVED:
            return importlib.util.spec_from_loader(name, self)
        return None

    def create_module(self, spec):
        new = _MOVED[spec.name]
        warnings.warn(f"{spec.name} moved to {new}; the old name goes in a later release", DeprecationWarning,
                      stacklevel=3)
        return importlib.import_module(new)

    def exec_module(self, module):
        pass  # the module at its new name is already executed


if not any(isinstance(f, _MovedModule) for f in sys.meta_path):
    sys.meta_path.insert(0, _MovedModule())

# One warning line if jax / MuJoCo / MJX / MuJoCo Warp / Warp lie outside the versions tested
# (door_rl/versions.py: the bounds in pyproject.toml).
from door_rl import versions as _versions  # noqa: E402

_versions.check_tested_range()
