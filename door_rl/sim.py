"""The scene in plain MuJoCo on the CPU: ids, placement of the door, and a physics step with the latch.

`SceneIds` holds every index the rest of the code needs, looked up once by name. `DoorScene`
is a thin mutable holder for one `MjModel` / `MjData` pair used by the scripted expert, the CLI
and the tests; the MJX environments use the same ids and the same pure helpers.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from door_rl import assets, door
from door_rl.kinematics import JOINT_NAMES
from door_rl.validation import check_range

BASE_JOINTS = ("base_x", "base_y", "base_yaw")
FINGER_JOINTS = ("finger_left", "finger_right")
# Contact pairs that count as the arm or base touching the door (the collision penalty).
COLLISION_PAIRS = ("palm_panel", "wrist_panel", "forearm_panel", "base_panel")
GRASP_PAIRS = ("grasp_left", "grasp_right")

# A folded arm pose, gripper forward and level, fingers closing vertically (rad).
Q_HOME = np.array([0.0, -0.35, -1.1, 0.0, -0.4, math.pi / 2])


@dataclasses.dataclass(frozen=True)
class SceneIds:
    """Indices into the scene's model and data arrays, resolved once from names."""

    base_qpos: np.ndarray  # [3] x, y, yaw
    base_dof: np.ndarray
    arm_qpos: np.ndarray  # [6]
    arm_dof: np.ndarray
    finger_qpos: np.ndarray  # [2]
    door_qpos: int
    door_dof: int
    handle_qpos: int
    handle_dof: int
    door_jnt: int
    handle_jnt: int
    arm_act: np.ndarray  # [6] position servos
    gripper_act: int
    base_act: np.ndarray  # [3] velocity servos
    grasp_site: int  # the gripper's grasp point (frame 6)
    frame0_site: int  # the arm's D-H frame 0
    handle_grasp_site: int  # 3/4 of the lever's length from its pivot
    handle_pivot_site: int
    door_panel_body: int
    door_mocap: int
    collision_pairs: np.ndarray
    grasp_pairs: np.ndarray

    @classmethod
    def from_model(cls, m: mujoco.MjModel) -> "SceneIds":
        def jnt(name):
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if i < 0:
                raise ValueError(f"scene model has no joint named {name!r}")
            return i

        def obj(kind, name):
            i = mujoco.mj_name2id(m, kind, name)
            if i < 0:
                raise ValueError(f"scene model has no {kind.name[6:].lower()} named {name!r}")
            return i

        qadr = lambda names: np.array([m.jnt_qposadr[jnt(n)] for n in names])
        vadr = lambda names: np.array([m.jnt_dofadr[jnt(n)] for n in names])
        act = lambda name: obj(mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        pair = lambda name: obj(mujoco.mjtObj.mjOBJ_PAIR, name)
        door_root = obj(mujoco.mjtObj.mjOBJ_BODY, "door_root")
        return cls(
            base_qpos=qadr(BASE_JOINTS),
            base_dof=vadr(BASE_JOINTS),
            arm_qpos=qadr(JOINT_NAMES),
            arm_dof=vadr(JOINT_NAMES),
            finger_qpos=qadr(FINGER_JOINTS),
            door_qpos=int(m.jnt_qposadr[jnt(door.DOOR_HINGE)]),
            door_dof=int(m.jnt_dofadr[jnt(door.DOOR_HINGE)]),
            handle_qpos=int(m.jnt_qposadr[jnt(door.HANDLE_HINGE)]),
            handle_dof=int(m.jnt_dofadr[jnt(door.HANDLE_HINGE)]),
            door_jnt=jnt(door.DOOR_HINGE),
            handle_jnt=jnt(door.HANDLE_HINGE),
            arm_act=np.array([act(n) for n in JOINT_NAMES]),
            gripper_act=act("gripper"),
            base_act=np.array([act(n) for n in BASE_JOINTS]),
            grasp_site=obj(mujoco.mjtObj.mjOBJ_SITE, "grasp_site"),
            frame0_site=obj(mujoco.mjtObj.mjOBJ_SITE, "arm_frame0"),
            handle_grasp_site=obj(mujoco.mjtObj.mjOBJ_SITE, "handle_grasp"),
            handle_pivot_site=obj(mujoco.mjtObj.mjOBJ_SITE, "handle_pivot"),
            door_panel_body=obj(mujoco.mjtObj.mjOBJ_BODY, "door_panel"),
            door_mocap=int(m.body_mocapid[door_root]),
            collision_pairs=np.array([pair(n) for n in COLLISION_PAIRS]),
            grasp_pairs=np.array([pair(n) for n in GRASP_PAIRS]),
        )


@dataclasses.dataclass(frozen=True)
class Placement:
    """Where the parked platform stands relative to the door.

    Attributes:
      platform_distance_m: from the arm's waist axis to the door's plane, along the door's
        normal, in [0.3, 1.0] m (the tasks use 0.4–0.8 m).
      lateral_offset_m: the handle's grasp point relative to the waist, along the door plane,
        in [-0.4, 0.4] m (positive: to the robot's left).
      yaw_error_rad: the base's heading relative to facing the door squarely, in [-0.5, 0.5] rad.
    """

    platform_distance_m: float = 0.6
    lateral_offset_m: float = 0.0
    yaw_error_rad: float = 0.0

    def __post_init__(self):
        check_range("Placement.platform_distance_m", self.platform_distance_m, 0.3, 1.0)
        check_range("Placement.lateral_offset_m", self.lateral_offset_m, -0.4, 0.4)
        check_range("Placement.yaw_error_rad", self.yaw_error_rad, -0.5, 0.5)


def door_root_pose(waist_xy, grasp_local_y, distance_m, lateral_m, yaw_error_rad, xp=np):
    """World position [3] and quaternion [4] of the door frame for a robot at its zero base pose.

    The door frame's +x (its outward normal) points back at the robot, rotated by the yaw error;
    the waist lies `distance_m` in front of the door plane and the grasp point `lateral_m` to
    its left. `xp` is numpy or jax.numpy (the MJX envs place the door per world with it).
    """
    yaw = xp.pi + yaw_error_rad
    c, s = xp.cos(yaw), xp.sin(yaw)
    # Waist in door coordinates: out along +x by the distance, beside the grasp point along y.
    # The door's +y is the robot's -y rotated by the yaw error, hence the sign on the offset.
    wx, wy = distance_m, grasp_local_y + lateral_m
    root_x = waist_xy[0] - (c * wx - s * wy)
    root_y = waist_xy[1] - (s * wx + c * wy)
    pos = xp.stack([root_x, root_y, xp.zeros_like(root_x)])
    quat = xp.stack([xp.cos(yaw / 2), xp.zeros_like(yaw), xp.zeros_like(yaw), xp.sin(yaw / 2)])
    return pos, quat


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
        waist_xy = m.body("arm_mount").pos[:2]  # base at its zero pose: base frame = world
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

    Attributes:
      handle_height_m: handle pivot height above the floor [m].
      platform_distance_m: waist axis to door plane [m].
      lateral_offset_m: grasp point beside the waist [m].
      yaw_error_rad: base heading error [rad].
      right_hinge_probability: chance of a right-hinged door.
    """

    handle_height_m: tuple[float, float] = (0.8, 1.2)
    platform_distance_m: tuple[float, float] = (0.4, 0.8)
    lateral_offset_m: tuple[float, float] = (-0.15, 0.15)
    yaw_error_rad: tuple[float, float] = (-0.15, 0.15)
    right_hinge_probability: float = 0.5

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
