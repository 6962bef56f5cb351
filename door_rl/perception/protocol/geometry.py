"""The protocol's geometry without rendering: where the grip sits in the handle, the handle's exact
silhouette from its geoms, whether it fits the view at a distance (`handle_fits_view`,
`usable_distances`) and K from the silhouette without pixels (`geometric_ratio`).

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import math

import numpy as np

from door_rl.perception import scene as handle_scene
from door_rl.perception.camera import CameraIntrinsics, quat_to_mat
from door_rl.perception.protocol.config import ProtocolConfig


def grip_local_m(mj_model, handle: str) -> np.ndarray:
    """The grip's centre in the handle's body frame [m] (the point the renderer's "handle_pos" is)."""
    return np.array(mj_model.geom_pos[mj_model.geom(handle_scene.SHAPES[handle].geoms[-1]).id], dtype=np.float64)


def grip_behind_front_m(mj_model, handle: str) -> float:
    """How far the grip's centre lies behind the handle's front plane [m] (the lever bar's radius)."""
    return float(handle_scene.SHAPES[handle].standoff_m + grip_local_m(mj_model, handle)[1])


def _handle_primitives(mj_model, handle: str, rim_points: int = 180):
    """The handle's geoms in its body frame as spheres (centres [n, 3], radii [n]) and points [m, 3].

    A capsule's silhouette is bounded by its two end spheres and a cylinder's by its two rims
    (the tangent planes of a convex hull of spheres or discs touch one of them), so these give
    the handle's exact extent in the image (the rims to r·(1 - cos(pi / rim_points)))."""
    import mujoco

    centres, radii, points = [], [], []
    phi = np.linspace(0.0, 2 * np.pi, rim_points, endpoint=False)
    for name in handle_scene.SHAPES[handle].geoms:
        g = mj_model.geom(name).id
        kind, size = int(mj_model.geom_type[g]), mj_model.geom_size[g]
        pos, R = np.asarray(mj_model.geom_pos[g], dtype=np.float64), quat_to_mat(mj_model.geom_quat[g])
        if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            centres.append(pos)
            radii.append(size[0])
        elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            for s in (-1.0, 1.0):
                centres.append(pos + s * size[1] * R[:, 2])
                radii.append(size[0])
        elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            for s in (-1.0, 1.0):
                ring = np.cos(phi)[:, None] * R[:, 0] + np.sin(phi)[:, None] * R[:, 1]
                points.append(pos + s * size[1] * R[:, 2] + size[0] * ring)
        else:
            raise ValueError(f"geom {name!r} of the {handle} has a type (mjtGeom {kind}) the view check does not know")
    points = np.concatenate(points) if points else np.zeros((0, 3))
    return np.array(centres).reshape(-1, 3), np.array(radii, dtype=np.float64), points


def _tangent_slopes(x0, z0, r):
    """Slopes t (x = t·z) of the two planes through the camera's axis tangent to spheres at lateral
    x0, depth z0 > r, radius r: the sphere's extent in the image along x is f·t."""
    s = r * np.sqrt(x0**2 + z0**2 - r**2)
    den = z0**2 - r**2
    return (x0 * z0 - s) / den, (x0 * z0 + s) / den


def silhouette_slopes(mj_model, handle: str, distance_cm: float, offset_m=(0.0, 0.0)) -> np.ndarray:
    """[2, 2]: ((min, max) of lateral / depth, (min, max) of vertical / depth) over the handle's
    silhouette, for a camera looking straight at the door at D (to the handle's front), aimed at
    the grip and moved by `offset_m` (right, up) [m]. The image spans f·slope from its centre."""
    centres, radii, points = _handle_primitives(mj_model, handle)
    grip = grip_local_m(mj_model, handle)
    cam = np.array([grip[0] + offset_m[0], -(distance_cm / 100.0 + handle_scene.SHAPES[handle].standoff_m),
                    grip[2] + offset_m[1]])
    c, p = centres - cam, points - cam
    out = np.zeros((2, 2))
    # Camera coordinates of body-frame points: lateral = body x, vertical = body z, depth = body y.
    for row, body_axis in ((0, 0), (1, 2)):
        slopes = [p[:, body_axis] / p[:, 1]] if len(p) else []
        if len(c):
            slopes += list(_tangent_slopes(c[:, body_axis], c[:, 1], radii))
        slopes = np.concatenate(slopes)
        out[row] = slopes.min(), slopes.max()
    return out


def view_extent(mj_model, handle: str, distance_cm: float, offset_m: float = 0.0, angle_deg: float = 0.0) -> np.ndarray:
    """The handle's largest reach from the optical axis (|lateral| / depth, |vertical| / depth),
    worst case over placement errors up to `offset_m` and yaw / pitch errors up to `angle_deg`.
    The image holds the handle if f·reach < (W / 2, H / 2)."""
    worst = np.zeros(2)
    for ox in (-offset_m, offset_m):
        for oz in (-offset_m, offset_m):
            worst = np.maximum(worst, np.abs(silhouette_slopes(mj_model, handle, distance_cm, (ox, oz))).max(axis=1))
    # A turn of the camera by theta moves every ray's angle by about theta.
    return np.tan(np.arctan(worst) + math.radians(angle_deg))


def geometric_ratio(mj_model, intr: CameraIntrinsics, handle: str, distance_cm) -> np.ndarray:
    """K without pixels: the silhouette's extent along the handle's axis over the image's, for a
    camera aimed straight at the grip (the pinhole prediction for the real 3-D handle)."""
    row = 0 if handle_scene.SHAPES[handle].along == "x" else 1
    image_px = intr.width if row == 0 else intr.height
    return np.array([intr.focal_px * np.diff(silhouette_slopes(mj_model, handle, float(d))[row])[0] / image_px
                     for d in np.atleast_1d(distance_cm)])


def handle_fits_view(mj_model, intr: CameraIntrinsics, handle: str, distance_cm: float, offset_m: float = 0.0,
                     angle_deg: float = 0.0, margin_px: float = 1.0) -> bool:
    """Whether the whole handle stays at least `margin_px` inside the image (see `view_extent`):
    a box that touches the border is cut and its length no longer measures the distance."""
    reach = view_extent(mj_model, handle, distance_cm, offset_m, angle_deg) * intr.focal_px
    return bool(reach[0] <= intr.width / 2 - margin_px and reach[1] <= intr.height / 2 - margin_px)


def usable_distances(config: ProtocolConfig, mj_model, intr: CameraIntrinsics) -> tuple[list, list]:
    """(distances where the handle fits the view, distances skipped) [cm]."""
    kept, skipped = [], []
    for d in config.distances_cm:
        fits = handle_fits_view(mj_model, intr, config.handle, float(d), float(config.offset_bound_m(d)),
                                config.angle_error_deg)
        (kept if fits else skipped).append(float(d))
    return kept, skipped
