"""The handle from depth (`perception.handle_depth`) and the protocol's depth method on depth
images ray-cast from a known door plane and a capsule lever standing out of it, seen by a known
pinhole camera: the handle's points, the lever's middle, standoff, height and length, the door
plane in the world frame, D to the handle's front, the depth noise model and its bounds. No
rendering: every case costs well under a second."""

import numpy as np
import pytest

from door_rl.perception import handle_depth, protocol
from door_rl.perception import scene as handle_scene
from door_rl.perception.camera import CameraIntrinsics, project, unproject, world_to_camera

INTR = CameraIntrinsics(width=320, height=240, fovy_deg=60.0)
# The protocol's lever on a door whose face is y = 0 (normal towards the camera: -y): a capsule
# along +x from its pivot, its axis 6.1 cm out of the door at 1 m height.
RADIUS, HALF_LENGTH = handle_scene.LEVER_RADIUS_M, handle_scene.LEVER_HALF_LENGTH_M
AXIS_STANDOFF = 0.05 + RADIUS
MIDDLE = np.array([HALF_LENGTH, -AXIS_STANDOFF, 1.0])
N, C = np.array([0.0, -1.0, 0.0]), 0.0


def _ray_cast(cam_pos, cam_mat, lever: bool = True) -> np.ndarray:
    """Depth [H, W] along the optical axis of the door plane and the lever, through pixel centres."""
    v, u = np.mgrid[0:INTR.height, 0:INTR.width] + 0.5
    d_cam = unproject(INTR, u, v, np.ones_like(u))  # depth 1 along the axis: t is the depth
    w = d_cam @ np.asarray(cam_mat).T
    o = np.asarray(cam_pos, dtype=np.float64)
    t = np.where(w[..., 1] > 0, -o[1] / np.where(w[..., 1] > 0, w[..., 1], 1.0), np.inf)  # the door y = 0
    if lever:
        a, b = MIDDLE - [HALF_LENGTH, 0, 0], MIDDLE + [HALF_LENGTH, 0, 0]
        # The cylinder along x: |(o + t w - a)_yz| = r, between the two ends.
        oy, oz, wy, wz = o[1] - a[1], o[2] - a[2], w[..., 1], w[..., 2]
        qa, qb, qc = wy**2 + wz**2, 2 * (oy * wy + oz * wz), oy**2 + oz**2 - RADIUS**2
        disc = qb**2 - 4 * qa * qc
        tc = np.where(disc >= 0, (-qb - np.sqrt(np.maximum(disc, 0))) / (2 * np.maximum(qa, 1e-12)), np.inf)
        x = o[0] + tc * w[..., 0]
        t = np.minimum(t, np.where((x >= a[0]) & (x <= b[0]) & (tc > 0), tc, np.inf))
        for centre in (a, b):  # the two round ends
            oc = o - centre
            qb = 2 * (w @ oc)
            qa = np.sum(w * w, axis=-1)
            disc = qb**2 - 4 * qa * (oc @ oc - RADIUS**2)
            ts = np.where(disc >= 0, (-qb - np.sqrt(np.maximum(disc, 0))) / (2 * qa), np.inf)
            t = np.minimum(t, np.where(ts > 0, ts, np.inf))
    return np.where(np.isfinite(t), t, 0.0).astype(np.float32)


def _camera(front_m: float, offset=(0.004, -0.003)):
    """A camera looking straight at the door `front_m` in front of the lever's front, near its middle."""
    pos = np.array([MIDDLE[0] + offset[0], -(AXIS_STANDOFF + RADIUS + front_m), MIDDLE[2] + offset[1]])
    return pos, protocol.STRAIGHT_CAMERA_MAT


def _lever_box(cam_pos, cam_mat) -> np.ndarray:
    """The lever's box in the image (its capsule's extreme points projected; tight enough here)."""
    ends = [MIDDLE + [s * (HALF_LENGTH + RADIUS), 0, dz] for s in (-1, 1) for dz in (-RADIUS, RADIUS)]
    uv = project(INTR, world_to_camera(np.array(ends), cam_pos, cam_mat))[:, :2]
    return np.concatenate([uv.min(0), uv.max(0)])


@pytest.mark.parametrize("front_m", [0.15, 0.5])
def test_the_levers_middle_and_standoff_come_back_from_its_depth(front_m):
    cam_pos, cam_mat = _camera(front_m)
    depth = _ray_cast(cam_pos, cam_mat)
    points = handle_depth.handle_points(INTR, depth, _lever_box(cam_pos, cam_mat), cam_pos, cam_mat, N, C)
    assert len(points) >= handle_depth.MIN_POINTS
    standout = points @ N - C
    assert standout.min() >= handle_depth.STEP_M and standout.max() <= AXIS_STANDOFF + RADIUS + 1e-6
    tip_dir = handle_depth.lever_axis(N)
    np.testing.assert_allclose(tip_dir, [1.0, 0.0, 0.0], atol=1e-12)  # z x n, along the door
    lever = handle_depth.lever_from_points(points, N, C, tip_dir, RADIUS)
    assert np.linalg.norm(lever.middle - MIDDLE) < 1e-3, lever.middle - MIDDLE
    assert lever.axis_standoff_m == pytest.approx(AXIS_STANDOFF, abs=1e-3)
    assert lever.front_standoff_m == pytest.approx(AXIS_STANDOFF + RADIUS, abs=1e-3)
    assert lever.height_m == pytest.approx(MIDDLE[2], abs=1e-3)
    # Short by the 1st / 99th percentiles: the round ends, half discs seen from the front, hold few
    # points, so 1 % of them reaches 5-6 mm into each end (the middle does not move: both ends do).
    assert 2 * HALF_LENGTH - 0.015 < lever.length_m < 2 * HALF_LENGTH
    # The grasp point: a quarter of the catalogue's length from the middle towards the tip.
    np.testing.assert_allclose(lever.point_at(0.75, 0.13), lever.middle + 0.25 * 0.13 * tip_dir, atol=1e-12)
    assert lever.points == len(points)


