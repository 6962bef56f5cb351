"""The stand-in robot (door_rl.sim.standin) and the replay driver (door_rl.deploy.replay).

The runner's observation of a stand-in state equals the training env's formula on the stand-in's
MuJoCo data; the stand-in is deterministic and its perturbations do what the config says; the
kept DoorReach and DoorOpen policies, run by a minimal numpy loop (what the runner does), succeed
on it; a runner log played back gives the logged states and records the commands.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math

import numpy as np
import pytest

from door_rl.deploy.observation import ActionDecoder, ObservationBuilder, normalize_joint_angles
from door_rl.deploy.policy_file import load_policy
from door_rl.deploy.replay import (ReplayDriver, ReplayLogError, command_from_json, command_to_json, state_from_json,
                                   state_to_json)
from door_rl.deploy.robot import RobotCommand, RobotDriver
from door_rl.robot import door
from door_rl.sim.standin import (ARM_PROBES, PERCEPTION_MEDIAN_3D_ERROR_M, StandInConfig, StandInDriver,
                                 StandInRenderError, StandInStopped, perturbations_off)

POLICIES = {"DoorReach": "trained/door_reach_ppo", "DoorOpen": "trained/door_open_ppo_world_frame"}


@pytest.fixture(scope="module")
def policies(tmp_path_factory):
    """The kept policies exported (no ONNX) and loaded: {task: ExportedPolicy}."""
    from pathlib import Path

    from door_rl.training import export

    root = Path(__file__).resolve().parent.parent
    out = {}
    for task, run in POLICIES.items():
        d = export.export_policy(root / run, tmp_path_factory.mktemp(task), onnx=False)
        out[task] = load_policy(d)
    return out


def _raw_spec(spec: dict) -> dict:
    """The spec with the mirror frame off (the world-frame observation, as the env's `_observe`)."""
    s = copy.deepcopy(spec)
    s["env"]["observe_as_right_hinged"] = False
    return s


# --------------------------------------------------------------------------- the env's formula in numpy
def _planar_from_world(v, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], *v[2:]])


def env_observation_numpy(drv: StandInDriver, layout: list[dict]) -> np.ndarray:
    """DoorEnv._common_obs (and DoorOpen._observe's extra entries) in numpy on the stand-in's MjData."""
    m, d, ids = drv.model, drv.data, drv.ids
    from door_rl.robot.kinematics import ARM_DH

    q_lo, q_hi = np.asarray(ARM_DH.q_min_rad), np.asarray(ARM_DH.q_max_rad)
    achieved, desired = d.site_xpos[ids.grasp_site], d.site_xpos[ids.handle_grasp_site]
    f0_pos = d.site_xpos[ids.frame0_site]
    f0_rot = d.site_xmat[ids.frame0_site].reshape(3, 3)
    ee_rot = f0_rot.T @ d.site_xmat[ids.grasp_site].reshape(3, 3)
    root_pos, rq = d.mocap_pos[ids.door_mocap], d.mocap_quat[ids.door_mocap]
    root_yaw = 2.0 * math.atan2(rq[3], rq[0])
    base_xy = _planar_from_world(f0_pos[:2] - root_pos[:2], root_yaw)
    base_yaw = math.atan2(f0_rot[1, 0], f0_rot[0, 0]) - root_yaw
    body = int(m.site_bodyid[ids.grasp_site])  # env's site_linear_velocity: from cvel about the subtree com
    cvel = d.cvel[body]
    offset = d.site_xpos[ids.grasp_site] - d.subtree_com[int(m.body_rootid[body])]
    ee_vel = f0_rot.T @ (cvel[3:] + np.cross(cvel[:3], offset))
    right = drv.episode.door_params.hinge_side == "right"
    parts = {
        "base_pose_in_door": np.array([base_xy[0], base_xy[1], math.sin(base_yaw), math.cos(base_yaw)]),
        "hinge_sign": np.array([-1.0 if right else 1.0]),
        "gripper_to_target": f0_rot.T @ (desired - achieved),
        "joint_pos_normalized": normalize_joint_angles(d.qpos[ids.arm_qpos], q_lo, q_hi),
        "joint_vel": d.qvel[ids.arm_dof],
        "gripper_opening": np.array([d.qpos[ids.finger_qpos[0]] / drv.finger_travel_m]),
        "ee_pos": f0_rot.T @ (achieved - f0_pos),
        "ee_rot6": ee_rot[:, :2].T.reshape(-1),
        "ee_linvel": ee_vel,
    }
    if ids.mobile_base:
        parts["handle_angle"] = np.array([d.qpos[ids.handle_qpos]])
        parts["door_angle"] = np.array([d.qpos[ids.door_qpos]])
        parts["handle_door_vel"] = np.array([d.qvel[ids.handle_dof], d.qvel[ids.door_dof]])
        parts["base_vel"] = _planar_from_world(d.qvel[ids.base_dof], d.qpos[ids.base_qpos[2]])
    return np.concatenate([np.reshape(parts[e["name"]], (e["size"],)) for e in layout])


