"""The scene's model facts shared by the CPU scene and the MJX tasks: joint and pair names, the
home pose, every index looked up once by name (`SceneIds`), what the expert's plan reads from a
physics state (`scene_state`), the base's planar frame (`planar_to_world`, `planar_from_world`),
and where the door stands relative to the parked platform (`Placement`, its limits and the
ranges the tasks draw from, `door_root_pose`).

Layer: robot (pure model). May import numpy, mujoco (model lookups only) and door_rl.robot,
door_rl.validation; no task, no simulator loop, no learner.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from door_rl.robot import door
from door_rl.robot.kinematics import JOINT_NAMES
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
    """Indices into the scene's model and data arrays, resolved once from names.

    The base's entries are None in a model whose base is welded in place (DoorReach's, built
    without the base's joints and actuators); `mobile_base` says which.
    """

    base_qpos: np.ndarray | None  # [3] x, y, yaw
    base_dof: np.ndarray | None
    base_act: np.ndarray | None  # [3] velocity servos
    base_yaw_jnt: int | None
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
    grasp_site: int  # the gripper's grasp point (frame 6)
    frame0_site: int  # the arm's D-H frame 0
    handle_grasp_site: int  # 3/4 of the lever's length from its pivot
    handle_pivot_site: int
    door_panel_body: int
    door_root_body: int  # the door frame, a mocap body
    door_mocap: int
    arm_mount_body: int  # where the arm sits on the base (frame 0's origin)
    lever_geom: int
    panel_geom: int
    collision_pairs: np.ndarray
    grasp_pairs: np.ndarray

    @property
    def mobile_base(self) -> bool:
        return self.base_qpos is not None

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
        mobile = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, BASE_JOINTS[0]) >= 0
        return cls(
            base_qpos=qadr(BASE_JOINTS) if mobile else None,
            base_dof=vadr(BASE_JOINTS) if mobile else None,
            base_act=np.array([act(n) for n in BASE_JOINTS]) if mobile else None,
            base_yaw_jnt=jnt(BASE_JOINTS[2]) if mobile else None,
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
            grasp_site=obj(mujoco.mjtObj.mjOBJ_SITE, "grasp_site"),
            frame0_site=obj(mujoco.mjtObj.mjOBJ_SITE, "arm_frame0"),
            handle_grasp_site=obj(mujoco.mjtObj.mjOBJ_SITE, "handle_grasp"),
            handle_pivot_site=obj(mujoco.mjtObj.mjOBJ_SITE, "handle_pivot"),
            door_panel_body=obj(mujoco.mjtObj.mjOBJ_BODY, door.PANEL_BODY),
            door_root_body=door_root,
            door_mocap=int(m.body_mocapid[door_root]),
            arm_mount_body=obj(mujoco.mjtObj.mjOBJ_BODY, "arm_mount"),
            lever_geom=obj(mujoco.mjtObj.mjOBJ_GEOM, "handle_lever"),
            panel_geom=obj(mujoco.mjtObj.mjOBJ_GEOM, "door_panel_geom"),
            collision_pairs=np.array([pair(n) for n in COLLISION_PAIRS]),
            grasp_pairs=np.array([pair(n) for n in GRASP_PAIRS]),
        )


def scene_state(ids: SceneIds, site_xpos, xanchor, xaxis, xmat, qpos, site_xmat) -> dict:
    """The world-frame quantities the expert's plan needs (`door_rl.expert.make_plan`), from a physics state.

    The arrays are the state's fields of those names, numpy (a CPU `MjData`) or jax (an MJX
    world); indexing only, so the values are views of numpy inputs. A welded base stands at its
    zero pose.
    """
    base_pose = qpos[ids.base_qpos] if ids.mobile_base else np.zeros(3)
    return {
        "handle_grasp": site_xpos[ids.handle_grasp_site],
        "handle_pivot": xanchor[ids.handle_jnt],
        "handle_axis": xaxis[ids.handle_jnt],
        "hinge_point": xanchor[ids.door_jnt],
        "hinge_axis": xaxis[ids.door_jnt],
        "door_normal": xmat[ids.door_panel_body].reshape(3, 3)[:, 0],
        "base_pose": base_pose,
        "frame0_pos": site_xpos[ids.frame0_site],
        "frame0_rot": site_xmat[ids.frame0_site].reshape(3, 3),
    }


def planar_to_world(v, yaw, xp=np):
    """A planar vector [x, y] or velocity [x, y, yaw rate] given in a frame turned by `yaw` (the
    base's, say), in the world frame; a yaw rate is the same in both. `xp` is numpy or jax.numpy."""
    c, s = xp.cos(yaw), xp.sin(yaw)
    return xp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1], *[v[i] for i in range(2, len(v))]])


def planar_from_world(v, yaw, xp=np):
    """The inverse of `planar_to_world`: a world-frame [x, y] or [x, y, yaw rate] in the frame turned by `yaw`."""
    c, s = xp.cos(yaw), xp.sin(yaw)
    return xp.stack([c * v[0] + s * v[1], -s * v[0] + c * v[1], *[v[i] for i in range(2, len(v))]])


# Where the parked platform may stand (`Placement` checks these; the MJX tasks' ranges must lie
# inside them, door_rl.envs.config.RANDOMIZATION_LIMITS) and the placements the tasks draw
# (uniformly): the defaults of the MJX tasks' `Randomization` and of the CPU runner's `EpisodeRanges`.
PLACEMENT_LIMITS = {
    "platform_distance_m": (0.3, 1.0),
    "lateral_offset_m": (-0.4, 0.4),
    "yaw_error_rad": (-0.5, 0.5),
}
# The farthest start the full opening's approach drives in from (the stand-in's and the batched
# mission's, door_rl.mission): beyond the parked placements above, where no task is trained.
APPROACH_MAX_DISTANCE_M = 4.0
PLACEMENT_RANGES = {
    "platform_distance_m": (0.4, 0.8),
    "lateral_offset_m": (-0.15, 0.15),
    "yaw_error_rad": (-0.15, 0.15),
}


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
        for name, (lo, hi) in PLACEMENT_LIMITS.items():
            check_range(f"Placement.{name}", getattr(self, name), lo, hi)


def door_root_pose(waist_xy, grasp_local_y, distance_m, lateral_m, yaw_error_rad, xp=np):
    """World position [3] and quaternion [4] of the door frame for a robot at its zero base pose.

    The door frame's +x (its outward normal) points back at the robot, rotated by the yaw error;
    the waist lies `distance_m` in front of the door plane and the grasp point `lateral_m` to
    its left. `xp` is numpy or jax.numpy (the MJX envs place the door per world with it).
    """
    yaw = xp.pi + yaw_error_rad
    # Waist in door coordinates: out along +x by the distance, beside the grasp point along y.
    # The door's +y is the robot's -y rotated by the yaw error, hence the sign on the offset.
    wx, wy = distance_m, grasp_local_y + lateral_m
    waist_from_root = planar_to_world((wx, wy), yaw, xp)
    root_x = waist_xy[0] - waist_from_root[0]
    root_y = waist_xy[1] - waist_from_root[1]
    pos = xp.stack([root_x, root_y, xp.zeros_like(root_x)])
    quat = xp.stack([xp.cos(yaw / 2), xp.zeros_like(yaw), xp.zeros_like(yaw), xp.sin(yaw / 2)])
    return pos, quat
