"""Videos of rollouts (door_rl.sim.video, door_rl.training.video_eval).

Without OpenGL: the render model keeps the physics model's layout and places an MJX world's door
where the env does; the adapters, the playback timing, the caption and the GIF writer.

With OpenGL, in a fresh subprocess: a short scripted-expert rollout and a short stand-in rollout
rendered to GIF at 640x480 (frame size and count, not mostly black, the labels change pixels, the
camera stays put), and `record_eval_videos` on trained/door_reach_ppo writes a video. A
subprocess, because MuJoCo aborts a process that makes an OpenGL context after one attempt has
failed in it (another test file in the same pytest worker may have tried GLFW without a display),
and because MuJoCo picks its backend when first imported (the subprocess sets MUJOCO_GL=egl on a
headless Linux machine, as the command line does). Where no context can be made, those tests are
skipped with the renderer's reason.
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

from door_rl.robot import assets
from door_rl.robot.door import DoorParams
from door_rl.sim import video

ROOT = Path(__file__).resolve().parent.parent
W, H = 640, 480


def _snapshot(mobile: bool, params: DoorParams = DoorParams(), q=None) -> video.Snapshot:
    m = assets.build_model(mobile)
    d = mujoco.MjData(m)
    return video.Snapshot(qpos=d.qpos.copy() if q is None else q, mocap_pos=np.array([0.8, 0.5, 0.0]),
                          mocap_quat=np.array([math.cos(1.5), 0.0, 0.0, math.sin(1.5)]), door_params=params)


# --------------------------------------------------------------------------- no OpenGL needed
@pytest.mark.parametrize("mobile", [False, True])
def test_render_model_has_the_physics_models_joints_and_bodies_and_only_inert_decorations(mobile):
    physics = assets.build_model(mobile)
    params = DoorParams(hinge_side="right", handle_height_m=1.1, door_width_m=0.95)
    rng = np.random.default_rng(0)
    q = physics.qpos0 + 0.2 * rng.standard_normal(physics.nq)
    snap = _snapshot(mobile, params, q)
    scene = video.RenderScene([snap], mobile, W, H)
    m = scene.model
    for kind, n in ((mujoco.mjtObj.mjOBJ_JOINT, "njnt"), (mujoco.mjtObj.mjOBJ_BODY, "nbody"),
                    (mujoco.mjtObj.mjOBJ_ACTUATOR, "nu")):
        assert getattr(m, n) == getattr(physics, n)
        assert [mujoco.mj_id2name(m, kind, i) for i in range(getattr(m, n))] == \
               [mujoco.mj_id2name(physics, kind, i) for i in range(getattr(physics, n))]
    assert (m.nq, m.nv, m.nmocap) == (physics.nq, physics.nv, physics.nmocap)
    np.testing.assert_array_equal(m.jnt_qposadr, physics.jnt_qposadr)
    extra = [i for i in range(m.ngeom) if m.geom(i).name.startswith("video_")]
    assert extra and all(m.geom_bodyid[i] == 0 and m.geom_contype[i] == 0 and m.geom_conaffinity[i] == 0 for i in extra)
    assert m.ngeom == physics.ngeom + len(extra)
    assert m.vis.global_.offwidth >= W and m.vis.global_.offheight >= H
    # The same state in the physics model (the door applied, the mocap placed): every geom where it is there.
    from door_rl.robot import door

    door.apply_door_params(physics, door.DoorLayout.from_model(physics), params)
    d = mujoco.MjData(physics)
    d.qpos[:] = q
    d.mocap_pos[0], d.mocap_quat[0] = snap.mocap_pos, snap.mocap_quat
    mujoco.mj_kinematics(physics, d)
    scene.set_state(snap)
    for g in range(physics.ngeom):
        np.testing.assert_allclose(scene.data.geom_xpos[m.geom(physics.geom(g).name).id], d.geom_xpos[g], atol=1e-9)
    # The camera is fitted to the scene: the door and the robot in front of it.
    assert 1.5 <= scene.camera.distance <= 8.0 and -60 < scene.camera.elevation < -20


def test_an_mjx_worlds_door_is_rendered_where_the_env_put_it():
    import jax

    from door_rl import envs

    env = envs.make("DoorReach", max_worlds=2)
    states = jax.device_get(jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 2)))
    data = states.pipeline_state
    hinges = []
    for w in range(2):
        params = {k: v[w] for k, v in states.info["door_params"].items()}
        hinges.append(float(params["right_hinged"]))
        r = video.rollout_from_mjx_states(data.qpos[w][None], params, data.mocap_pos[w, env.door_mocap],
                                          data.mocap_quat[w, env.door_mocap], dt_s=env.dt)
        assert not r.mobile_base
        scene = video.RenderScene(r.frames, r.mobile_base, W, H)
        m = scene.model
        for g in range(env.mj_model.ngeom):  # every geom of robot and door, world frame (float32 in MJX)
            got = scene.data.geom_xpos[m.geom(env.mj_model.geom(g).name).id]
            np.testing.assert_allclose(got, data.geom_xpos[w, g], atol=2e-5, err_msg=env.mj_model.geom(g).name)
        np.testing.assert_allclose(scene.data.site_xpos[scene.ids.handle_grasp_site], states.info["desired_goal"][w],
                                   atol=2e-5)
    assert len(set(hinges)) == 2, "key 3 was picked for one door of each hinge side"


def test_playback_is_real_time_at_most_25_fps_and_slows_short_rollouts():
    snap = _snapshot(False)
    r = lambda n, dt: video.Rollout([snap] * n, False, dt)
    assert video.playback(r(200, 0.02)) == (2, 25.0, 1.0)  # 50 Hz control: every 2nd frame
    assert video.playback(r(100, 0.1)) == (1, 10.0, 1.0)  # the expert's 10 Hz snapshots as they are
    k, fps, speed = video.playback(r(15, 0.02))  # 0.3 s: slowed to last 2 s
    assert k == 1 and speed < 1.0 and math.isclose(15 / fps, 2.0, rel_tol=1e-6)
    assert video.playback(r(15, 0.02), fps=10.0) == (1, 10.0, 0.2)
    with pytest.raises(ValueError, match="positive"):
        video.Rollout([snap], False, 0.0)


def test_adapters_label_their_frames(scene):
    from door_rl.sim import run_scripted_opening

    summary = run_scripted_opening(scene, DoorParams(), render_fn=video.scene_snapshot, render_every=25)
    r = video.rollout_from_scene_frames(summary.frames)
    assert r.mobile_base and len(r) == len(summary.frames) and math.isclose(r.frame_dt_s, 0.5, rel_tol=1e-6)
    phases = [f.phase for f in r.frames]
    assert phases[0] == "reach" and phases[-1] == "hold" and "swing" in phases
    assert r.frames[-1].text[-1].endswith("yes") and r.frames[0].text[-1].endswith("no")

    from door_rl.deploy.robot import RobotCommand
    from door_rl.sim.standin import StandInConfig, StandInDriver

    driver = StandInDriver(StandInConfig.unperturbed(task="DoorReach"), seed=0)
    rec = video.StandInRecorder(driver, every=2)
    q0 = rec.read().joint_pos_rad
    for _ in range(6):
        rec.send(RobotCommand(q0, 1.0))
    rec.hold()
    r = video.rollout_from_standin(rec)
    assert len(r) == 1 + 7 // 2 and not r.mobile_base and math.isclose(r.frame_dt_s, 0.04)
    assert [f.text[0] for f in r.frames] == ["step 0", "step 2", "step 4", "step 6"]
    assert r.title == ("stand-in DoorReach",) and all(f.phase in video.STATE_PHASES for f in r.frames)
    driver.reset(episode_seed=5)  # a new episode starts a new list at its first read
    rec.read()
    assert len(rec.episodes) == 2 and len(video.rollout_from_standin(rec)) == 1
    assert len(video.rollout_from_standin(driver)) == 1
    with pytest.raises(ValueError, match="2 episode"):
        video.rollout_from_standin(rec, episode=2)
    with pytest.raises(ValueError, match="right_hinged"):
        video.rollout_from_mjx_states(np.zeros((2, 10)), {"handle_height_m": 1.0}, np.zeros(3), np.eye(4)[0], 0.02)
    with pytest.raises(ValueError, match=r"has 10 \(base welded\) or 13"):
        video.rollout_from_mjx_states(np.zeros((2, 11)), {}, np.zeros(3), np.eye(4)[0], 0.02)


def test_caption_and_title_are_drawn_outside_the_picture_mostly():
    picture = np.full((H - video.caption_height(H), W, 3), 128, np.uint8)
    bare = video.compose_frame(picture, H)
    labelled = video.compose_frame(picture, H, ["DoorReach / ppo"], ["phase: reach", "door angle: 0.0 deg", "step 3"])
    assert bare.shape == labelled.shape == (H, W, 3)
    ph = picture.shape[0]
    assert np.any(labelled[ph:] != bare[ph:]) and np.any(labelled[:40, :200] != bare[:40, :200])
    np.testing.assert_array_equal(labelled[60:ph], bare[60:ph])  # the picture below the title is untouched
    np.testing.assert_array_equal(bare[:ph], picture)


def test_gif_writer_keeps_every_frame_and_holds_the_last(tmp_path):
    from PIL import Image

    frames = [np.full((48, 64, 3), 40 * k, np.uint8) for k in range(5)]
    assert video.write_gif(iter(frames), tmp_path / "x.gif", fps=20.0, hold_frames=10, palette_frames=frames) == 5
    with Image.open(tmp_path / "x.gif") as im:
        assert (im.n_frames, im.size) == (5, (64, 48))
        for k in range(5):  # one palette holds every frame's colours
            im.seek(k)
            np.testing.assert_allclose(np.asarray(im.convert("RGB"), float), frames[k], atol=2)
        assert im.info["duration"] == 50 * 11


# --------------------------------------------------------------------------- with OpenGL, in a subprocess
_RENDER = textwrap.dedent("""
    import json, os, sys, time
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and sys.platform.startswith("linux"):
        os.environ["MUJOCO_GL"] = "egl"  # as door_rl.cli does, before MuJoCo is imported
    from pathlib import Path
    import numpy as np
    from door_rl.sim import video
    out = Path(sys.argv[1])
    reason = video.gl_unavailable_reason()
    if reason is not None:
        print("RENDER_UNAVAILABLE: " + reason)
        sys.exit(0)
    from door_rl.deploy.robot import RobotCommand
    from door_rl.robot.door import DoorParams
    from door_rl.sim import DoorScene, Placement, run_scripted_opening
    from door_rl.sim.standin import StandInConfig, StandInDriver
    from door_rl.training.video_eval import record_eval_videos
    result = {}
    # The scripted expert: a whole episode, 12 of its snapshots (reach to the door opened).
    s = run_scripted_opening(DoorScene(), DoorParams(hinge_side="right"), Placement(0.6, 0.05, 0.1),
                             render_fn=video.scene_snapshot, render_every=40)
    scripted = video.rollout_from_scene_frames(s.frames[:12])
    # The stand-in: 16 periods of a slow joint move.
    driver = StandInDriver(StandInConfig.unperturbed(task="DoorReach"), seed=0)
    rec = video.StandInRecorder(driver)
    q0 = rec.read().joint_pos_rad
    for k in range(16):
        rec.send(RobotCommand(q0 + (k + 1) / 16 * np.array([0.5, 0.3, -0.3, 0.0, 0.3, 0.0]), 1.0))
    standin = video.rollout_from_standin(rec)
    for name, r in (("scripted", scripted), ("standin", standin)):
        t = time.perf_counter()
        path = video.render_rollout(r, out / f"{name}.mp4", fps=10.0, format="gif", hold_last_s=0.0)
        result[name] = {"path": str(path), "frames": len(r), "seconds": time.perf_counter() - t}
    with video.VideoRenderer(640, 480) as vr:
        first, last = list(scripted.frames[:1]), list(scripted.frames[-1:])
        vr.scene_for(scripted.frames, scripted.mobile_base)
        np.savez_compressed(out / "frames.npz",
            labelled=vr.render_snapshot(scripted.frames[5], True, rollout=scripted),
            bare=vr.render_snapshot(scripted.frames[5], True, labels=False),
            first=vr.render_snapshot(scripted.frames[0], True, labels=False),
            last=vr.render_snapshot(scripted.frames[-1], True, labels=False),
            picture_height=vr.picture_height)
    # The base camera's depth image of a DoorOpen door 0.6 m away, turned by 0.15 rad, and the
    # door's plane fitted from it, beside the true plane (the door root's x = 0 plane: panel and
    # walls are flush with it, its +x the door's outward normal).
    from door_rl.perception.camera import CameraIntrinsics
    from door_rl.perception.door_plane import fit_door_plane
    drv = StandInDriver(StandInConfig.unperturbed(task="DoorOpen", platform_distance_m=(0.6, 0.6),
                                                  yaw_error_rad=(0.15, 0.15)), seed=0)
    depth = drv.render(160, 120, camera="base_camera", depth=True)
    plane = fit_door_plane(CameraIntrinsics.from_model(drv.model, "base_camera", 160, 120), depth)
    cid, root = drv.model.camera("base_camera").id, drv.model.body("door_root").id
    cam_pos, cam_mat = drv.data.cam_xpos[cid], drv.data.cam_xmat[cid].reshape(3, 3)
    n_world = drv.data.xmat[root].reshape(3, 3)[:, 0]
    n_cam = n_world @ cam_mat
    result["depth"] = {"shape": list(depth.shape), "dtype": str(depth.dtype), "zero_share": float((depth == 0).mean()),
                       "fit_yaw_rad": plane.yaw_error_rad, "fit_pitch_rad": plane.pitch_error_rad,
                       "fit_distance_m": plane.distance_m,
                       "true_yaw_rad": float(np.arctan2(n_cam[0], n_cam[2])),
                       "true_distance_m": float(abs(n_world @ (cam_pos - drv.data.xpos[root])))}
    t = time.perf_counter()
    paths = record_eval_videos(str(Path(sys.argv[2]) / "trained" / "door_reach_ppo"), out / "eval", episodes=1,
                               env_overrides={"episode_length": 40}, format="gif", log=None)
    result["eval"] = {"paths": [str(p) for p in paths], "seconds": time.perf_counter() - t}
    print("RESULT: " + json.dumps(result))
