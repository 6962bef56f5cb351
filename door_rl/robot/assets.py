"""Where the MJCF files live and how they are loaded, with errors that name the file.

Layer: robot (pure model, no task; may import door_rl.robot and door_rl.validation).
"""

from __future__ import annotations

import os
from pathlib import Path

import mujoco

SCENE_XML = "scene.xml"
ARM_XML = "arm.xml"
DOOR_XML = "door.xml"


class ModelLoadError(ValueError):
    """An MJCF file that is missing or that MuJoCo cannot compile; the message names the file."""


def xml_dir() -> Path:
    """The folder of the project's MJCF files.

    An installed wheel carries them as `door_rl/xml/`; a source checkout (or an editable
    install) has them in the repository's top-level `xml/`.
    """
    package = Path(__file__).resolve().parent.parent  # door_rl/ (this module is door_rl/robot/assets.py)
    candidates = (package / "xml", package.parent / "xml")
    for candidate in candidates:
        if (candidate / SCENE_XML).is_file():
            return candidate
    raise ModelLoadError(
        f"cannot find the door_rl MJCF files: looked for {SCENE_XML} in {candidates[0]} and {candidates[1]}"
    )


def xml_path(name: str) -> Path:
    """Path of one of the project's MJCF files by name (e.g. "scene.xml")."""
    return xml_dir() / name


def load_model(path: str | os.PathLike | None = None) -> mujoco.MjModel:
    """Compiles an MJCF file (default: the project's scene) into an `MjModel`.

    Raises:
      ModelLoadError: the file does not exist, is not a file, or does not compile; the message
        names the file and carries MuJoCo's reason (with the line for XML errors).
    """
    path = Path(path) if path is not None else xml_path(SCENE_XML)
    if not path.exists():
        raise ModelLoadError(f"MJCF file not found: {path}")
    if not path.is_file():
        raise ModelLoadError(f"MJCF path is not a file: {path}")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as err:
        raise ModelLoadError(f"could not load MJCF file {path}: {err}") from err


def build_model(mobile_base: bool) -> mujoco.MjModel:
    """The scene, with the base's planar joints removed (welded in place) unless `mobile_base`.

    A welded base makes the kinematic tree three joints shallower, which MJX's cost depends on.
    The MJX tasks (door_rl.envs.door_env: DoorReach welded, DoorOpen mobile) and the CPU stand-in
    robot (door_rl.sim.standin) build their models with it.
    """
    from door_rl.robot.scene_model import BASE_JOINTS  # scene_model's imports stay off this module's import

    spec = mujoco.MjSpec.from_file(str(xml_path(SCENE_XML)))
    if not mobile_base:
        for name in BASE_JOINTS:
            spec.delete(spec.joint(name))
            spec.delete(spec.actuator(name))
    return spec.compile()