def _random_commands(drv: StandInDriver, decoder: ActionDecoder, rng, n: int, prev):
    for _ in range(n):
        a = rng.uniform(-1.0, 1.0, size=decoder.size)
        target, opening, base = decoder.decode(a, prev, right_hinged=False)
        drv.send(RobotCommand(target, opening, base))
        prev = target
    return prev


@pytest.mark.parametrize("task", ["DoorReach", "DoorOpen"])
def test_runner_observation_equals_the_envs_formula(policies, task):
    spec = policies[task].spec
    raw = ObservationBuilder(_raw_spec(spec))
    mirrored = ObservationBuilder(spec)
    decoder = ActionDecoder(_raw_spec(spec))
    drv = StandInDriver(StandInConfig(task=task).perturbations_off(), seed=7)
    rng = np.random.default_rng(0)
    sides = set()
    for episode in range(4):
        state = drv.reset(episode_seed=episode)
        sides.add(state.right_hinged)
        prev = np.asarray(state.joint_pos_rad)
        for n in (0, 5, 10):
            prev = _random_commands(drv, decoder, rng, n, prev)
            state = drv.read()
            want = env_observation_numpy(drv, spec["observation"]["layout"])
            got = raw.build(state)
            np.testing.assert_allclose(got, want, atol=1e-4, err_msg=f"{task} episode {episode} after {n} more steps")
            if spec["env"]["observe_as_right_hinged"] and not state.right_hinged:
                assert not np.allclose(mirrored.build(state), got)
    assert sides == {False, True}  # both hinge sides were seen


@pytest.fixture(scope="module")
def envs():
    from door_rl.envs.config import EnvConfig
    from door_rl.envs.tasks import DoorOpen, DoorReach

    return {"DoorReach": DoorReach(EnvConfig(impl="jax")), "DoorOpen": DoorOpen(EnvConfig(impl="jax"))}


@pytest.mark.parametrize("task", ["DoorReach", "DoorOpen"])
def test_numpy_formula_is_the_envs_own(policies, envs, task):
    """The test's numpy formula against the env's `_observe` itself, run on the stand-in's MjData."""
    env, spec = envs[task], policies[task].spec
    drv = StandInDriver(StandInConfig(task=task).perturbations_off(), seed=3)
    assert drv.model.nq == env.mj_model.nq and drv.model.nu == env.mj_model.nu  # the same build_model
    state = drv.reset(episode_seed=1)
    _random_commands(drv, ActionDecoder(_raw_spec(spec)), np.random.default_rng(1), 8, state.joint_pos_rad)
    d, ids = drv.data, drv.ids
    info = {"achieved_goal": d.site_xpos[ids.grasp_site], "desired_goal": d.site_xpos[ids.handle_grasp_site],
            "door_params": {"right_hinged": 1.0 if drv.episode.door_params.hinge_side == "right" else 0.0}}
    want = np.asarray(env._observe(d, info))
    np.testing.assert_allclose(env_observation_numpy(drv, spec["observation"]["layout"]), want, atol=1e-5)


