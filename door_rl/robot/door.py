"""The door's parameters (hinge side, handle height, damping, spring) and its latch.

`xml/door.xml` models one door, hinged on the robot's left. Other doors of the family are that
model with some fields changed: `door_model_fields` maps `DoorParams` to new values of MuJoCo
model arrays (positions, axes, damping, stiffness), with plain array arithmetic so the same
function serves a CPU `MjModel` and, per world, an MJX model. A right-hinged door is the
mirror image of the left one in the door's own x–z plane (y -> -y): positions flip y,
quaternions (w, x, y, z) become (w, -x, y, -z) and joint axes, being axial vectors, become
(-x, y, -z), which keeps positive hinge angles opening toward the robot and positive handle
angles turning the lever down.

`door_model_writes` lists every model field a door changes, with its rows and values, and is
the one description both writers iterate: `apply_door_params` (a CPU `MjModel`, in place) and
`DoorEnv._world_model` (each MJX world's model). The family's limits (`DOOR_LIMITS`) and the
ranges the tasks draw from (`DOOR_RANGES`, `RIGHT_HINGE_PROBABILITY`) are here too. The hinge
side is one bit, `right_hinged`: 1.0 for a right-hinged door, 0.0 for a left one (`DoorParams`
spells it "left" / "right" in `hinge_side`).

The latch is not a MuJoCo element: `latch_torque` is a pure function of the joint state that a
simulator adds to the panel's hinge every physics step (CPU: `door_rl.sim`; MJX: the envs).

Layer: robot (pure model, no task; may import door_rl.robot and door_rl.validation).
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from door_rl.validation import check_range

HINGE_SIDES = ("left", "right")

DOOR_BODIES = ("door_root", "door_panel", "handle")
HANDLE_BODY = "handle"
DOOR_HINGE = "door_hinge"
HANDLE_HINGE = "handle_hinge"
PANEL_BODY = "door_panel"
NOMINAL_WIDTH_M = 0.85  # the panel of xml/door.xml

# How a change of width dW moves things along the door's y (multiples of dW): the latch-side
# jamb, wall and bolt and the handle move with the latch edge, the panel and header grow about
# their centres.
_WIDTH_SHIFT_GEOMS = {"door_frame_latch_post": 1.0, "wall_latch_side": 1.0, "door_latch_bolt": 1.0,
                      "door_panel_geom": 0.5, "door_frame_header": 0.5}
_WIDTH_GROW_GEOMS = {"door_panel_geom": 0.5, "door_frame_header": 0.5}
_WIDTH_SHIFT_BODIES = {"handle": 1.0}

# What a door of the family may be: `DoorParams` checks these, and the MJX tasks' ranges must lie
# inside them (door_rl.envs.config.RANDOMIZATION_LIMITS).
DOOR_LIMITS = {
    "handle_height_m": (0.7, 1.3),
    "door_width_m": (0.7, 1.0),
    "door_damping": (0.0, 50.0),
    "handle_stiffness": (0.2, 10.0),
}
# The doors the tasks draw (uniformly over each range; right-hinged with RIGHT_HINGE_PROBABILITY):
# the defaults of the MJX tasks' `Randomization` (door_rl.envs.config) and of the CPU runner's
# `EpisodeRanges` (door_rl.sim.scene), which keeps the nominal door's width, damping and stiffness.
RIGHT_HINGE_PROBABILITY = 0.5
DOOR_RANGES = {
    "handle_height_m": (0.85, 1.15),
    "door_width_m": (0.75, 0.95),
    "door_damping": (1.0, 6.0),
    "handle_stiffness": (1.0, 2.5),
}
# The CPU runner's handle heights, wider than DOOR_RANGES on purpose: the arm is sized for grasp
# points 0.8-1.2 m above the floor (door_rl.robot.kinematics.ARM_DH), and the scripted expert is
# checked over all of it (tests/test_expert.py, docs/robot_and_door.md); the tasks train on a
# margin inside.
ARM_SIZED_HANDLE_HEIGHT_M = (0.8, 1.2)


@dataclasses.dataclass(frozen=True)
class DoorParams:
    """One door of the family.

    Attributes:
      hinge_side: "left" or "right": where the hinge is seen from the robot facing the door.
      handle_height_m: height of the handle's pivot above the floor, in [0.7, 1.3] m.
      door_width_m: width of the panel, in [0.7, 1.0] m (the handle stays 7 cm from its edge).
      door_damping: damping of the panel hinge, in [0, 50] N·m·s/rad.
      handle_stiffness: spring stiffness of the handle hinge, in [0.2, 10] N·m/rad.
    """

    hinge_side: str = "left"
    handle_height_m: float = 1.0
    door_width_m: float = NOMINAL_WIDTH_M
    door_damping: float = 3.0
    handle_stiffness: float = 1.5

    def __post_init__(self):
        if self.hinge_side not in HINGE_SIDES:
            raise ValueError(f"DoorParams.hinge_side must be one of {HINGE_SIDES}, got {self.hinge_side!r}")
        for name, (lo, hi) in DOOR_LIMITS.items():
            check_range(f"DoorParams.{name}", getattr(self, name), lo, hi)

    @property
    def right_hinged(self) -> float:
        """1.0 for a right-hinged door, 0.0 for a left one (what `door_model_fields` and the envs read)."""
        return 1.0 if self.hinge_side == "right" else 0.0


@dataclasses.dataclass(frozen=True)
class LatchParams:
    """The latch: a stiff torsion spring holding the panel at 0 while it is engaged.

    Engaged exactly when the panel is within `closed_tolerance_rad` of closed and the handle is
    below `unlatch_angle_rad`; so turning the handle past the unlatch angle frees the panel, and
    closing the panel with the handle at rest latches it again.

    Attributes:
      unlatch_angle_rad: handle angle that withdraws the bolt (30 deg).
      closed_tolerance_rad: panel angle inside which the bolt can catch (3 deg).
      stiffness: holding stiffness [N·m/rad]; 20 N·m deflects the panel by 0.06 deg.
      damping: holding damping [N·m·s/rad].
    """

    unlatch_angle_rad: float = math.radians(30.0)
    closed_tolerance_rad: float = math.radians(3.0)
    stiffness: float = 20000.0
    damping: float = 300.0

    def __post_init__(self):
        check_range("LatchParams.unlatch_angle_rad", self.unlatch_angle_rad, 0.05, math.radians(60.0))
        check_range("LatchParams.closed_tolerance_rad", self.closed_tolerance_rad, 1e-4, math.radians(10.0))
        check_range("LatchParams.stiffness", self.stiffness, 0.0, 1e6)
        check_range("LatchParams.damping", self.damping, 0.0, 1e5)


def latch_engaged(door_angle, handle_angle, latch: LatchParams = LatchParams()):
    """Whether the bolt holds the panel (bool, same shape as the angles)."""
    return (door_angle < latch.closed_tolerance_rad) & (handle_angle < latch.unlatch_angle_rad)


def latch_torque(door_angle, door_velocity, handle_angle, latch: LatchParams = LatchParams()):
    """Torque on the panel hinge from the latch [N·m]; works on numpy and jax arrays alike."""
    engaged = latch_engaged(door_angle, handle_angle, latch)
    return engaged * (-latch.stiffness * door_angle - latch.damping * door_velocity)


@dataclasses.dataclass(frozen=True)
class DoorLayout:
    """Ids and nominal (left-hinged, as loaded) values of the door's model fields.

    Built once from a freshly loaded model; `door_model_fields` derives every other door from it.
    """

    body_ids: np.ndarray  # door bodies whose pose is in the door frame (not door_root itself)
    geom_ids: np.ndarray
    site_ids: np.ndarray
    joint_ids: np.ndarray
    handle_body_id: int
    panel_body_id: int
    panel_mass: float
    door_dof: int
    handle_dof: int
    handle_jnt: int
    body_pos: np.ndarray
    body_quat: np.ndarray
    body_ipos: np.ndarray
    body_iquat: np.ndarray
    geom_pos: np.ndarray
    geom_quat: np.ndarray
    site_pos: np.ndarray
    site_quat: np.ndarray
    jnt_axis: np.ndarray
    geom_size: np.ndarray
    geom_box: np.ndarray  # [n_geoms] 1.0 for a box, else 0.0
    geom_rbound: np.ndarray  # [n_geoms] bounding-sphere radii
    geom_aabb: np.ndarray  # [n_geoms, 6] bounding boxes in MuJoCo's layout: centre (geom frame), half-sizes
    geom_shift_dw: np.ndarray  # [n_geoms] y shift per metre of extra width
    geom_grow_dw: np.ndarray  # [n_geoms] y half-size growth per metre of extra width
    body_shift_dw: np.ndarray  # [n_bodies]
    panel_row: int  # row of the panel body in body_ids

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> "DoorLayout":
        names = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n): n for n in DOOR_BODIES}
        missing = [n for i, n in names.items() if i < 0]
        if missing:
            raise ValueError(f"model has no door bodies named {missing}; is it door_rl's scene?")
        door_bodies = np.array(sorted(names))
        root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "door_root")
        inner = np.array([b for b in door_bodies if b != root])
        geom_ids = np.nonzero(np.isin(model.geom_bodyid, door_bodies))[0]
        site_ids = np.nonzero(np.isin(model.site_bodyid, door_bodies))[0]
        joint_ids = np.nonzero(np.isin(model.jnt_bodyid, door_bodies))[0]
        door_jnt = model.joint(DOOR_HINGE).id
        handle_jnt = model.joint(HANDLE_HINGE).id
        geom_names = [model.geom(int(g)).name for g in geom_ids]
        body_names = [model.body(int(b)).name for b in inner]
        geom_box = (model.geom_type[geom_ids] == mujoco.mjtGeom.mjGEOM_BOX).astype(np.float64)
        geom_grow_dw = np.array([_WIDTH_GROW_GEOMS.get(n, 0.0) for n in geom_names])
        not_boxes = [n for n, grow, box in zip(geom_names, geom_grow_dw, geom_box) if grow and not box]
        if not_boxes:
            raise ValueError(f"door geoms {not_boxes} change size with the width but are not boxes: "
                             f"geom_bounds recomputes a box's bounds only")
        panel = model.body(PANEL_BODY).id
        return cls(
            body_ids=inner,
            geom_ids=geom_ids,
            site_ids=site_ids,
            joint_ids=joint_ids,
            handle_body_id=model.body(HANDLE_BODY).id,
            panel_body_id=panel,
            panel_mass=float(model.body_mass[panel]),
            door_dof=int(model.jnt_dofadr[door_jnt]),
            handle_dof=int(model.jnt_dofadr[handle_jnt]),
            handle_jnt=int(handle_jnt),
            body_pos=model.body_pos[inner].copy(),
            body_quat=model.body_quat[inner].copy(),
            body_ipos=model.body_ipos[inner].copy(),
            body_iquat=model.body_iquat[inner].copy(),
            geom_pos=model.geom_pos[geom_ids].copy(),
            geom_quat=model.geom_quat[geom_ids].copy(),
            site_pos=model.site_pos[site_ids].copy(),
            site_quat=model.site_quat[site_ids].copy(),
            jnt_axis=model.jnt_axis[joint_ids].copy(),
            geom_size=model.geom_size[geom_ids].copy(),
            geom_box=geom_box,
            geom_rbound=model.geom_rbound[geom_ids].copy(),
            geom_aabb=model.geom_aabb[geom_ids].copy(),
            geom_shift_dw=np.array([_WIDTH_SHIFT_GEOMS.get(n, 0.0) for n in geom_names]),
            geom_grow_dw=geom_grow_dw,
            body_shift_dw=np.array([_WIDTH_SHIFT_BODIES.get(n, 0.0) for n in body_names]),
            panel_row=int(np.nonzero(inner == panel)[0][0]),
        )


_MIRROR_POS = np.array([1.0, -1.0, 1.0])
_MIRROR_QUAT = np.array([1.0, -1.0, 1.0, -1.0])
_MIRROR_AXIS = np.array([-1.0, 1.0, -1.0])


def door_model_fields(layout: DoorLayout, right_hinged, handle_height_m, door_width_m, door_damping,
                      handle_stiffness) -> dict:
    """New values of the door's model fields, indexed like the `layout` id arrays.

    `right_hinged` is 1 for a right-hinged door and 0 for a left one (a number, so it can be traced);
    the other arguments are as in `DoorParams`. Returns a dict from MuJoCo field name to the
    values for the rows `layout.<kind>_ids`, plus the panel's inertia and the two scalars.
    Only broadcasting arithmetic is used, so numpy and (traced) jax inputs both work. Where they
    go in a model: `door_model_writes`.
    """
    def flip(x, pattern):
        # 1 for a left-hinged door, `pattern` (the mirror image) for a right one; arithmetic keeps this traceable.
        return x * (1.0 + right_hinged * (pattern - 1.0))

    y = np.array([0.0, 1.0, 0.0])
    z = np.array([0.0, 0.0, 1.0])
    dw = door_width_m - NOMINAL_WIDTH_M
    is_handle = (layout.body_ids == layout.handle_body_id)[:, None]
    body_pos = layout.body_pos + is_handle * z * (handle_height_m - layout.body_pos[:, 2:3])
    body_pos = body_pos + layout.body_shift_dw[:, None] * y * dw
    is_panel = (np.arange(len(layout.body_ids)) == layout.panel_row)[:, None]
    body_ipos = layout.body_ipos + is_panel * y * (0.5 * dw)
    geom_pos = layout.geom_pos + layout.geom_shift_dw[:, None] * y * dw
    geom_size = layout.geom_size + layout.geom_grow_dw[:, None] * y * dw
    # The panel is a uniform box: its principal moments follow from its half-sizes.
    hx, hy, hz = 0.02, 0.5 * door_width_m, 1.0
    m = layout.panel_mass
    panel_inertia = (m / 3.0) * np.array([1.0, 0.0, 0.0]) * (hy * hy + hz * hz) + (m / 3.0) * np.array(
        [0.0, 1.0, 0.0]
    ) * (hx * hx + hz * hz) + (m / 3.0) * z * (hx * hx + hy * hy)
    return {
        "body_pos": flip(body_pos, _MIRROR_POS),
        "body_quat": flip(layout.body_quat, _MIRROR_QUAT),
        "body_ipos": flip(body_ipos, _MIRROR_POS),
        "body_iquat": flip(layout.body_iquat, _MIRROR_QUAT),
        "geom_pos": flip(geom_pos, _MIRROR_POS),
        "geom_quat": flip(layout.geom_quat, _MIRROR_QUAT),
        "geom_size": geom_size,
        "site_pos": flip(layout.site_pos, _MIRROR_POS),
        "site_quat": flip(layout.site_quat, _MIRROR_QUAT),
        "jnt_axis": flip(layout.jnt_axis, _MIRROR_AXIS),
        "panel_inertia": panel_inertia,
        "door_damping": door_damping,
        "handle_stiffness": handle_stiffness,
    }


# Puts half-sizes [n, 3] into the half-size columns of MuJoCo's aabb layout [n, 6] (a product,
# not a concatenation, so traced jax inputs work too).
_TO_AABB_HALF = np.concatenate([np.zeros((3, 3)), np.eye(3)], axis=1)


def geom_bounds(layout: DoorLayout, geom_size) -> dict:
    """Bounding radii and boxes of the door's geoms for the sizes `geom_size` (rows as `layout.geom_ids`).

    Collision culling reads these, not the sizes: C MuJoCo's bounding-sphere filter reads
    `geom_rbound`, and MuJoCo Warp's broadphase (impl="warp") also drops any pair, explicit
    pairs included, whose oriented boxes from `geom_aabb` do not overlap. Left at the nominal
    0.85 m panel's while the panel is widened (about its centre), MuJoCo Warp misses contacts
    with anything lying wholly in a strip of half the extra width along either vertical edge,
    and the arm passes through the door there. So every model that gets new door sizes gets
    these with them: `door_model_writes` derives them from the sizes, for the CPU model
    (`apply_door_params`) and the MJX model of each world (`DoorEnv._world_model`, from the sizes
    kept per world) alike.

    A box's bounds follow from its half-sizes (sphere radius ‖size‖, box = the half-sizes about
    the geom's origin); the door's other geoms never change size (`DoorLayout.from_model` checks)
    and keep theirs. `geom_aabb` is in MuJoCo's layout [n, 6] (centre in the geom's frame, then
    half-sizes). Plain arithmetic, so numpy and traced jax inputs both work.
    """
    box = layout.geom_box
    box_rbound = (geom_size[:, 0] ** 2 + geom_size[:, 1] ** 2 + geom_size[:, 2] ** 2) ** 0.5
    rbound = layout.geom_rbound + box * (box_rbound - layout.geom_rbound)
    box_half = box[:, None] * _TO_AABB_HALF.sum(axis=0)  # 1 in a box's half-size columns
    aabb = layout.geom_aabb + box_half * (geom_size @ _TO_AABB_HALF - layout.geom_aabb)
    return {"geom_rbound": rbound, "geom_aabb": aabb}


def door_model_writes(layout: DoorLayout, fields: dict) -> list:
    """Every model field a door changes: [(MuJoCo field name, rows, values)], rows an index array or an int.

    `fields` is `door_model_fields`'s dict (numpy, or jax as the envs keep it per world); the
    bounds collision culling reads come with the sizes (`geom_bounds`). Both writers iterate
    this list, the CPU's `apply_door_params` and each MJX world's `DoorEnv._world_model`, so a
    field written for one is written for the other. `geom_aabb`'s values are in MuJoCo's layout
    [n, 6] (MuJoCo Warp keeps the same numbers as [n, 2, 3]).
    """
    L = layout
    bounds = geom_bounds(L, fields["geom_size"])  # what collision culling reads follows the sizes
    return [
        ("body_pos", L.body_ids, fields["body_pos"]),
        ("body_quat", L.body_ids, fields["body_quat"]),
        ("body_ipos", L.body_ids, fields["body_ipos"]),
        ("body_iquat", L.body_ids, fields["body_iquat"]),
        ("body_inertia", L.panel_body_id, fields["panel_inertia"]),
        ("geom_pos", L.geom_ids, fields["geom_pos"]),
        ("geom_quat", L.geom_ids, fields["geom_quat"]),
        ("geom_size", L.geom_ids, fields["geom_size"]),
        ("geom_rbound", L.geom_ids, bounds["geom_rbound"]),
        ("geom_aabb", L.geom_ids, bounds["geom_aabb"]),
        ("site_pos", L.site_ids, fields["site_pos"]),
        ("site_quat", L.site_ids, fields["site_quat"]),
        ("jnt_axis", L.joint_ids, fields["jnt_axis"]),
        ("dof_damping", L.door_dof, fields["door_damping"]),
        ("jnt_stiffness", L.handle_jnt, fields["handle_stiffness"]),
    ]


def apply_door_params(model: mujoco.MjModel, layout: DoorLayout, params: DoorParams) -> None:
    """Writes `params` into a CPU `MjModel` in place (from the nominal values in `layout`)."""
    f = door_model_fields(
        layout,
        right_hinged=params.right_hinged,
        handle_height_m=params.handle_height_m,
        door_width_m=params.door_width_m,
        door_damping=params.door_damping,
        handle_stiffness=params.handle_stiffness,
    )
    for name, rows, values in door_model_writes(layout, f):
        getattr(model, name)[rows] = values