def test_a_box_on_the_bare_door_holds_no_handle_points():
    cam_pos, cam_mat = _camera(0.3)
    depth = _ray_cast(cam_pos, cam_mat)
    box = _lever_box(cam_pos, cam_mat)
    # The same box with the lever gone, and a box beside the lever on the door's face.
    bare = _ray_cast(cam_pos, cam_mat, lever=False)
    assert len(handle_depth.handle_points(INTR, bare, box, cam_pos, cam_mat, N, C)) == 0
    assert len(handle_depth.handle_points(INTR, depth, [10.0, 10.0, 60.0, 40.0], cam_pos, cam_mat, N, C)) == 0
    # A box cut short of the lever's ends: grown by a fifth each way, it takes in more of the lever.
    mid_u = 0.5 * (box[0] + box[2])
    small = [mid_u - 0.3 * (box[2] - box[0]), box[1], mid_u + 0.3 * (box[2] - box[0]), box[3]]
    assert len(handle_depth.handle_points(INTR, depth, small, cam_pos, cam_mat, N, C, grow=0.0)) < len(
        handle_depth.handle_points(INTR, depth, small, cam_pos, cam_mat, N, C))


def test_the_protocols_depth_estimate_measures_d_to_the_handles_front():
    # The door plane fitted to the camera's own depth image, taken to the world frame, then D as
    # the protocol defines it: the camera to the lever's front (the door face less the standoff).
    cam_mat = _turn_z(np.radians(0.4)) @ protocol.STRAIGHT_CAMERA_MAT  # turned 0.4 deg about the vertical
    cam_pos = np.array([MIDDLE[0] + 0.004, -(AXIS_STANDOFF + RADIUS + 0.4), MIDDLE[2] - 0.003])
    depth = _ray_cast(cam_pos, cam_mat)
    n, c, distance = protocol.door_plane_world(INTR, depth, cam_pos, cam_mat)
    np.testing.assert_allclose(n, N, atol=1e-5)
    assert c == pytest.approx(C, abs=1e-5) and distance == pytest.approx(-cam_pos[1], abs=1e-5)
    shape = handle_scene.SHAPES["lever"]
    assert shape.standoff_m == pytest.approx(AXIS_STANDOFF + RADIUS)
    arrays = {"distance_cm": np.array([40.0]), "depth_m": depth[None], "camera_pos": cam_pos[None],
              "camera_mat": cam_mat[None], "mirror": np.zeros(1), "clipped": np.zeros(1, bool)}
    config = protocol.ProtocolConfig(width=INTR.width, height=INTR.height)
    est = protocol.depth_estimates(arrays, {"exact": (_lever_box(cam_pos, cam_mat)[None], np.ones(1, bool)),
                                            "none": (np.zeros((1, 4)), np.zeros(1, bool))}, config, INTR, seed=0)
    assert est["exact"]["status"][0] == "ok" and est["none"]["status"][0] == "no_box"
    assert est["exact"]["distance_cm"][0] == pytest.approx(40.0, abs=0.1)  # 1 mm
    assert np.linalg.norm(est["exact"]["grip_pos"][0] - MIDDLE) < 1e-3


def _turn_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_the_depth_noise_grows_with_range_squared_and_is_reproducible():
    depth = np.full((200, 200), 0.5)
    depth[:10] = 0.0  # no return: stays none
    rng = lambda: np.random.default_rng([3, 7])  # noqa: E731
    noisy = protocol.noisy_depth(depth, 0.002, rng())
    np.testing.assert_array_equal(noisy, protocol.noisy_depth(depth, 0.002, rng()))
    assert np.all(noisy[:10] == 0.0)
    assert np.std(noisy[10:] - 0.5) == pytest.approx(0.002 * 0.5**2, rel=0.05)  # 0.5 mm at 0.5 m
    assert np.std(protocol.noisy_depth(np.full((200, 200), 1.0), 0.002, rng()) - 1.0) == pytest.approx(0.002, rel=0.05)
    np.testing.assert_array_equal(protocol.noisy_depth(depth, 0.0, rng()), depth)


def test_bad_inputs_are_named():
    for k in (-0.001, 0.05, float("nan")):
        with pytest.raises(ValueError, match=r"ProtocolConfig.depth_noise_std_m_per_m2 must be in \[0, 0.02\]"):
            protocol.ProtocolConfig(depth_noise_std_m_per_m2=k)
    cam_pos, cam_mat = _camera(0.3)
    with pytest.raises(ValueError, match=r"depth_m has shape \(120, 160\), not the camera's"):
        handle_depth.handle_points(INTR, np.zeros((120, 160)), [0, 0, 10, 10], cam_pos, cam_mat, N, C)
    with pytest.raises(ValueError, match="far_m .* must be above step_m"):
        handle_depth.handle_points(INTR, np.zeros((240, 320)), [0, 0, 10, 10], cam_pos, cam_mat, N, C, 0.05, 0.02)
    with pytest.raises(ValueError, match=r"points must be \[N, 3\] with N >= 1"):
        handle_depth.lever_from_points(np.zeros((0, 3)), N, C, [1.0, 0.0, 0.0], RADIUS)
    with pytest.raises(ValueError, match="vertical: no lever axis"):
        handle_depth.lever_axis([0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="the depth method measures a lever, not a knob"):
        protocol.depth_estimates({}, {}, protocol.ProtocolConfig(handle="knob"), INTR, seed=0)