def test_collision_probes_and_build_model_are_the_envs():
    from door_rl.envs import door_env, rewards
    from door_rl.robot import assets

    assert door_env.build_model is assets.build_model
    assert [(n, b, tuple(o)) for n, b, o in ARM_PROBES] == [(n, b, tuple(o)) for n, b, o in rewards.ARM_PROBES]


def test_the_first_panel_contact_names_the_robot_geoms():
    import mujoco

    drv = StandInDriver(StandInConfig(task="DoorOpen").perturbations_off(), seed=3)
    drv.reset(episode_seed=1)
    m, d, ids = drv.model, drv.data, drv.ids
    assert drv._robot_geoms_touching_panel() == () and drv.status()["panel_contact_geoms"] == []
    # Drive the platform into the panel (the chassis's centre under the panel's, sideways).
    chassis, panel = m.geom("base_chassis").id, ids.panel_geom
    d.qpos[ids.base_qpos[:2]] += d.geom_xpos[panel, :2] - d.geom_xpos[chassis, :2]
    mujoco.mj_forward(m, d)
    assert "base_chassis" in drv._robot_geoms_touching_panel()


# --------------------------------------------------------------------------- driver behaviour
def _hold_commands(drv, n, opening=1.0):
    """n commands that keep the arm at its measured start pose (a deterministic sequence)."""
    q = np.asarray(drv.read().joint_pos_rad)
    wiggle = 0.05 * np.sin(np.arange(n)[:, None] * 0.3 + np.arange(6)[None, :])
    return [RobotCommand(q + wiggle[k], opening, np.zeros(3)) for k in range(n)]


def _states_equal(a, b, skip=()) -> bool:
    return all(np.array_equal(np.asarray(getattr(a, f.name)), np.asarray(getattr(b, f.name)))
               for f in dataclasses.fields(a) if f.name not in skip)


def test_driver_is_a_robot_driver_and_deterministic():
    cfg = StandInConfig(task="DoorOpen")
    a, b = StandInDriver(cfg, seed=5), StandInDriver(cfg, seed=5)
    assert isinstance(a, RobotDriver)
    cmds = _hold_commands(a, 15)
    for c in cmds:
        a.send(c)
        b.send(c)
        assert _states_equal(a.read(), b.read())
    assert a.status() == b.status()
    c = StandInDriver(cfg, seed=6)
    assert not np.array_equal(c.read().target_in_frame0_m, StandInDriver(cfg, seed=5).read().target_in_frame0_m)
    # Episodes: reset() counts on, reset(episode_seed=k) replays episode k; the clock runs on.
    t = a.clock()
    a.reset()
    second = a.read()
    assert second.time_s > t  # a fresh report: the runner's watchdog accepts only newer ones
    a.reset(episode_seed=1)
    assert _states_equal(a.read(), second, skip=("time_s",))
    a.reset(episode_seed=0)
    assert _states_equal(a.read(), StandInDriver(cfg, seed=5).read(), skip=("time_s",))


