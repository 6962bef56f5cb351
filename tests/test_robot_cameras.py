"""The robot's own cameras: rendered in the env batch with the handle's box from segmentation, and
the wrist camera's pose from the D-H kinematics, which the box-to-position path uses."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from door_rl import envs
from door_rl.perception import camera, positioning
from door_rl.perception import robot_cameras as rc

WORLDS = 4


@pytest.fixture(scope="module")
def pre_grasp():
    # Starts on the scripted expert's path just before the grasp: the wrist camera faces the lever.
    env = envs.make("DoorOpen", impl="warp", max_worlds=WORLDS, expert_start_probability=1.0,
                    expert_start_time_s=(2.4, 2.6))
    reset = jax.jit(jax.vmap(lambda k: env.reset_with(k, env.randomization, env.start_curriculum)))
    state = reset(jax.random.split(jax.random.PRNGKey(0), WORLDS))
    cams = rc.RobotCameras(env, WORLDS, width=64, height=48)
    return env, state, cams, cams.render(state)


def test_wrist_camera_pose_from_kinematics_equals_mujocos(pre_grasp):
    env, state, _, _ = pre_grasp
    d = state.pipeline_state
    cam = env.mj_model.camera("wrist_camera").id
    for i in range(WORLDS):
        q = np.asarray(d.qpos[i][env.arm_qpos])
        p, R = rc.wrist_camera_pose(q, env.mj_model)
        o0 = np.asarray(d.site_xpos[i, env.frame0_site])
        R0 = np.asarray(d.site_xmat[i, env.frame0_site]).reshape(3, 3)
        np.testing.assert_allclose(np.asarray(p), R0.T @ (np.asarray(d.cam_xpos[i, cam]) - o0), atol=1e-5)
        np.testing.assert_allclose(np.asarray(R), R0.T @ np.asarray(d.cam_xmat[i, cam]).reshape(3, 3), atol=1e-5)


def test_both_cameras_render_and_the_wrist_camera_boxes_the_handle(pre_grasp):
    env, state, cams, out = pre_grasp
    m = env.mj_model
    for name in rc.CAMERAS:
        o = out[name]
        assert o["images"].shape == (WORLDS, 48, 64, 3) and o["images"].dtype == np.uint8
        assert np.all(np.isfinite(o["depth_m"]))
        # Each world shows its own door panel.
        assert all(m.geom("door_panel_geom").id in np.unique(o["segmentation"][i]) for i in range(WORLDS)), name
    o = out["wrist_camera"]
    assert o["has_box"].all()
    rose = m.geom("handle_rose").id
    for i in range(WORLDS):
        u0, v0, u1, v1 = o["boxes"][i]
        # The rose's centre (visible above the gripper) projects into the handle's box.
        p_cam = camera.world_to_camera(np.asarray(state.pipeline_state.geom_xpos[i, rose]), o["camera_pos"][i],
                                       o["camera_mat"][i])
        u, v, depth = camera.project(cams.intrinsics["wrist_camera"], p_cam)
        assert u0 - 1 <= u <= u1 + 1 and v0 - 1 <= v <= v1 + 1, (i, (u, v), o["boxes"][i])
        assert 0.02 < depth < 0.5


def test_handle_position_in_the_robot_frame_from_a_box_and_the_joint_angles(pre_grasp):
    env, state, cams, _ = pre_grasp
    d = state.pipeline_state
    intr = cams.intrinsics["wrist_camera"]
    length_m = 0.13
    fit = positioning.pinhole_fit(intr, length_m)
    q = np.asarray(d.qpos[0][env.arm_qpos])
    cam_pos, cam_mat = (np.asarray(a) for a in rc.wrist_camera_pose(q, env.mj_model))
    truth = cam_pos + cam_mat @ np.array([0.03, -0.02, -0.4])  # 40 cm in front of the camera (it looks along -z)
    u, v, depth = camera.project(intr, camera.world_to_camera(truth, cam_pos, cam_mat))
    assert depth > 0
    half = 0.5 * intr.focal_px * length_m / depth  # the box a pinhole camera gives a 13 cm handle
    box = (u - half, v - 3.0, u + half, v + 3.0)
    np.testing.assert_allclose(rc.handle_position_robot(box, intr, fit, length_m, q, env.mj_model), truth, atol=1e-6)


def test_robot_cameras_name_bad_input():
    with pytest.raises(ValueError, match="impl='warp'"):
        rc.RobotCameras(envs.make("DoorReach", impl="jax"), 2)
