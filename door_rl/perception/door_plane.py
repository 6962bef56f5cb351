"""The door's plane from a depth image: where the door is and how the camera is turned to it.

The full door opening (approach, align, detect, grasp, turn, open) aligns the platform until the
camera's optical axis is perpendicular to the door, from the camera's own depth image rather
than from the simulator's state. `fit_door_plane` unprojects the depth image into camera-frame
points, finds the largest near-vertical plane among them by RANSAC (the floor, also a large
plane, is excluded by its orientation; the background by a range limit), refines it by least
squares on its inliers, and reports the plane's distance and the camera's yaw and pitch against
its normal.

Conventions are `door_rl.perception.camera`'s: the camera looks along -z of its frame, +x to the
image's right, +y up; depth is the distance along the optical axis in metres (MuJoCo's depth
rendering), 0 or non-finite where nothing was hit.

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from door_rl.perception.camera import CameraIntrinsics, unproject


class NoDoorPlane(ValueError):
    """No near-vertical plane with enough support in the depth image (the door is not in view)."""


@dataclasses.dataclass(frozen=True)
class PlaneFitConfig:
    """How the door's plane is looked for in a depth image."""

    max_range_m: float = 4.0  # farther pixels are background (a room's far wall, the void)
    min_range_m: float = 0.05
    stride_px: int = 2  # every stride-th pixel in both directions is used
    inlier_m: float = 0.01  # a point within this of a candidate plane supports it
    max_tilt_deg: float = 30.0  # the door's normal at most this far from the camera's horizontal plane
    min_inlier_share: float = 0.15  # of the valid points: less is "no door in view"
    iterations: int = 200
    seed: int = 0

    def __post_init__(self):
        checks = (("max_range_m", 0.1, 100.0), ("min_range_m", 0.0, 10.0), ("inlier_m", 1e-4, 1.0),
                  ("max_tilt_deg", 0.0, 89.0), ("min_inlier_share", 0.0, 1.0))
        for name, lo, hi in checks:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"PlaneFitConfig.{name} must be a number in [{lo}, {hi}], got {v!r}")
        if self.min_range_m >= self.max_range_m:
            raise ValueError(f"PlaneFitConfig.min_range_m ({self.min_range_m}) must be below max_range_m "
                             f"({self.max_range_m})")
        for name, lo, hi in (("stride_px", 1, 64), ("iterations", 1, 100_000)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi):
                raise ValueError(f"PlaneFitConfig.{name} must be an integer in [{lo}, {hi}], got {v!r}")


@dataclasses.dataclass(frozen=True)
class DoorPlane:
    """A plane n·p = d in the camera frame, n the unit normal pointing at the camera (d < 0)."""

    normal_cam: np.ndarray  # [3], unit, towards the camera
    offset_m: float  # d in n·p = d
    inlier_share: float  # of the valid points
    inliers: int
    rms_m: float  # the inliers' distance to the plane, root mean square

    def in_frame(self, cam_pos, cam_mat) -> tuple[np.ndarray, float]:
        """(n, c) of this plane n·x = c in the frame the camera's pose (position, rotation whose
        columns are the camera's axes) is given in; n still points at the camera."""
        n = np.asarray(cam_mat, dtype=np.float64).reshape(3, 3) @ self.normal_cam
        # n_cam·p_cam = d with p_cam = R^T (x - cam_pos): (R n_cam)·x = d + (R n_cam)·cam_pos.
        return n, float(self.offset_m + n @ np.asarray(cam_pos, dtype=np.float64))

    @property
    def distance_m(self) -> float:
        """The camera centre's perpendicular distance to the plane."""
        return abs(self.offset_m)

    @property
    def range_on_axis_m(self) -> float:
        """Where the optical axis meets the plane, its distance from the camera (inf if parallel)."""
        # the axis point t·(0, 0, -1) on n·p = d: t = d / (-n_z) = distance / n_z
        along = float(self.normal_cam[2])
        return math.inf if along <= 1e-9 else self.distance_m / along

    @property
    def yaw_error_rad(self) -> float:
        """How far the camera must turn about its vertical (+y, up) axis to look along the door's
        inward normal: 0 when it looks straight at the door; > 0 (the normal leaning to the image's
        right) means turn left, counter-clockwise seen from above, by this angle."""
        nx, _, nz = self.normal_cam
        return math.atan2(float(nx), float(nz))

    @property
    def pitch_error_rad(self) -> float:
        """The normal's elevation in the camera frame (> 0: the door leans back, seen from the camera)."""
        nx, ny, nz = self.normal_cam
        return math.atan2(float(ny), math.hypot(float(nx), float(nz)))