def test_perturbations_off_keeps_the_draws_and_turns_everything_off():
    on = StandInConfig()
    off = on.perturbations_off()
    assert off == perturbations_off() == StandInConfig.unperturbed()
    assert off.observation_latency_steps == 0 and off.target_error_std_m == 0.0
    assert off.door_damping == door.DOOR_RANGES["door_damping"]
    p, u = StandInDriver(on, seed=2), StandInDriver(off, seed=2)
    for k in range(3):
        p.reset(episode_seed=k)
        u.reset(episode_seed=k)
        ep, eu = p.episode, u.episode
        assert ep.door_params.hinge_side == eu.door_params.hinge_side
        assert ep.door_params.handle_height_m == eu.door_params.handle_height_m
        np.testing.assert_array_equal(ep.q_start_rad, eu.q_start_rad)
        assert (ep.placement_distance_m, ep.placement_yaw_rad) == (eu.placement_distance_m, eu.placement_yaw_rad)
        np.testing.assert_array_equal(eu.gain_scale, 1.0)
        np.testing.assert_array_equal(eu.calibration_offset_rad, 0.0)
        assert np.all((ep.gain_scale >= 0.8) & (ep.gain_scale <= 1.2))
        assert np.all((ep.damping_scale >= 0.7) & (ep.damping_scale <= 1.3))
        np.testing.assert_allclose(p.model.dof_damping[p.ids.arm_dof],
                                   u.model.dof_damping[u.ids.arm_dof] * ep.damping_scale)
        np.testing.assert_allclose(p.model.actuator_gainprm[p.ids.arm_act, 0],
                                   u.model.actuator_gainprm[u.ids.arm_act, 0] * ep.gain_scale)
        # At reset the physics agree; the report differs by the calibration offsets and the target error.
        sp, su = p.read(), u.read()
        np.testing.assert_allclose(p.data.qpos, u.data.qpos, atol=0, rtol=0)
        offset_seen = sp.joint_pos_rad - su.joint_pos_rad
        assert np.abs(offset_seen - ep.calibration_offset_rad).max() < 5 * on.joint_pos_noise_std_rad
    # The stand-in's doors reach outside training's ranges.
    dampings = []
    for k in range(40):
        p.reset(episode_seed=k)
        dampings.append(p.episode.door_params.door_damping)
    lo, hi = door.DOOR_RANGES["door_damping"]
    assert min(dampings) < lo or max(dampings) > hi


@pytest.mark.parametrize("latency", [1, 2])
def test_observation_latency_delays_the_report(latency):
    base = StandInConfig.unperturbed(task="DoorReach")
    now = StandInDriver(base, seed=4)
    late = StandInDriver(dataclasses.replace(base, observation_latency_steps=latency), seed=4)
    cmds = _hold_commands(now, 12)
    history = [now.read()]
    for k, c in enumerate(cmds):
        now.send(c)
        late.send(c)
        history.append(now.read())
        np.testing.assert_array_equal(late.read().joint_pos_rad, history[max(0, k + 1 - latency)].joint_pos_rad)
        assert late.read().time_s == pytest.approx((k + 1 - latency) * base.control_dt_s)  # when it was taken
    assert late.clock() == now.clock() == pytest.approx(12 * base.control_dt_s)
    assert late.read().time_s == pytest.approx(late.clock() - latency * base.control_dt_s)
    # Right after a reset the pipe holds the start state, stamped a period apart: every report is fresh.
    late.reset()
    times = [late.read().time_s]
    for c in cmds[:3]:
        late.send(c)
        times.append(late.read().time_s)
    assert np.all(np.diff(times) == pytest.approx(base.control_dt_s))
    assert times[0] == pytest.approx(late.clock() - (latency + 3) * base.control_dt_s)


def test_command_latency_delays_the_servos():
    base = StandInConfig.unperturbed(task="DoorOpen")
    now = StandInDriver(base, seed=4)
    late = StandInDriver(dataclasses.replace(base, command_latency_steps=1), seed=4)
    start = RobotCommand(np.array(now.episode.q_start_rad), 1.0, np.zeros(3))  # what the servos hold at reset
    cmds = _hold_commands(now, 10, opening=0.3)
    cmds = [dataclasses.replace(c, base_velocity=np.array([0.1, 0.0, 0.2])) for c in cmds]
    now.send(start)
    for c in cmds:
        late.send(c)  # applied a period later: `now` got the servos' own targets first
        assert _states_equal(late.read(), now.read())
        now.send(c)