""")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("video")
    env = {k: v for k, v in os.environ.items()}
    proc = subprocess.run([sys.executable, "-c", _RENDER, str(out), str(ROOT)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    lines = proc.stdout.splitlines()
    for line in lines:
        if line.startswith("RENDER_UNAVAILABLE: "):
            pytest.skip(f"no OpenGL context here, rendering not tested: {line.split(': ', 1)[1]}")
    assert proc.returncode == 0, f"render subprocess failed (rc {proc.returncode}):\n{proc.stderr[-4000:]}"
    result = json.loads(next(line for line in lines if line.startswith("RESULT: ")).split(": ", 1)[1])
    result["npz"] = dict(np.load(out / "frames.npz"))
    return result


def _gif_frames(path) -> list[np.ndarray]:
    from PIL import Image, ImageSequence

    with Image.open(path) as im:
        return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]


@pytest.mark.parametrize("name", ["scripted", "standin"])
def test_rollouts_render_to_gifs_of_readable_frames(rendered, name):
    r = rendered[name]
    assert r["path"].endswith(".gif")  # the GIF path forced, an .mp4 name notwithstanding
    frames = _gif_frames(r["path"])
    assert len(frames) == r["frames"]
    for f in frames:
        assert f.shape == (H, W, 3)
        assert f.mean() > 80, "a mostly dark frame"
        assert (f.max(axis=-1) < 30).mean() < 0.25, "a mostly black frame"
    assert not np.array_equal(frames[0], frames[-1])


def test_labels_are_written_on_the_frame(rendered):
    f = rendered["npz"]
    ph = int(f["picture_height"])
    assert f["labelled"].shape == f["bare"].shape == (H, W, 3)
    changed = np.any(f["labelled"] != f["bare"], axis=-1)
    assert changed[ph:].mean() > 0.02, "no caption under the picture"
    assert changed[:ph // 8, : W // 4].mean() > 0.02, "no title at the picture's top left"
    assert not changed[ph // 4: ph].any(), "labels drawn over the picture's body"


def test_the_camera_stays_put_while_the_robot_moves_and_the_door_opens(rendered):
    f = rendered["npz"]
    ph = int(f["picture_height"])
    first, last = f["first"][:ph].astype(int), f["last"][:ph].astype(int)
    assert np.abs(first - last).max(axis=-1).mean() > 0.005, "the scene did not change"
    for rows, cols in ((slice(0, 32), slice(0, 32)), (slice(0, 32), slice(W - 32, W)),
                       (slice(ph - 32, ph), slice(0, 32)), (slice(ph - 32, ph), slice(W - 32, W))):
        assert np.abs(first[rows, cols] - last[rows, cols]).max() <= 2, "the background moved"


def test_record_eval_videos_writes_a_video_of_the_kept_reach_policy(rendered):
    paths = rendered["eval"]["paths"]
    assert len(paths) == 1 and Path(paths[0]).name == "episode_000.gif"
    frames = _gif_frames(paths[0])
    assert len(frames) >= 2 and frames[0].shape == (H, W, 3) and frames[0].mean() > 80


def test_the_doors_plane_is_found_in_the_stand_ins_depth_image(rendered):
    # The alignment phase's measurement on the renderer's own depth image (not the simulator's
    # state): the camera's yaw to the door and its distance, against the scene's true plane.
    r = rendered["depth"]
    assert r["shape"] == [120, 160] and r["dtype"] == "float32"
    assert abs(r["true_yaw_rad"]) > 0.1  # the platform stands turned to the door
    assert r["fit_yaw_rad"] == pytest.approx(r["true_yaw_rad"], abs=0.01)
    assert abs(r["fit_pitch_rad"]) < 0.02
    assert r["fit_distance_m"] == pytest.approx(r["true_distance_m"], abs=0.01)


def test_the_gif_fallback_is_said_once_per_process_and_once_per_line(tmp_path, monkeypatch):
    # Without imageio a command writing several videos said the fallback twice per video: a
    # warning and its own log line with the same text.
    import warnings

    from door_rl.robot.door import DoorParams

    class Frames:  # stands in for the OpenGL renderer: the writer needs only its frames
        width = height = 16

        def frames(self, rollout, every=1, labels=True):
            return (np.full((16, 16, 3), 9 * k, np.uint8) for k in range(0, len(rollout), every))

        def sample_frames(self, rollout, picks, labels=True):
            return [np.full((16, 16, 3), 9 * k, np.uint8) for k in picks]

    snap = video.Snapshot(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), DoorParams())
    rollout = video.Rollout([snap] * 4, mobile_base=False, frame_dt_s=0.5)
    # render_rollout looks both up in its own module (door_rl.sim.video.writers), where the
    # once-per-process flag lives; patching the package's re-exported names would not reach it.
    from door_rl.sim.video import writers

    monkeypatch.setattr(writers, "mp4_available", lambda: False)
    monkeypatch.setattr(writers, "_gif_fallback_said", False)
    lines = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        paths = [video.render_rollout(rollout, tmp_path / f"v{k}.mp4", renderer=Frames(), log=lines.append)
                 for k in range(3)]
    assert [Path(p).suffix for p in paths] == [".gif"] * 3 and all(Path(p).is_file() for p in paths)
    said = [line for line in lines if "imageio" in line]
    assert len(said) == 1 and not caught  # the log said it once; no warning beside it
    monkeypatch.setattr(writers, "_gif_fallback_said", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for k in range(2):
            video.render_rollout(rollout, tmp_path / f"w{k}.mp4", renderer=Frames())
    assert len([w for w in caught if "imageio" in str(w.message)]) == 1  # without a log: one warning
