"""The handle from depth: the pixels of a detector's box that stand out of the door plane, and
the lever's axis, ends and grip centre from them.

A box says where the handle is in the image, not how far it is. The depth image inside the box
does: the door's face lies on its plane, the handle stands a few centimetres in front of it, so
the depth pixels standing `step_m..far_m` out of the plane are the handle's (and not the door
around it, nor anything much nearer the camera, such as a gripper's own parts). The same points
serve the full door opening (`door_rl.mission.locate`: the lever's 3/4 grasp point) and the
paper's positioning protocol (`door_rl.perception.protocol`: the distance to the handle's front
and the grip's centre).

Frames: `handle_points` returns points in the frame the camera pose and the plane are given in
(the world, or the robot's frame 0); `lever_from_points` reads "height" as that frame's z, so the
frame's z axis must be vertical. The plane is {x: x·n = c}, n the unit normal towards the camera.
The lever is taken to lie horizontal along the door (the paper's lever and xml/door.xml's).

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from door_rl.perception.camera import CameraIntrinsics, camera_to_world, unproject
from door_rl.validation import check_range

# What counts as a handle point, the full opening's defaults (`mission.MissionConfig`): 2 cm out
# of the door plane (less is the door, a rose or a pixel's depth noise) to the farthest lever
# axis a door here has (12 cm) plus a bar's diameter; at least 20 such points in the box.
STEP_M = 0.02
FAR_M = 0.12 + 2 * 0.011
MIN_POINTS = 20


def lever_axis(n, tip_sign: float = 1.0) -> np.ndarray:
    """The horizontal direction along the door plane with normal n: z x n, unit, times `tip_sign`
    (+1 or -1: which way the lever points from its pivot)."""
    e = np.cross([0.0, 0.0, 1.0], np.asarray(n, dtype=np.float64))
    norm = np.linalg.norm(e)
    if norm < 1e-9:
        raise ValueError(f"the door normal {np.asarray(n).tolist()} is vertical: no lever axis along the door")
    return tip_sign * e / norm


def handle_points(intr: CameraIntrinsics, depth_m, box_px, cam_pos, cam_mat, n, c, step_m: float = STEP_M,
                  far_m: float = FAR_M, grow: float = 0.2) -> np.ndarray:
    """Points [N, 3] (the pose's frame) of the depth pixels inside `box_px` (u0, v0, u1, v1) [px],
    grown by `grow` of its size each way, that stand `step_m..far_m` in front of the plane
    {x: x·n = c}; `depth_m` [H, W] is the distance along the optical axis, 0 or non-finite where
    nothing was hit; `cam_pos`, `cam_mat` the camera's pose (MuJoCo's cam_xmat columns)."""
    depth_m = np.asarray(depth_m)
    if depth_m.shape != (intr.height, intr.width):
        raise ValueError(f"depth_m has shape {depth_m.shape}, not the camera's (height, width) = "
                         f"({intr.height}, {intr.width})")
    box = np.asarray(box_px, dtype=np.float64)
    if box.shape != (4,) or not np.all(np.isfinite(box)):
        raise ValueError(f"box_px must be four finite numbers (u0, v0, u1, v1) [px], got {box.tolist()}")
    check_range("grow", grow, 0.0, 2.0)
    check_range("step_m", step_m, 0.0, 1.0)
    if not step_m < far_m:
        raise ValueError(f"far_m ({far_m}) must be above step_m ({step_m})")
    h, w = depth_m.shape
    # A box cut short of the lever's ends would measure the lever short and put its middle off;
    # the depth test picks the handle's pixels out of the larger box anyway.
    du, dv = grow * (box[2] - box[0]), grow * (box[3] - box[1])
    u0, v0, u1, v1 = box[0] - du, box[1] - dv, box[2] + du, box[3] + dv
    cols = np.arange(max(0, int(math.floor(u0))), min(w, int(math.ceil(u1))))
    rows = np.arange(max(0, int(math.floor(v0))), min(h, int(math.ceil(v1))))
    uu, vv = np.meshgrid(cols + 0.5, rows + 0.5)  # pixel centres: pixel j spans [j, j + 1)
    dd = depth_m[np.ix_(rows, cols)].astype(np.float64)
    valid = np.isfinite(dd) & (dd > 0.0)
    pts = camera_to_world(unproject(intr, uu[valid], vv[valid], dd[valid]), cam_pos, cam_mat)
    standout = pts @ np.asarray(n, dtype=np.float64) - c  # > 0: in front of the door
    return pts[(standout >= step_m) & (standout <= far_m)]


@dataclasses.dataclass(frozen=True, eq=False)
class LeverFit:
    """A lever measured from its points (`lever_from_points`), in the points' frame.

    Attributes:
      tip_dir: [3] unit, along the door, from the lever's pivot towards its tip.
      normal, plane_offset: the door plane {x: x·n = c} the standoff is measured from.
      ends_m: (s_lo, s_hi), the lever's two ends along tip_dir (1st / 99th percentile of the
        points' coordinate: a stray pixel does not set an end).
      length_m: s_hi - s_lo less the bar's two end radii (the points span the round ends).
      axis_standoff_m: the bar's axis in front of the plane: the front (95th percentile of the
        points' standout: the nearest few percent are noise as often as surface) less a radius.
      front_standoff_m: the bar's front (the surface facing the camera) in front of the plane.
      height_m: the median z of the points (the axis's height, a horizontal bar seen from in front
        showing as much above its axis as below).
      centroid: [3] the points' mean, where the axis point is built from (see `point_at`).
      points: how many points there were.
    """

    tip_dir: np.ndarray
    normal: np.ndarray
    plane_offset: float
    ends_m: tuple
    length_m: float
    axis_standoff_m: float
    front_standoff_m: float
    height_m: float
    centroid: np.ndarray
    points: int

    def point_at(self, fraction: float, lever_length_m: float) -> np.ndarray:
        """The point on the axis `(fraction - 0.5) · lever_length_m` from the middle of the two
        ends towards the tip (fraction 0.75 with the catalogue's length: the 3/4 grasp point),
        at the axis standoff and the median height. From the middle because a bias shared by
        both ends (the bar's round ends, a neck behind the pivot end) cancels there."""
        s_lo, s_hi = self.ends_m
        s = 0.5 * (s_lo + s_hi) + (fraction - 0.5) * lever_length_m
        c = self.centroid
        p = (c + (s - float(c @ self.tip_dir)) * self.tip_dir
             + (self.axis_standoff_m - float(c @ self.normal - self.plane_offset)) * self.normal)
        p[2] = self.height_m
        return p

    @property
    def middle(self) -> np.ndarray:
        """The grip's centre: the middle of the two ends on the axis."""
        return self.point_at(0.5, 0.0)


def lever_from_points(points, n, c: float, tip_dir, lever_radius_m: float) -> LeverFit:
    """The lever's ends, length, standoff, height and axis (`LeverFit`) from its points [N, 3]
    (`handle_points`), the door plane {x: x·n = c} and the direction `tip_dir` it points in
    (`lever_axis`); `lever_radius_m` is the bar's radius (a catalogue's, not measured)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 1:
        raise ValueError(f"points must be [N, 3] with N >= 1, got shape {points.shape}")
    check_range("lever_radius_m", lever_radius_m, 0.0, 0.1)
    n, tip_dir = np.asarray(n, dtype=np.float64), np.asarray(tip_dir, dtype=np.float64)
    s = points @ tip_dir
    s_lo, s_hi = np.percentile(s, [1.0, 99.0])
    front = float(np.percentile(points @ n - c, 95.0))
    return LeverFit(tip_dir=tip_dir, normal=n, plane_offset=float(c), ends_m=(float(s_lo), float(s_hi)),
                    length_m=float(s_hi - s_lo) - 2.0 * lever_radius_m, axis_standoff_m=front - lever_radius_m,
                    front_standoff_m=front, height_m=float(np.median(points[:, 2])),
                    centroid=points.mean(axis=0), points=len(points))
