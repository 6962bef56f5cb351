"""The door opening with perception in the loop (door_rl.mission).

Without rendering: the config's checks, the estimated target moved with the door exactly as the
door model's joints move the true one (both hinge sides), a box turned back from the quarter-
turned image, the failure taxonomy. With OpenGL, in one fresh subprocess (as tests/test_video.py
does, and skipped with the renderer's reason where there is none): each phase on fixed doors —
alignment within tolerance against the true yaw, the handle located within 1 cm, the door opened
past its target without touching the panel (a left- and a right-hinged door with the policy, a
right-hinged one with the §2.4 trajectory planned on the estimate; the right-hinged policy door
starts 2.4 m away, off its axis and turned, and drives in first, ending in the working area) —
and the two refusals: a
handle out of the camera's view ends "handle_not_found", a handle at a height no door here has
ends "implausible_detection", neither with the gripper ever closed.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import mujoco
import numpy as np
import pytest

from door_rl.mission import sequence as mission  # its private helpers are tested too
from door_rl.sim.standin import StandInConfig, StandInDriver

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("field, value", [("align_tolerance_rad", 0.0), ("look_standoff_m", 2.0),
                                          ("image_width", 0), ("handle_height_m", (1.2, 0.8)),
                                          ("open_timeout_steps", 0), ("approach_standoff_m", 2.0),
                                          ("approach_depth_width", 0)])
def test_bad_mission_settings_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        mission.MissionConfig(**{field: value})


@pytest.mark.parametrize("episode", [0, 4])  # a left- and a right-hinged door
def test_the_estimated_target_moves_with_the_door_as_the_true_one_does(episode):
    driver = StandInDriver(StandInConfig.unperturbed(task="DoorOpen"), seed=0)
    driver.reset(episode_seed=episode)
    geom = mission.RobotGeometry.from_model(driver.model)
    start = driver.read()
    grasp = mission._frame0_to_door(start.target_in_frame0_m, start.base_pose_in_door, geom.frame0_height_m)
    np.testing.assert_allclose(grasp, mission.true_grasp_in_door(driver), atol=1e-9)
    est = mission.EstimatedTargetDriver(driver, grasp, start.right_hinged, geom.frame0_height_m)
    m, d, ids = driver.model, driver.data, driver.ids
    assert start.right_hinged == (episode == 4)
    for door, handle, base in ((0.0, 0.6, (0.0, 0.0, 0.0)), (0.5, 0.6, (0.1, -0.2, 0.3)), (1.2, 0.3, (-0.3, 0.4, -0.5))):
        d.qpos[ids.door_qpos], d.qpos[ids.handle_qpos] = door, handle
        d.qpos[ids.base_qpos] = base
        mujoco.mj_forward(m, d)
        truth = driver._measure()
        p = est.target_in_door(handle, door)
        np.testing.assert_allclose(mission._door_to_frame0(p, truth.base_pose_in_door, geom.frame0_height_m),
                                   truth.target_in_frame0_m, atol=1e-9)


def test_a_box_found_in_the_quarter_turned_image_is_turned_back():
    image = np.zeros((240, 320), bool)
    image[100:130, 40:200] = True  # rows v 100-130, columns u 40-200
    upright = np.rot90(image, 1)
    rows, cols = np.nonzero(upright)
    box = mission._box_to_unrotated((cols.min(), rows.min(), cols.max() + 1, rows.max() + 1), 320)
    np.testing.assert_allclose(box, (40, 100, 200, 130))


@pytest.mark.parametrize("right_hinged", [False, True])
def test_each_look_puts_the_whole_lever_above_the_palm_in_the_image(right_hinged):
    # The wrist camera's own image has the lever along its vertical and the gripper's palm over
    # its bottom two fifths: aimed at the grasp point (the 3/4 point), a lever pointing up the
    # image (a left-hinged door's) would have its pivot 9.75 cm below the centre, under the palm.
    import jax.numpy as jnp

    from door_rl.expert.plan import grasp_orientation
    from door_rl.perception.camera import CameraIntrinsics, project, world_to_camera
    from door_rl.perception.robot_cameras import wrist_camera_mount

    driver = StandInDriver(StandInConfig.unperturbed(task="DoorOpen"), seed=0)
    geom = mission.RobotGeometry.from_model(driver.model)
    config = mission.MissionConfig()
    intr = CameraIntrinsics.from_model(geom.mj_model, mission.WRIST_CAMERA, config.image_width, config.image_height)
    _, mount_rot = wrist_camera_mount(geom.mj_model)
    for n in (np.array([-1.0, 0.0, 0.0]), np.array([-0.98, 0.2, 0.0]) / np.linalg.norm([0.98, 0.2, 0.0])):
        c = float(n @ np.array([0.6, 0.0, 0.0]))  # the door's face 0.6 m ahead
        down = mission.wrist_image_down(geom, n)
        np.testing.assert_allclose(down, mission.handle_depth.lever_axis(n, 1.0), atol=1e-6)
        tip = mission.handle_depth.lever_axis(n, 1.0 if right_hinged else -1.0)
        grasp = np.array([0.6, 0.05, 0.2]) + mission.LEVER_STANDOFF_M * n
        grasp = grasp - (grasp @ n - c - mission.LEVER_STANDOFF_M) * n
        pivot = grasp - mission.GRASP_FRACTION * mission.LEVER_LENGTH_M * tip
        ends = np.stack([pivot, pivot + mission.LEVER_LENGTH_M * tip])
        est = mission.HandleEstimate(grasp_point_m=grasp, lever_length_m=0.13, standoff_m=0.06, height_m=1.0,
                                     box_px=np.zeros(4), score=1.0, points=100)
        for standoff, aim in ((config.second_look_standoff_m, mission.measure_aim(geom, config, est, n, right_hinged)),
                              (config.look_standoff_m, mission.lever_view_aim(geom, config, grasp, n, right_hinged,
                                                                              config.look_standoff_m))):
            aim = aim - (aim @ n - c) * n  # look_pose's camera: on the aim's normal, `standoff` out
            cam_rot = np.asarray(grasp_orientation(jnp.asarray(n, jnp.float32)), float) @ mount_rot
            uvd = project(intr, world_to_camera(ends, aim + standoff * n, cam_rot))
            rows = np.sort(uvd[:, 1])
            assert rows[0] > 0.0 and rows[1] < 0.6 * config.image_height, (standoff, rows)
            assert np.mean(rows) == pytest.approx(0.5 * config.image_height - config.look_lift_px, abs=1.0)
            assert np.all(np.abs(uvd[:, 0] - 0.5 * config.image_width) < 1.0)  # the lever along the image's vertical


def test_failures_are_named_by_the_first_cause_that_applies():
    status = {"panel_contact": False, "success": True, "door_angle_rad": 1.1}

    def kind(result, status, err):
        return mission.failure_kind(mission.standin_facts(result, status, err))

    opened = mission.MissionResult("opened", {})
    assert kind(opened, status, 0.003) is None
    assert kind(opened, dict(status, panel_contact=True), 0.003) == "collision"
    failed = mission.MissionResult("open_failed", {})
    assert kind(failed, dict(status, success=False), 0.05) == "position_error"
    assert kind(failed, dict(status, success=False, door_angle_rad=0.0), 0.003) == "latch_not_released"
    assert kind(failed, dict(status, success=False, door_angle_rad=0.5), 0.003) == "time_out"
    assert kind(failed, status, 0.003) == "time_out"  # the true door at its target, the sensed one short
    assert kind(mission.MissionResult("handle_not_found", {}), status, None) == "handle_not_found"


def test_one_failure_order_for_both_runners():
    # The stand-in and the batched runner name failures with one rule over the same order: the
    # batched one's flags and the stand-in's truth give the same name for the same situation.
    from door_rl.mission import batched, failures

    assert mission.FAILURES is failures.FAILURES is batched.FAILURES
    assert len(set(failures.FAILURES)) == len(failures.FAILURES)
    row = {"outcome": "open_failed", "violations": {"contact": False}, "success": False,
           "estimate_error_norm_m": 0.003, "latch_released": False, "grasp_let_go_before_unlatch": False,
           "door_reached_target": False}
    status = {"panel_contact": False, "success": False, "door_angle_rad": 0.0}
    failed = mission.MissionResult("open_failed", {})
    for change_row, change_status, name in [({}, {}, "latch_not_released"),
                                            ({"latch_released": True}, {"door_angle_rad": 0.5}, "time_out"),
                                            ({"estimate_error_norm_m": 0.05}, {}, "position_error"),
                                            ({"violations": {"contact": True}}, {"panel_contact": True}, "collision")]:
        err = (row | change_row)["estimate_error_norm_m"]
        assert failures.failure_kind(batched.row_facts(row | change_row)) == name
        assert failures.failure_kind(mission.standin_facts(failed, status | change_status, err)) == name


# --------------------------------------------------------------------------- with OpenGL, in a subprocess
_MISSIONS = textwrap.dedent("""
    import json, math, os, sys, tempfile
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and sys.platform.startswith("linux"):
        os.environ["MUJOCO_GL"] = "egl"
    from pathlib import Path
    import numpy as np
    from door_rl.sim import video
    reason = video.gl_unavailable_reason()
    if reason is not None:
        print("RENDER_UNAVAILABLE: " + reason)
        sys.exit(0)
    from door_rl.mission import sequence as mission  # its functions are wrapped below, in the module that calls them
    from door_rl.deploy import load_policy
    from door_rl.sim.standin import StandInConfig, StandInDriver
    from door_rl.training import export
    root = Path(sys.argv[1])
    policy = load_policy(export.export_policy(root / "trained" / "door_open_ppo", Path(tempfile.mkdtemp()) / "p", onnx=False))
    detector = mission.load_detector(root / "trained" / "handle_detector")
    aligned = {}
    align = mission.align
    def align_and_look(robot, *args, **kwargs):  # the base camera's true yaw against the door right after
        rec = align(robot, *args, **kwargs)
        cid, root_id = robot.model.camera("base_camera").id, robot.model.body("door_root").id
        n_cam = robot.data.xmat[root_id].reshape(3, 3)[:, 0] @ robot.data.cam_xmat[cid].reshape(3, 3)
        aligned["true_yaw_rad"] = float(np.arctan2(n_cam[0], n_cam[2]))  # the door root's +x is its normal
        return rec
    approach = mission.approach
    def approach_and_mark(robot, *args, **kwargs):  # where the approach left frame 0, by the truth
        rec = approach(robot, *args, **kwargs)
        aligned["after_approach"] = mission.true_frame0_in_door(robot).tolist()
        return rec
    mission.approach = approach_and_mark
    mission.align = align_and_look
    out = {}
    # "right" starts 2.4 m from its door, 0.3 m off its axis and turned, and drives in first.
    for name, episode, yaw, config, opener, far in (
            ("left", 0, 0.3, mission.MissionConfig(), "policy", None),
            ("right", 4, -0.3, mission.MissionConfig(), "policy", (2.4, -0.3)),
            ("scripted", 4, 0.2, mission.MissionConfig(), "scripted", None),
            ("out_of_view", 0, 0.3, mission.MissionConfig(look_height_m=0.5), "policy", None),
            ("implausible", 0, 0.3, mission.MissionConfig(handle_height_m=(1.3, 1.6)), "policy", None)):
        place = {} if far is None else {"platform_distance_m": (far[0], far[0]), "lateral_offset_m": (far[1], far[1])}
        driver = StandInDriver(StandInConfig.unperturbed(task="DoorOpen", control_dt_s=policy.control_period_s,
                                                         yaw_error_rad=(yaw, yaw), **place), seed=0)
        driver.reset(episode_seed=episode)
        truth = mission.true_grasp_in_door(driver)
        closed = []
        send = driver.send
        driver.send = lambda c: (closed.append(c.gripper_opening < 0.5), send(c))[1]
        aligned.pop("after_approach", None)
        start = mission.true_frame0_in_door(driver).tolist()
        r = mission.run_mission(driver, policy, detector, config, open_with=opener, approach_first=far is not None)
        est = r.phases.get("locate", {}).get("grasp_in_door_m")
        st = driver.status()
        out[name] = {"outcome": r.outcome, "phases": sorted(r.phases), "right_hinged": st["right_hinged"],
                     "align_yaw_rad": r.phases["align"].get("yaw_error_rad"),
                     "true_yaw_rad": aligned["true_yaw_rad"],
                     "estimate_error_m": None if est is None else float(np.linalg.norm(np.asarray(est) - truth)),
                     "success": st["success"], "panel_contact": st["panel_contact"],
                     "door_angle_rad": st["door_angle_rad"], "handle_angle_rad": st["handle_angle_rad"],
                     "gripper_closed_ever": any(closed), "start_frame0": start,
                     "after_approach_frame0": aligned.get("after_approach"), "truth_grasp": truth.tolist()}
    # Too near to see the handle (1 m away the base camera sees nothing above 0.75 m): it backs away first.
    driver = StandInDriver(StandInConfig.unperturbed(task="DoorOpen", control_dt_s=policy.control_period_s,
                                                     platform_distance_m=(1.0, 1.0), yaw_error_rad=(0.2, 0.2)), seed=0)
    driver.reset(episode_seed=0)
    rec = mission.approach(driver, mission.RobotGeometry.from_model(driver.model), mission.MissionConfig(),
                           policy.control_period_s, np.asarray(driver.read().joint_pos_rad))
    out["backs_away"] = {"ok": rec["ok"], "first_points": rec["looks"][0]["points"],
                         "farthest_m": max(l["distance_m"] for l in rec["looks"]),
                         "after": mission.true_frame0_in_door(driver).tolist(),
                         "truth_grasp": mission.true_grasp_in_door(driver).tolist()}
    print("RESULT: " + json.dumps(out))
