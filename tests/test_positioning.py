"""Camera model and the paper's distance fit: projections, the pinhole prediction b = -1, the
paper's one-pixel sensitivity, and the handle's 3-D position from a box."""

import numpy as np
import pytest

from door_rl.perception import camera, positioning
from door_rl.perception.camera import CameraIntrinsics

INTR = CameraIntrinsics(width=640, height=480, fovy_deg=60.0)
HANDLE_M = 0.13


def test_project_and_unproject_are_inverse_and_the_axis_hits_the_centre():
    rng = np.random.default_rng(0)
    p = np.stack([rng.uniform(-0.3, 0.3, 50), rng.uniform(-0.3, 0.3, 50), -rng.uniform(0.1, 2.0, 50)], axis=1)
    uvd = camera.project(INTR, p)
    np.testing.assert_allclose(camera.unproject(INTR, uvd[:, 0], uvd[:, 1], uvd[:, 2]), p, atol=1e-12)
    np.testing.assert_allclose(camera.project(INTR, [0.0, 0.0, -1.0]), [320.0, 240.0, 1.0])
    # Right and up in the camera frame are right and up in the image (v grows downwards).
    u, v, _ = camera.project(INTR, [0.1, 0.1, -1.0])
    assert u > 320 and v < 240
    # The vertical field of view spans the image height.
    top = np.tan(np.radians(30.0))
    assert camera.project(INTR, [0.0, top, -1.0])[1] == pytest.approx(0.0, abs=1e-9)


def test_intrinsics_come_from_the_model(scene):
    wrist = CameraIntrinsics.from_model(scene.model, "wrist_camera", 96, 96)
    assert wrist.fovy_deg == pytest.approx(70.0)
    assert CameraIntrinsics.from_model(scene.model, "base_camera", 640, 480).fovy_deg == pytest.approx(60.0)
    with pytest.raises(ValueError, match="unknown camera 'nose_camera'"):
        CameraIntrinsics.from_model(scene.model, "nose_camera", 64, 64)
    with pytest.raises(ValueError, match=r"CameraIntrinsics.width must be an integer in \[1, 16384\]"):
        CameraIntrinsics(width=0, height=10, fovy_deg=60)


def test_world_and_camera_frames_round_trip(scene):
    import mujoco

    mujoco.mj_forward(scene.model, scene.data)
    cam = scene.model.camera("wrist_camera").id
    pos, mat = scene.data.cam_xpos[cam], scene.data.cam_xmat[cam]
    p_cam = np.array([0.1, 0.05, -0.5])
    p_world = camera.camera_to_world(p_cam, pos, mat)
    np.testing.assert_allclose(camera.world_to_camera(p_world, pos, mat), p_cam, atol=1e-12)
    assert np.linalg.norm(p_world - pos) == pytest.approx(np.linalg.norm(p_cam))


def _pinhole_box(center_cam, intr=INTR):
    """Box (u0, v0, u1, v1) of a horizontal lever of HANDLE_M centred at a camera-frame point."""
    ends = np.array([center_cam + [-HANDLE_M / 2, 0.01, 0], center_cam + [HANDLE_M / 2, -0.01, 0]])
    uv = camera.project(intr, ends)
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])


def test_fit_recovers_the_pinhole_exponent_from_the_papers_protocol():
    rng = np.random.default_rng(1)
    distances = np.repeat(np.arange(10.0, 100.0 + 1e-9, 5.0), 10)  # 10-100 cm, 5 cm apart, 10 each
    lengths = np.array([_pinhole_box(np.array([0.0, 0.0, -d / 100.0]))[2] - _pinhole_box(np.array([0.0, 0.0, -d / 100.0]))[0]
                        for d in distances])
    lengths = lengths + rng.uniform(-0.5, 0.5, lengths.shape)  # half a pixel of box error
    fit = positioning.fit_power_law(distances, lengths / INTR.width)
    ideal = positioning.pinhole_fit(INTR, HANDLE_M)
    assert fit.b == pytest.approx(-1.0, abs=0.01)
    assert fit.a == pytest.approx(ideal.a, rel=0.03)
    errors = positioning.distance_errors_mm(fit, distances, lengths / INTR.width)
    summary = positioning.error_summary(errors, distances)
    assert summary["median_mm"] < 4.0 and len(summary["bands"]) == 4


def test_fit_reproduces_the_papers_curve_and_its_one_pixel_sensitivity():
    a, b = positioning.PAPER_FIT
    d = np.linspace(10, 100, 19)
    fit = positioning.fit_power_law(d, a * d**b)
    assert (fit.a, fit.b) == (pytest.approx(a, rel=1e-9), pytest.approx(b, rel=1e-9))
    # One pixel less of box length in a 640-pixel image: about 4 mm at 50 cm, 1.7 cm at 1 m.
    for D, expected_mm in ((50.0, 4.0), (100.0, 17.0)):
        L = fit.ratio(D) * 640
        err_mm = 10 * (fit.distance_cm((L - 1) / 640) - D)
        assert err_mm == pytest.approx(expected_mm, rel=0.05)


def test_handle_position_from_its_box():
    fit = positioning.pinhole_fit(INTR, HANDLE_M)
    for center in ([0.05, -0.02, -0.5], [-0.1, 0.08, -0.25], [0.0, 0.0, -0.9]):
        c = np.array(center)
        est = positioning.handle_position_camera(_pinhole_box(c), INTR, fit, HANDLE_M)
        np.testing.assert_allclose(est, c, atol=1e-9)
    with pytest.raises(ValueError, match="positive size"):
        positioning.handle_position_camera([10, 10, 10, 20], INTR, fit, HANDLE_M)
    with pytest.raises(ValueError, match="positive and finite"):
        positioning.fit_power_law([10, 20], [0.5, -1.0])
