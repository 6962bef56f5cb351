"""The rollout model of `door_rl.sim.video`: `Snapshot` (one frame's physics state and labels),
`Rollout` (snapshots of one model, a fixed simulated time apart) and `state_phase` (what the robot
is doing, read from a physics state: one of `STATE_PHASES`).

Layer: sim (plain MuJoCo on the CPU). May import door_rl.robot, door_rl.expert, door_rl.deploy,
door_rl.validation, mujoco, numpy and PIL; no jax of its own, nothing of the MJX tasks.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from door_rl.robot import door
from door_rl.robot.scene_model import SceneIds

# The phases `state_phase` reads from a physics state (the expert's own are door_rl.expert.plan.PHASES).
STATE_PHASES = ("reach", "approach", "grasp", "turn", "swing")


# ----------------------------------------------------------------------------- rollouts
@dataclasses.dataclass(frozen=True)
class Snapshot:
    """One frame's physics state and labels.

    Attributes:
      qpos: [nq] joint positions of the plain model (`assets.build_model(mobile_base)`).
      mocap_pos, mocap_quat: [3], [4] the door frame's mocap pose (world; quaternion w, x, y, z).
      door_params: the door (applied to the render model with `door.apply_door_params`).
      time_s: simulated time of the state [s] (NaN: unknown; the frame's index sets its time).
      phase: what the frame is labelled with; None: read from the state (`state_phase`).
      text: further items of the frame's caption (step, distance, success, ...).
    """

    qpos: np.ndarray
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray
    door_params: door.DoorParams
    time_s: float = float("nan")
    phase: str | None = None
    text: tuple[str, ...] = ()


@dataclasses.dataclass
class Rollout:
    """A sequence of snapshots of one model (base mobile or welded), `frame_dt_s` simulated seconds apart.

    `title`: lines written on every frame, small, at the picture's top left (task, policy, ...).
    """

    frames: list[Snapshot]
    mobile_base: bool
    frame_dt_s: float
    title: tuple[str, ...] = ()

    def __post_init__(self):
        self.frames = list(self.frames)
        self.title = (self.title,) if isinstance(self.title, str) else tuple(self.title)
        if not (self.frame_dt_s > 0 and math.isfinite(self.frame_dt_s)):
            raise ValueError(f"Rollout.frame_dt_s must be a positive number of seconds, got {self.frame_dt_s!r}")
        sizes = {np.shape(f.qpos) for f in self.frames}
        if len(sizes) > 1:
            raise ValueError(f"Rollout frames have qpos of different shapes: {sorted(sizes)}")

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def fps(self) -> float:
        """Frames per simulated second (real-time playback)."""
        return 1.0 / self.frame_dt_s



# ----------------------------------------------------------------------------- the phase of a state
def state_phase(model: mujoco.MjModel, data: mujoco.MjData, ids: SceneIds | None = None) -> str:
    """What the robot is doing, read from a physics state (positions computed): one of `STATE_PHASES`.

    swing: the door open past 3 deg; turn: the handle turned past 12 deg (a grasp alone presses
    it a few); grasp: the grasp point within 2.5 cm of the handle's with the fingers closed on
    the lever; approach: within 6 cm; reach: farther.
    """
    ids = ids if ids is not None else SceneIds.from_model(model)
    if data.qpos[ids.door_qpos] > math.radians(3.0):
        return "swing"
    if data.qpos[ids.handle_qpos] > math.radians(12.0):
        return "turn"
    dist = float(np.linalg.norm(data.site_xpos[ids.grasp_site] - data.site_xpos[ids.handle_grasp_site]))
    lever_r = float(model.geom_size[ids.lever_geom, 0])
    if dist < 0.025 and data.qpos[ids.finger_qpos[0]] < lever_r + 0.004:
        return "grasp"
    return "approach" if dist < 0.06 else "reach"

__all__ = ["STATE_PHASES", "Rollout", "Snapshot", "state_phase"]