""")


@pytest.fixture(scope="module")
def missions():
    proc = subprocess.run([sys.executable, "-c", _MISSIONS, str(ROOT)], cwd=ROOT, env=dict(os.environ),
                          capture_output=True, text=True, timeout=600)
    lines = proc.stdout.splitlines()
    for line in lines:
        if line.startswith("RENDER_UNAVAILABLE: "):
            pytest.skip(f"no OpenGL context here, the mission's cameras not tested: {line.split(': ', 1)[1]}")
    assert proc.returncode == 0, f"mission subprocess failed (rc {proc.returncode}):\n{proc.stderr[-4000:]}"
    return json.loads(next(line for line in lines if line.startswith("RESULT: ")).split(": ", 1)[1])


@pytest.mark.parametrize("door", ["left", "right"])
def test_alignment_ends_within_tolerance_of_the_true_yaw(missions, door):
    r = missions[door]
    assert abs(r["align_yaw_rad"]) <= mission.MissionConfig().align_tolerance_rad + 1e-9
    assert abs(r["true_yaw_rad"]) < math.radians(1.0)


def test_the_approach_drives_from_afar_to_the_working_area_in_front_of_the_handle(missions):
    r = missions["right"]  # from 2.4 m, 0.3 m off the handle's axis, turned 0.3 rad
    x0, y0, h0 = r["start_frame0"]
    assert x0 > 2.3 and abs(y0 - r["truth_grasp"][1]) > 0.25 and abs(abs(h0) - math.pi) > 0.25
    x, y, h = r["after_approach_frame0"]
    goal = mission.MissionConfig().approach_standoff_m
    assert abs(x - goal) < 0.03  # the waist's distance from the door plane [m]
    assert abs(y - r["truth_grasp"][1]) < 0.03  # straight in front of the grasp point
    assert abs(abs(h) - math.pi) < math.radians(3.0)  # facing the door
    assert "approach" in r["phases"]


def test_too_near_to_see_the_handle_the_approach_backs_away_until_it_does(missions):
    r = missions["backs_away"]
    assert r["first_points"] < mission.MissionConfig().approach_min_points and r["farthest_m"] > 1.1
    assert r["ok"] and abs(r["after"][0] - mission.MissionConfig().approach_standoff_m) < 0.03
    assert abs(r["after"][1] - r["truth_grasp"][1]) < 0.05


@pytest.mark.parametrize("door", ["left", "right"])
def test_the_handle_is_located_within_a_centimetre(missions, door):
    assert missions[door]["estimate_error_m"] < 0.01


@pytest.mark.parametrize("door", ["left", "right", "scripted"])
def test_the_whole_sequence_opens_the_door_without_touching_the_panel(missions, door):
    r = missions[door]  # "scripted": the §2.4 trajectory on the estimate, a right-hinged door
    assert r["right_hinged"] == (door != "left")
    assert r["outcome"] == "opened" and r["success"]
    assert r["door_angle_rad"] >= math.radians(60.0) and not r["panel_contact"]


@pytest.mark.parametrize("case, outcome", [("out_of_view", "handle_not_found"), ("implausible", "implausible_detection")])
def test_a_handle_not_seen_or_not_plausible_is_not_grasped(missions, case, outcome):
    r = missions[case]
    assert r["outcome"] == outcome
    assert "open" not in r["phases"] and not r["gripper_closed_ever"]
    assert abs(r["handle_angle_rad"]) < 0.02 and abs(r["door_angle_rad"]) < 0.02 and not r["panel_contact"]