def depth_points(intr: CameraIntrinsics, depth, config: PlaneFitConfig = PlaneFitConfig()) -> np.ndarray:
    """Camera-frame points [n, 3] of the depth image's valid pixels (every stride-th, within range)."""
    depth = np.asarray(depth, dtype=np.float64)
    if depth.shape != (intr.height, intr.width):
        raise ValueError(f"depth image shape {depth.shape} does not match the camera's (height, width) = "
                         f"({intr.height}, {intr.width})")
    s = config.stride_px
    v, u = np.mgrid[0:intr.height:s, 0:intr.width:s]
    d = depth[::s, ::s]
    ok = np.isfinite(d) & (d >= config.min_range_m) & (d <= config.max_range_m)
    # pixel centres: pixel (i, j) covers [i, i + 1)
    return unproject(intr, u[ok] + 0.5, v[ok] + 0.5, d[ok])


def _plane_through(p: np.ndarray) -> tuple[np.ndarray, float] | None:
    n = np.cross(p[1] - p[0], p[2] - p[0])
    norm = np.linalg.norm(n)
    if norm < 1e-12:
        return None
    n = n / norm
    return n, float(n @ p[0])


def _refine(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane of points [n, 3]: the normal is the direction of least spread."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    n = vt[-1]
    return n, float(n @ centre)


def fit_door_plane(intr: CameraIntrinsics, depth, config: PlaneFitConfig = PlaneFitConfig()) -> DoorPlane:
    """The largest near-vertical plane in a depth image (RANSAC, then least squares on its inliers).

    Raises:
      NoDoorPlane: fewer than 3 valid points, or no near-vertical plane holds `min_inlier_share`
        of them (the door is not in view, or too little of it).
      ValueError: a depth image of the wrong shape.
    """
    points = depth_points(intr, depth, config)
    if len(points) < 3:
        raise NoDoorPlane(f"the depth image has {len(points)} valid points within "
                          f"[{config.min_range_m}, {config.max_range_m}] m: nothing in view to fit a plane to")
    rng = np.random.default_rng(config.seed)
    max_vertical = math.sin(math.radians(config.max_tilt_deg))  # |n_y| of an admissible normal
    best, best_count = None, 0
    for _ in range(config.iterations):
        plane = _plane_through(points[rng.choice(len(points), 3, replace=False)])
        if plane is None or abs(plane[0][1]) > max_vertical:
            continue  # degenerate, or a floor or ceiling rather than a door
        n, d = plane
        count = int(np.count_nonzero(np.abs(points @ n - d) < config.inlier_m))
        if count > best_count:
            best, best_count = plane, count
    if best is None or best_count < config.min_inlier_share * len(points):
        share = best_count / len(points)
        raise NoDoorPlane(f"no near-vertical plane (tilt <= {config.max_tilt_deg} deg) holds "
                          f"{config.min_inlier_share:.0%} of the {len(points)} valid points (best: {share:.1%})")
    n, d = best
    for _ in range(2):  # least squares on the inliers, then once more on the refined plane's
        inliers = points[np.abs(points @ n - d) < config.inlier_m]
        n, d = _refine(inliers)
    if d > 0:  # the normal towards the camera: the camera (the origin) on its positive side
        n, d = -n, -d
    residual = inliers @ n - d
    return DoorPlane(normal_cam=n, offset_m=d, inlier_share=len(inliers) / len(points), inliers=len(inliers),
                     rms_m=float(np.sqrt(np.mean(residual ** 2))))
