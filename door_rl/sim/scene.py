"""The scene in plain MuJoCo on the CPU: a physics step with the latch, and randomized CPU episodes.

`DoorScene` is a thin mutable holder for one `MjModel` / `MjData` pair used by the scripted
expert's CPU runner, the CLI and the tests; the MJX environments use the same ids and pure
helpers (`door_rl.robot.scene_model`).

Layer: sim (plain MuJoCo on the CPU). May import door_rl.robot, door_rl.expert, door_rl.validation;
nothing from the MJX tasks, the learners or the training layer.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from door_rl.robot import assets, door
from door_rl.robot.scene_model import PLACEMENT_RANGES, Placement, Q_HOME, SceneIds, door_root_pose


class DoorScene:
    """One CPU MuJoCo scene with the door's latch applied every physics step."""

    def __init__(self, model: mujoco.MjModel | None = None, latch: door.LatchParams = door.LatchParams()):
        self.model = model if model is not None else assets.load_model()
        self.layout = door.DoorLayout.from_model(self.model)
        self.ids = SceneIds.from_model(self.model)
        self.latch = latch
        self.data = mujoco.MjData(self.model)
        self.reset()

    @property
    def timestep(self) -> float:
        """Physics step [s]."""
        return float(self.model.opt.timestep)

    def reset(
        self,
        door_params: door.DoorParams = door.DoorParams(),
        placement: Placement = Placement(),
        q_arm: np.ndarray = Q_HOME,
    ) -> None:
        """Rebuilds the door from `door_params`, places it, and puts the arm at `q_arm`."""
        m, ids = self.model, self.ids
        door.apply_door_params(m, self.layout, door_params)
        self.door_params, self.placement = door_params, placement
        d = self.data
        mujoco.mj_resetData(m, d)
        d.qpos[ids.arm_qpos] = q_arm
        d.ctrl[ids.arm_act] = q_arm
        d.qpos[ids.finger_qpos] = m.jnt_range[m.actuator_trnid[ids.gripper_act, 0], 1]
        d.ctrl[ids.gripper_act] = d.qpos[ids.finger_qpos[0]]
        waist_xy = m.body_pos[ids.arm_mount_body, :2]  # base at its zero pose: base frame = world
        pos, quat = door_root_pose(
            waist_xy, self.grasp_local_y(), placement.platform_distance_m, placement.lateral_offset_m, placement.yaw_error_rad
        )
        d.mocap_pos[ids.door_mocap] = pos
        d.mocap_quat[ids.door_mocap] = quat
        mujoco.mj_forward(m, d)

    def grasp_local_y(self) -> float:
        """The handle grasp point's y in the door frame (sign follows the hinge side)."""
        m = self.model
        return float(m.body_pos[self.layout.handle_body_id, 1] + m.site_pos[self.ids.handle_grasp_site, 1])

    @property
    def door_angle(self) -> float:
        return float(self.data.qpos[self.ids.door_qpos])

    @property
    def handle_angle(self) -> float:
        return float(self.data.qpos[self.ids.handle_qpos])

    def latch_engaged(self) -> bool:
        return bool(door.latch_engaged(self.door_angle, self.handle_angle, self.latch))

    def step(self, n: int = 1) -> None:
        """`n` physics steps, each with the latch torque recomputed from the current state."""
        m, d, ids = self.model, self.data, self.ids
        for _ in range(n):
            d.qfrc_applied[ids.door_dof] = door.latch_torque(
                d.qpos[ids.door_qpos], d.qvel[ids.door_dof], d.qpos[ids.handle_qpos], self.latch
            )
            mujoco.mj_step(m, d)

    def pair_contacts(self, pair_ids) -> int:
        """Number of active contacts that come from the given explicit contact pairs."""
        d = self.data
        if d.ncon == 0:
            return 0
        # Explicit pairs produce contacts whose geoms match the pair's geoms.
        pair_geoms = {tuple(sorted((int(self.model.pair_geom1[p]), int(self.model.pair_geom2[p])))) for p in pair_ids}
        n = 0
        for i in range(d.ncon):
            c = d.contact[i]
            if c.dist < 0 and tuple(sorted((int(c.geom[0]), int(c.geom[1])))) in pair_geoms:
                n += 1
        return n


@dataclasses.dataclass(frozen=True)
class EpisodeRanges:
    """Ranges of the randomized door and placement for CPU episodes (uniform draws).

    The defaults are the tasks' (door_rl.robot.door, door_rl.robot.scene_model), but for the
    handle height: the CPU runner checks the scripted expert over every height the arm is sized
    for (`door.ARM_SIZED_HANDLE_HEIGHT_M`), wider than the tasks draw. Width, damping and
    stiffness stay the nominal door's (`DoorParams`' defaults).

    Attributes:
      handle_height_m: handle pivot height above the floor [m].
      platform_distance_m: waist axis to door plane [m].
      lateral_offset_m: grasp point beside the waist [m].
      yaw_error_rad: base heading error [rad].
      right_hinge_probability: chance of a right-hinged door.
    """

    handle_height_m: tuple[float, float] = door.ARM_SIZED_HANDLE_HEIGHT_M
    platform_distance_m: tuple[float, float] = PLACEMENT_RANGES["platform_distance_m"]
    lateral_offset_m: tuple[float, float] = PLACEMENT_RANGES["lateral_offset_m"]
    yaw_error_rad: tuple[float, float] = PLACEMENT_RANGES["yaw_error_rad"]
    right_hinge_probability: float = door.RIGHT_HINGE_PROBABILITY

    def sample(self, rng: np.random.Generator) -> tuple[door.DoorParams, Placement]:
        u = lambda r: float(rng.uniform(r[0], r[1]))
        door_params = door.DoorParams(
            hinge_side="right" if rng.uniform() < self.right_hinge_probability else "left",
            handle_height_m=u(self.handle_height_m),
        )
        placement = Placement(
            platform_distance_m=u(self.platform_distance_m),
            lateral_offset_m=u(self.lateral_offset_m),
            yaw_error_rad=u(self.yaw_error_rad),
        )
        return door_params, placement