def test_noise_has_the_configured_size():
    off = StandInConfig.unperturbed(task="DoorReach")
    noisy = dataclasses.replace(off, joint_pos_noise_std_rad=0.01, target_noise_std_m=0.005,
                                target_error_std_m=0.02)
    a, b = StandInDriver(off, seed=9), StandInDriver(noisy, seed=9)
    dq, dt = [], []
    for c in _hold_commands(a, 100):
        a.send(c)
        b.send(c)  # noise is in the report only: the physics stay the same
        dq.append(b.read().joint_pos_rad - a.read().joint_pos_rad)
        dt.append(b.read().target_in_frame0_m - a.read().target_in_frame0_m)
    dq, dt = np.array(dq), np.array(dt)
    np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
    assert 0.008 < dq.std() < 0.012 and abs(dq.mean()) < 0.002
    np.testing.assert_allclose(dt.mean(axis=0), b.episode.target_error_m, atol=0.002)  # the episode's bias
    assert 0.004 < (dt - dt.mean(axis=0)).std() < 0.006
    # The default target error is perception's: median 3-D error 7.0 mm (docs/perception.md).
    errors = [np.linalg.norm(StandInDriver(StandInConfig(), seed=s).episode.target_error_m) for s in range(300)]
    assert np.median(errors) == pytest.approx(PERCEPTION_MEDIAN_3D_ERROR_M, rel=0.15)


def test_stop_hold_and_config_errors():
    drv = StandInDriver(StandInConfig.unperturbed(task="DoorOpen"), seed=1)
    q = drv.read().joint_pos_rad
    drv.send(RobotCommand(q, 1.0, np.array([0.3, 0.0, 0.0])))
    t = drv.clock()
    drv.hold()
    assert drv.clock() == pytest.approx(t + 0.02)
    np.testing.assert_array_equal(drv.data.ctrl[drv.ids.base_act], 0.0)
    # sleep() runs whole idle periods only (a runner's ~0 s wait after a send changes nothing).
    before = drv.read()
    drv.sleep(1e-12)
    assert drv.read() is before and drv.clock() == pytest.approx(t + 0.02)
    drv.sleep(0.01)
    drv.sleep(0.01)
    assert drv.read().time_s == pytest.approx(t + 0.04) and drv.clock() == pytest.approx(t + 0.04)
    t = drv.clock()
    drv.stop()
    assert drv.stopped and drv.clock() == t
    with pytest.raises(StandInStopped):
        drv.send(RobotCommand(q, 1.0))
    drv.hold()  # still accepted: the stopped robot keeps its pose
    assert drv.clock() == pytest.approx(t + 0.02)
    drv.reset()
    drv.send(RobotCommand(q, 1.0))
    with pytest.raises(ValueError, match="joint_target_rad"):
        drv.send(RobotCommand(np.full(6, np.nan), 1.0))
    for field, value, pattern in (("task", "DoorPush", "StandInConfig.task"),
                                  ("observation_latency_steps", 4,
                                   r"observation_latency_steps must be an integer in \[0, 3\]"),
                                  ("joint_damping_scale", (1.3, 0.7), "joint_damping_scale must satisfy lo <= hi"),
                                  ("door_damping", (0.0, 80.0), r"door_damping\[1\] must be in \[0, 50\]"),
                                  ("control_dt_s", 0.021, "whole number"),
                                  ("target_noise_std_m", -1.0, "target_noise_std_m")):
        with pytest.raises(ValueError, match=pattern):
            StandInConfig(**{field: value})


def test_render_makes_an_image_or_says_why():
    drv = StandInDriver(StandInConfig.unperturbed(), seed=0)
    try:
        image = drv.render(64, 48)
    except StandInRenderError as err:
        assert "cannot render" in str(err)
        pytest.skip(f"no OpenGL here: {err}")
    assert image.shape == (48, 64, 3) and image.dtype == np.uint8


