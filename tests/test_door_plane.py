"""The door's plane from a depth image (door_rl.perception.door_plane), on depth images ray-cast
here from known planes: a door turned by a known yaw at a known distance, the floor below it and
background beyond the range limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from door_rl.perception.camera import CameraIntrinsics
from door_rl.perception.door_plane import DoorPlane, NoDoorPlane, PlaneFitConfig, depth_points, fit_door_plane

INTR = CameraIntrinsics(width=160, height=120, fovy_deg=60.0)
CAMERA_HEIGHT_M = 0.5


def _rays(intr: CameraIntrinsics) -> np.ndarray:
    """Camera-frame ray directions [H, W, 3] through the pixel centres, scaled to depth 1."""
    v, u = np.mgrid[0:intr.height, 0:intr.width] + 0.5
    f = intr.focal_px
    cx, cy = intr.principal_point
    return np.stack([(u - cx) / f, -(v - cy) / f, -np.ones_like(u)], axis=-1)


def _depth(door_distance_m: float, yaw_deg: float, floor: bool = True, door_half_width_m: float | None = None,
           noise_m: float = 0.0, seed: int = 0) -> np.ndarray:
    """Depth [H, W] of a door plane whose inward normal is the optical axis turned by yaw about +y,
    crossing the axis `door_distance_m` away, and a floor CAMERA_HEIGHT_M below the camera."""
    rays = _rays(INTR)
    yaw = math.radians(yaw_deg)
    n = np.array([math.sin(yaw), 0.0, math.cos(yaw)])  # towards the camera
    d = -door_distance_m * math.cos(yaw)  # the axis point (0, 0, -D) lies on it
    denom = rays @ n
    t_door = np.where(denom < -1e-9, d / np.where(denom < -1e-9, denom, -1.0), np.inf)
    if door_half_width_m is not None:  # a door of finite width around the axis point, the rest is open
        hit = rays * t_door[..., None]
        centre = np.array([0.0, 0.0, -door_distance_m])
        across = np.array([math.cos(yaw), 0.0, -math.sin(yaw)])
        t_door = np.where(np.abs((hit - centre) @ across) <= door_half_width_m, t_door, np.inf)
    t_floor = np.full(t_door.shape, np.inf)
    if floor:
        down = rays[..., 1]
        t_floor = np.where(down < -1e-9, -CAMERA_HEIGHT_M / np.where(down < -1e-9, down, -1.0), np.inf)
    depth = np.minimum(t_door, t_floor)  # depth = t, since the rays have unit depth
    if noise_m:
        depth = depth + np.random.default_rng(seed).normal(0.0, noise_m, depth.shape)
    return np.where(np.isfinite(depth), depth, 0.0)


@pytest.mark.parametrize("distance_m, yaw_deg", [(1.0, 0.0), (0.8, 12.0), (2.0, -20.0)])
def test_the_fit_finds_the_doors_distance_and_the_cameras_yaw(distance_m, yaw_deg):
    plane = fit_door_plane(INTR, _depth(distance_m, yaw_deg, noise_m=0.002))
    assert isinstance(plane, DoorPlane)
    assert math.degrees(plane.yaw_error_rad) == pytest.approx(yaw_deg, abs=0.3)
    assert abs(math.degrees(plane.pitch_error_rad)) < 0.3
    assert plane.range_on_axis_m == pytest.approx(distance_m, abs=0.005)
    assert plane.distance_m == pytest.approx(distance_m * math.cos(math.radians(yaw_deg)), abs=0.005)
    assert plane.normal_cam[2] > 0 and plane.offset_m < 0 and np.linalg.norm(plane.normal_cam) == pytest.approx(1.0)
    assert plane.rms_m < 0.004


def test_the_floor_is_not_taken_for_the_door_even_where_it_fills_more_of_the_image():
    # A narrow door (30 cm wide) far away: the floor fills more of the image than the door does.
    depth = _depth(2.5, 10.0, door_half_width_m=0.15)
    points = depth_points(INTR, depth)
    floor_share = np.mean(np.abs(points[:, 1] + CAMERA_HEIGHT_M) < 0.01)
    plane = fit_door_plane(INTR, depth, PlaneFitConfig(min_inlier_share=0.05))
    assert floor_share > plane.inlier_share  # the floor is the larger plane...
    assert math.degrees(plane.yaw_error_rad) == pytest.approx(10.0, abs=0.5)  # ...and the door the one found


def test_no_door_in_view_is_said_plainly():
    with pytest.raises(NoDoorPlane, match="valid points"):
        fit_door_plane(INTR, np.zeros((INTR.height, INTR.width)))  # nothing hit
    with pytest.raises(NoDoorPlane, match="near-vertical plane"):
        fit_door_plane(INTR, _depth(50.0, 0.0))  # the door beyond the range limit: only the floor left


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="depth image shape"):
        fit_door_plane(INTR, np.ones((10, 10)))
    with pytest.raises(ValueError, match=r"PlaneFitConfig.inlier_m must be a number in \[0.0001, 1.0\]"):
        PlaneFitConfig(inlier_m=0.0)
    with pytest.raises(ValueError, match="PlaneFitConfig.stride_px must be an integer"):
        PlaneFitConfig(stride_px=0)
    with pytest.raises(ValueError, match="min_range_m"):
        PlaneFitConfig(min_range_m=5.0, max_range_m=4.0)
