"""Pinhole camera model of the scene's cameras, taken from the MuJoCo model.

Conventions (MuJoCo's): a camera looks along -z of its frame, with +x to the right of the image
and +y up. Pixel coordinates are continuous, u to the right and v down, with pixel (i, j)
covering [i, i+1) x [j, j+1), so the image centre is (W/2, H/2). MuJoCo's `fovy` is the vertical
field of view and pixels are square.

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class CameraIntrinsics:
    """Image size [px] and vertical field of view [deg] of one camera."""

    width: int
    height: int
    fovy_deg: float

    def __post_init__(self):
        for name in ("width", "height"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 1 <= v <= 16384):
                raise ValueError(f"CameraIntrinsics.{name} must be an integer in [1, 16384] px, got {v!r}")
        if not (0.1 <= float(self.fovy_deg) <= 179.0):
            raise ValueError(f"CameraIntrinsics.fovy_deg must be in [0.1, 179], got {self.fovy_deg!r}")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (the same for x and y: square pixels)."""
        return 0.5 * self.height / math.tan(math.radians(self.fovy_deg) / 2.0)

    @property
    def principal_point(self) -> tuple[float, float]:
        return 0.5 * self.width, 0.5 * self.height

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 intrinsic matrix for the image convention above (camera looking along +z')."""
        f = self.focal_px
        cx, cy = self.principal_point
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_model(cls, mj_model, camera: str, width: int, height: int) -> "CameraIntrinsics":
        """The intrinsics of a named camera of a MuJoCo model at a chosen resolution."""
        try:
            cam_id = mj_model.camera(camera).id
        except KeyError as err:
            names = [mj_model.camera(i).name for i in range(mj_model.ncam)]
            raise ValueError(f"unknown camera {camera!r}; the model has {names}") from err
        return cls(width=width, height=height, fovy_deg=float(mj_model.cam_fovy[cam_id]))


def project(intr: CameraIntrinsics, p_cam) -> np.ndarray:
    """Camera-frame points [..., 3] (m) -> [..., 3] of (u px, v px, depth m in front of the camera)."""
    p = np.asarray(p_cam, dtype=np.float64)
    depth = -p[..., 2]
    f = intr.focal_px
    cx, cy = intr.principal_point
    u = cx + f * p[..., 0] / depth
    v = cy - f * p[..., 1] / depth
    return np.stack([u, v, depth], axis=-1)


def unproject(intr: CameraIntrinsics, u, v, depth) -> np.ndarray:
    """Inverse of `project`: pixel (u, v) at `depth` m in front of the camera -> camera-frame point."""
    f = intr.focal_px
    cx, cy = intr.principal_point
    u, v, depth = (np.asarray(a, dtype=np.float64) for a in (u, v, depth))
    return np.stack([(u - cx) * depth / f, -(v - cy) * depth / f, -depth], axis=-1)


def world_to_camera(p_world, cam_pos, cam_mat) -> np.ndarray:
    """World points [..., 3] into the frame of a camera at `cam_pos` with rotation `cam_mat` (3x3, MuJoCo's cam_xmat)."""
    R = np.asarray(cam_mat, dtype=np.float64).reshape(3, 3)
    return (np.asarray(p_world, dtype=np.float64) - np.asarray(cam_pos)) @ R


def camera_to_world(p_cam, cam_pos, cam_mat) -> np.ndarray:
    R = np.asarray(cam_mat, dtype=np.float64).reshape(3, 3)
    return np.asarray(p_cam, dtype=np.float64) @ R.T + np.asarray(cam_pos)


def quat_to_mat(q) -> np.ndarray:
    """Rotation matrix [3, 3] of a unit quaternion (w, x, y, z), MuJoCo's convention."""
    w, x, y, z = (float(c) for c in q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