# --------------------------------------------------------------------------- the kept policies on the stand-in
def run_policy(policy, driver, episodes, log=None):
    """The runner's loop, minimal: observation, deterministic action, decoded command; the previous
    targets start at the measured pose. Returns the successes; `log`, a list, gets runner-format lines."""
    spec = policy.spec
    builder, decoder = ObservationBuilder(spec), ActionDecoder(spec)
    successes = []
    for episode in range(episodes):
        state = driver.reset(episode_seed=episode)
        prev = np.asarray(state.joint_pos_rad, float)
        for _ in range(int(spec["env"]["episode_length"])):
            obs = builder.build(state)
            action = policy.act(obs)
            target, opening, base = decoder.decode(action, prev, state.right_hinged)
            command = RobotCommand(target, opening, base)
            if log is not None:
                log.append({"t": driver.clock(), "state": state_to_json(state), "observation": obs.tolist(),
                            "action": action.tolist(), "command": command_to_json(command), "interventions": [],
                            "latency_s": 0.0})
            driver.send(command)
            prev = target
            state = driver.read()
            if driver.status()["success"]:
                break
        successes.append(driver.status()["success"])
    return successes


def test_kept_door_reach_policy_succeeds_on_the_standin(policies):
    # Measured: 10/10 with perturbations off, 9/10 with the defaults on these seeds (100 episodes:
    # 1.00 off, 0.81 on; the one step of observation delay alone costs 10 points).
    off = run_policy(policies["DoorReach"], StandInDriver(StandInConfig.unperturbed(task="DoorReach"), seed=0), 10)
    assert sum(off) >= 9, off
    on = run_policy(policies["DoorReach"], StandInDriver(StandInConfig(task="DoorReach"), seed=0), 10)
    assert sum(on) >= 6, on


def test_kept_door_open_policy_succeeds_on_the_standin(policies):
    # Measured: 20/20 off; 95/100 with the defaults on.
    ok = run_policy(policies["DoorOpen"], StandInDriver(StandInConfig.unperturbed(task="DoorOpen"), seed=0), 4)
    assert sum(ok) >= 3, ok


# --------------------------------------------------------------------------- replay
def test_state_and_command_json_round_trip():
    drv = StandInDriver(StandInConfig(task="DoorOpen"), seed=0)
    drv.send(RobotCommand(drv.read().joint_pos_rad, 0.5, np.array([0.1, 0.0, 0.0])))
    s = drv.read()
    back = state_from_json(json.loads(json.dumps(state_to_json(s))))
    assert _states_equal(back, s)
    c = RobotCommand(np.arange(6) * 0.1, 0.25, np.array([0.1, -0.2, 0.3]))
    c2 = command_from_json(json.loads(json.dumps(command_to_json(c))))
    np.testing.assert_array_equal(c2.joint_target_rad, c.joint_target_rad)
    assert c2.gripper_opening == 0.25
    with pytest.raises(ValueError, match="unknown fields"):
        state_from_json({**state_to_json(s), "colour": 1})
    with pytest.raises(ValueError, match="joint_pos_rad must have 6"):
        state_from_json({**state_to_json(s), "joint_pos_rad": [0.0]})


@pytest.mark.parametrize("style", ["header_key", "kind"])
def test_replay_driver_returns_the_logged_states_and_records_commands(policies, tmp_path, style):
    """A log as the runner writes it ("kind" lines, door_rl.deploy.runner) or in the plain form."""
    policy = policies["DoorReach"]
    lines = []
    run_policy(policy, StandInDriver(StandInConfig(task="DoorReach"), seed=0), 1, log=lines)
    path = tmp_path / "run.jsonl"
    with path.open("w") as f:
        if style == "kind":
            f.write(json.dumps({"kind": "header", "policy": "door_reach_ppo"}) + "\n")
            for k, line in enumerate(lines):
                line = {"kind": "step", "step": k, "time_s": line["t"],
                        **{key: v for key, v in line.items() if key != "t"}, "verdict": "proceed"}
                f.write(json.dumps(line) + "\n")
            f.write(json.dumps({"kind": "end", "steps": len(lines)}) + "\n")
        else:
            f.write(json.dumps({"header": {"policy": "door_reach_ppo"}}) + "\n")
            for line in lines:
                f.write(json.dumps(line) + "\n")
            f.write(json.dumps({"summary": {"steps": len(lines)}}) + "\n")
    replay = ReplayDriver(path)
    assert replay.header["policy"] == "door_reach_ppo" and len(replay) == len(lines)
    assert len(replay.extra_lines) == 1
    # The same loop on the replay: the same states in order, so the same commands.
    builder, decoder = ObservationBuilder(policy.spec), ActionDecoder(policy.spec)
    state = replay.read()
    prev = np.asarray(state.joint_pos_rad)
    seen = 0
    while state is not None:
        assert state_to_json(state) == lines[seen]["state"]
        assert replay.clock() == lines[seen]["t"]
        target, opening, base = decoder.decode(policy.act(builder.build(state)), prev, state.right_hinged)
        replay.send(RobotCommand(target, opening, base))
        prev = target
        seen += 1
        state = replay.read()
    assert seen == len(lines) and replay.exhausted and replay.reads_past_end == 1
    assert replay.clock() == pytest.approx(lines[-1]["t"] + 0.02)  # runs on past the end: a watchdog fires
    assert replay.mismatches() == []
    replay.hold()
    replay.stop()
    assert replay.sent[-1] == (len(lines) - 1, "hold", None) and replay.stops == [len(lines) - 1]
    # A different command at a step, or none where the log has one, is a mismatch there.
    other = ReplayDriver(path)
    other.read()
    other.send(RobotCommand(np.zeros(6), 0.0))
    other.read()
    other.hold()
    assert other.mismatches() == [0, 1]


def test_replay_log_errors_name_the_line(tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"header": {}}\n{"t": 0, "state": {"time_s": 0}}\n')
    with pytest.raises(ReplayLogError, match="line 2: logged state misses"):
        ReplayDriver(bad)
    bad.write_text('{"t": 0}\n')
    with pytest.raises(ReplayLogError, match="line 1: the first line must be the header"):
        ReplayDriver(bad)
    with pytest.raises(ReplayLogError, match="no such file"):
        ReplayDriver(tmp_path / "missing.jsonl")


def test_the_reach_success_rule_is_the_envs_and_follows_the_policy(monkeypatch):
    import types

    from door_rl.envs.config import REACH_SUCCESS_RULES
    from door_rl.sim import standin, standin_eval

    assert standin.REACH_SUCCESS_RULES == REACH_SUCCESS_RULES
    for rule, fingers_closed, expected in (("grasp", False, False), ("grasp", True, True),
                                           ("position", False, True), ("position", True, True)):
        drv = StandInDriver(StandInConfig.unperturbed(task="DoorReach", reach_success=rule), seed=0)
        monkeypatch.setattr(drv, "_distance", lambda: 0.01)  # within success_distance_m (0.02)
        monkeypatch.setattr(drv, "_fingers_closed", lambda closed=fingers_closed: closed)
        assert drv.success_now() is expected, (rule, fingers_closed)
        monkeypatch.setattr(drv, "_distance", lambda: 0.05)
        assert not drv.success_now()
    with pytest.raises(ValueError, match=r"StandInConfig.reach_success must be one of \('grasp', 'position'\)"):
        StandInConfig(reach_success="touch")
    # An exported DoorReach policy's rule reaches the stand-in; exports from before the field: "grasp".
    def policy(fields):
        return types.SimpleNamespace(spec={"env": {"name": "DoorReach", "all_fields": fields}}, control_period_s=0.02)

    assert standin_eval.standin_config(policy({"reach_success": "position"}), False).reach_success == "position"
    assert standin_eval.standin_config(policy({}), False).reach_success == "grasp"
