"""DoorOpen's strict success (no contact, door and grasp speeds within limits; the scripted expert under it: tests/test_physics_fidelity.py), its reward terms
(door_overspeed, grasp_overspeed, action_rate, base_overaccel, ungrasped_turn, off_axis_turn), the evaluation's added metrics, and old runs
keeping the door-angle rule."""

import json
import math
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl import cli, envs
from door_rl.envs import rewards
from door_rl.envs.config import EnvConfig, RewardScales
from door_rl.io import checkpoint
from door_rl.training import loop, run_dir
from door_rl.training.evaluate import summarize

NUM_WORLDS = 8
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def env():
    return envs.make("DoorOpen", impl="warp", terminate_on_success=False, max_worlds=NUM_WORLDS)


@pytest.fixture(scope="module")
def world(env):
    """One world's reset state (eager, no batch)."""
    return jax.jit(env.reset)(jax.random.PRNGKey(3))


def _opened(env, data, door_vel=0.0):
    """`data` with the door at 70 deg (past the 60 deg target), turning at `door_vel` rad/s."""
    return data.replace(qpos=data.qpos.at[env.door_qpos].set(math.radians(70.0)),
                        qvel=data.qvel.at[env.door_dof].set(door_vel))


def _success(env, data, info):
    return float(env._reward_terms(data, info, jnp.zeros(env.action_size), info["q_target"])["success"])


def test_defaults_and_config_checks():
    assert EnvConfig().success_rule == "strict"
    assert EnvConfig().success_max_door_vel_rad_s == 1.0 and EnvConfig().success_max_grasp_speed_m_s == 1.0
    with pytest.raises(ValueError, match="success_rule"):
        EnvConfig(success_rule="door")
    with pytest.raises(ValueError, match="success_max_door_vel_rad_s"):
        EnvConfig(success_max_door_vel_rad_s=-1.0)
    s = RewardScales()
    penalties = ("door_overspeed", "grasp_overspeed", "action_rate", "base_overaccel", "ungrasped_turn",
                 "off_axis_turn")
    assert penalties == rewards.EXTRA_PENALTIES and all(float(getattr(s, k)) == 0.0 for k in penalties)
    # The limits the base_overaccel term measures against are the runner's.
    from door_rl.deploy.safety import SafetyConfig

    assert tuple(EnvConfig().base_accel_limit) == tuple(SafetyConfig().base_accel_limit)
    with pytest.raises(ValueError, match=r"base_accel_limit\[2\] must be in \[0.01, 100\]"):
        EnvConfig(base_accel_limit=(2.0, 2.0, 0.0))


def test_strict_rule_rejects_contact_door_speed_and_grasp_speed(env, world):
    data, info = _opened(env, world.pipeline_state), dict(world.info)
    clean = {k: jnp.zeros(()) for k in env.VIOLATIONS}
    assert _success(env, data, {**info, "episode_violations": clean}) == 1.0
    for k in env.VIOLATIONS:  # one violation anywhere in the episode is enough
        assert _success(env, data, {**info, "episode_violations": {**clean, k: jnp.ones(())}}) == 0.0, k
    # The old rule ignores them.
    old = envs.make("DoorOpen", impl="warp", success_rule="door_angle", max_worlds=1)
    assert _success(old, data, {**info, "episode_violations": {k: jnp.ones(()) for k in env.VIOLATIONS}}) == 1.0
    # Below the target nothing succeeds.
    assert _success(env, world.pipeline_state, {**info, "episode_violations": clean}) == 0.0


def test_violation_flags_are_detected_and_kept_for_the_episode(env, world, monkeypatch):
    data, info = world.pipeline_state, dict(world.info)
    assert all(float(v) == 0.0 for v in info["episode_violations"].values())  # a fresh start
    flags = lambda d, i: {k: float(v) for k, v in env._goal_info(d, i)["episode_violations"].items()}
    assert flags(data, info) == {"contact": 0.0, "door_speed": 0.0, "grasp_speed": 0.0}
    # Door faster than 1 rad/s (either direction).
    assert flags(_opened(env, data, -1.5), info)["door_speed"] == 1.0
    assert flags(_opened(env, data, 0.9), info)["door_speed"] == 0.0
    # Grasp point faster than 1 m/s: the gripper body's linear velocity (cvel's last three).
    body = int(env.mj_model.site_bodyid[env.grasp_site])
    fast = data.replace(cvel=data.cvel.at[body].set(jnp.array([0.0, 0.0, 0.0, 1.2, 0.0, 0.0])))
    assert flags(fast, info)["grasp_speed"] == 1.0
    # Contact: the collision test's flag.
    monkeypatch.setattr(env, "_arm_touches_panel", lambda d, i: jnp.asarray(True))
    assert flags(data, info)["contact"] == 1.0
    monkeypatch.undo()
    # A flag once set stays set for the rest of the episode.
    seen = {**info, "episode_violations": {"contact": jnp.ones(()), "door_speed": jnp.zeros(()),
                                           "grasp_speed": jnp.zeros(())}}
    assert flags(data, seen)["contact"] == 1.0


def test_box_overlap_against_hand_cases_and_sampled_points():
    from scipy.spatial.transform import Rotation

    eye, half = jnp.eye(3), jnp.ones(3)
    at = lambda x, y=0.0, z=0.0: jnp.array([x, y, z])  # noqa: E731
    assert bool(rewards.boxes_overlap(at(0.0), eye, half, at(1.9), eye, half))
    assert not bool(rewards.boxes_overlap(at(0.0), eye, half, at(2.1), eye, half))
    # b turned 45 deg about z reaches sqrt(2) along x: its corner decides
    turned = jnp.asarray(Rotation.from_euler("z", 45, degrees=True).as_matrix(), jnp.float32)
    assert bool(rewards.boxes_overlap(at(0.0), eye, half, at(1.0 + 2 ** 0.5 - 0.05), turned, half))
    assert not bool(rewards.boxes_overlap(at(0.0), eye, half, at(1.0 + 2 ** 0.5 + 0.05), turned, half))
    # Two thin slabs crossing edge to edge (no corner of either inside the other), and apart.
    slab, cross = jnp.array([1.0, 0.05, 0.05]), jnp.asarray(Rotation.from_euler("z", 90, degrees=True).as_matrix(),
                                                             jnp.float32)
    assert bool(rewards.boxes_overlap(at(0.0), eye, slab, at(0.0, 0.0, 0.09), cross, slab))
    assert not bool(rewards.boxes_overlap(at(0.0), eye, slab, at(0.0, 0.0, 0.11), cross, slab))
    # Random pairs: wherever a grid of one box's points lies partly inside the other, the test says overlap.
    rng = np.random.default_rng(0)
    g = np.stack(np.meshgrid(*[np.linspace(-1, 1, 9)] * 3), -1).reshape(-1, 3)
    for k in range(40):
        ha, hb = rng.uniform(0.05, 0.5, 3), rng.uniform(0.02, 0.5, 3)
        ra, rb = (Rotation.random(random_state=s).as_matrix() for s in (k, 1000 + k))
        pb = rng.normal(0.0, 0.6, 3)
        points_b = pb + (g * hb) @ rb.T
        sampled = bool(np.any(np.all(np.abs(points_b @ ra) <= ha, axis=1)))
        test = bool(rewards.boxes_overlap(jnp.zeros(3), jnp.asarray(ra), jnp.asarray(ha), jnp.asarray(pb),
                                          jnp.asarray(rb), jnp.asarray(hb)))
        assert test or not sampled, k


def test_the_grasp_tests_parts_at_a_fresh_reset(env, world):
    # The gripper starts open and away from the lever: every condition fails, the lengths say by how much.
    parts = jax.device_get(env.grasp_test_parts(world.pipeline_state))
    assert not parts["commanded_closed"] and not parts["stopped_by_bar"] and not parts["on_axis"]
    assert parts["finger_opening_m"] > env.lever_radius_m + 0.004 and parts["axis_distance_m"] > 0.05
    assert parts["commanded_opening_m"] >= 0.5 * env.finger_travel_m
    assert 0.0 <= parts["lever_tilt_rad"] <= np.pi / 2
    assert not bool(env._fingers_closed_on_handle(world.pipeline_state))


def test_the_collision_test_sees_the_base_in_the_panel(env, world, monkeypatch):
    import dataclasses

    data, info = world.pipeline_state, world.info
    assert not bool(env._robot_touches_panel(data, info))  # a fresh reset is clear of the panel
    hit = data.replace(geom_xpos=data.geom_xpos.at[env.chassis_geom].set(data.geom_xpos[env.panel_geom]))
    assert bool(env._robot_touches_panel(hit, info))
    assert not bool(env._arm_touches_panel(hit, info))  # the arm's probes do not see it
    monkeypatch.setattr(env, "config", dataclasses.replace(env.config, collision_includes_base=False))
    assert not bool(env._robot_touches_panel(hit, info))  # the old test: the arm's probes alone


def test_new_reward_terms_equal_hand_values(env, world):
    assert float(rewards.overspeed_term(jnp.asarray(1.7), 1.0)) == pytest.approx(0.7)
    assert float(rewards.overspeed_term(jnp.asarray(0.4), 1.0)) == 0.0
    a, b = jnp.array([0.5, -1.0, 0.0]), jnp.array([0.0, 1.0, 0.25])
    assert float(rewards.action_rate_term(a, b)) == pytest.approx(0.25 + 4.0 + 0.0625)
    # Base commands: x from 0 to 0.5 (0.25 m/s at 0.5 m/s per unit: 12.5 m/s² over 0.02 s, 10.5 past
    # 2), y within its limit (0.5 m/s² < 2), yaw from 1 to -1 (2 rad/s: 100 rad/s², 96 past 4).
    speed, limit = (0.5, 0.5, 1.0), (2.0, 2.0, 4.0)
    term = rewards.base_overaccel_term(jnp.array([0.5, 0.02, -1.0]), jnp.array([0.0, 0.0, 1.0]), speed, limit, 0.02)
    assert float(term) == pytest.approx(10.5 + 96.0, rel=1e-5)
    assert float(rewards.base_overaccel_term(jnp.array([0.08, -0.08, 0.08]), jnp.zeros(3), speed, limit, 0.02)) == 0.0

    data = _opened(env, world.pipeline_state, door_vel=-1.75)
    body = int(env.mj_model.site_bodyid[env.grasp_site])
    data = data.replace(cvel=data.cvel.at[body].set(jnp.array([0.0, 0.0, 0.0, 0.0, 1.5, 0.0])))
    action = jnp.zeros(env.action_size).at[0].set(0.5).at[9].set(-1.0)
    info = dict(world.info)
    info.update(env._goal_info(data, info), prev_action=jnp.zeros(env.action_size).at[0].set(-0.5))
    terms = env._reward_terms(data, info, action, info["q_target"])
    assert float(terms["door_overspeed"]) == pytest.approx(0.75, abs=1e-6)
    assert float(terms["grasp_overspeed"]) == pytest.approx(0.5, abs=1e-6)
    assert float(terms["action_rate"]) == pytest.approx(1.0 + 1.0)
    # The yaw command from 0 to -1: 1 rad/s in one 0.02 s step, 50 rad/s², 46 past the 4 rad/s² limit.
    assert env.config.base_speed[2] == 1.0 and env.config.base_accel_limit[2] == 4.0
    assert float(terms["base_overaccel"]) == pytest.approx(46.0, rel=1e-5)
    assert float(terms["ungrasped_turn"]) == 0.0  # the handle at rest

    # The handle pressed to 15° (half the 30° unlatch angle) with the fingers open: 0.5 on the
    # latch, half that with the door 1.5° open (half its 3° catch zone), none once off it.
    pressed = data.replace(qpos=data.qpos.at[env.handle_qpos].set(math.radians(15.0))
                           .at[env.door_qpos].set(0.0))
    for door_deg, want in ((0.0, 0.5), (1.5, 0.25), (10.0, 0.0)):
        d = pressed.replace(qpos=pressed.qpos.at[env.door_qpos].set(math.radians(door_deg)))
        i = {**info, "fingers_closed": jnp.asarray(False)}
        assert float(env._reward_terms(d, i, action, info["q_target"])["ungrasped_turn"]) == pytest.approx(want, abs=1e-5)
    held = {**info, "fingers_closed": jnp.asarray(True)}
    assert float(env._reward_terms(pressed, held, action, info["q_target"])["ungrasped_turn"]) == 0.0
    assert float(rewards.ungrasped_turn_term(jnp.asarray(1.0), jnp.asarray(0.0), jnp.asarray(0.0))) == 1.0
    # The grasp point 14 mm from the lever's axis (its radius 11 mm, the grasp test's bound 17 mm:
    # half way) with the handle at 15°: 0.5 · 0.5 on the latch, a quarter of that half way through
    # its catch zone at 1.5° (0.25 · 0.5), none on the axis or off the latch.
    assert env.lever_radius_m == pytest.approx(0.011) and env.axis_bound_m == pytest.approx(0.017)
    c = pressed.geom_xpos[env.lever_geom]
    axis = pressed.geom_xmat[env.lever_geom].reshape(3, 3)[:, 2]
    side = jnp.cross(axis, jnp.array([0.0, 0.0, 1.0]))
    side = side / jnp.linalg.norm(side)
    for offset_m, door_deg, want in ((0.014, 0.0, 0.25), (0.014, 1.5, 0.125), (0.005, 0.0, 0.0), (0.030, 0.0, 0.5),
                                     (0.014, 10.0, 0.0)):
        d = pressed.replace(site_xpos=pressed.site_xpos.at[env.grasp_site].set(c + offset_m * side),
                            qpos=pressed.qpos.at[env.door_qpos].set(math.radians(door_deg)))
        assert float(env.grasp_test_parts(d)["axis_distance_m"]) == pytest.approx(offset_m, abs=1e-6)
        got = float(env._reward_terms(d, held, action, info["q_target"])["off_axis_turn"])
        assert got == pytest.approx(want, abs=1e-5), (offset_m, door_deg)
    assert float(rewards.off_axis_turn_term(jnp.asarray(1.0), jnp.asarray(0.02), jnp.asarray(0.0), 0.01, 0.02)) == 1.0
    # Weighed into the reward as penalties; at the default scales (0) the reward is unchanged.
    t = {k: v for k, v in terms.items() if k not in ("success", "progress")}
    base = rewards.combine(t, RewardScales(), False)
    scaled = rewards.combine(t, RewardScales(door_overspeed=jnp.asarray(2.0), grasp_overspeed=jnp.asarray(3.0),
                                             action_rate=jnp.asarray(0.1), base_overaccel=jnp.asarray(0.01),
                                             off_axis_turn=jnp.asarray(5.0)), False)
    assert float(base - scaled) == pytest.approx(2.0 * 0.75 + 3.0 * 0.5 + 0.1 * 2.0 + 0.01 * 46.0, rel=1e-5)
    without = {k: v for k, v in t.items() if k not in rewards.EXTRA_PENALTIES}
    assert float(rewards.combine(without, RewardScales(), False)) == float(base)


def test_summaries_of_the_added_metrics():
    per = {"success": np.array([True, False]), "final_distance_m": np.zeros(2), "episode_length": np.array([10., 20.]),
           "action_change_sq": np.zeros(2), "joint_accel_sq": np.zeros(2),
           "time_to_success_s": np.array([0.2, np.nan]), "saturated_action_share": np.array([0.1, 0.3]),
           "peak_door_vel_rad_s": np.array([0.5, 1.5]), "peak_grasp_speed_m_s": np.array([0.2, 0.4]),
           "contact_steps": np.array([0.0, 3.0]), "base_contact_steps": np.array([0.0, 2.0]),
           "grasp_held_until_unlatch": np.array([True, False])}
    s = summarize(per)
    assert s["eval/base_contact_episode_rate"] == 0.5
    assert s["eval/time_to_success_mean_s"] == pytest.approx(0.2)
    assert s["eval/peak_door_vel_max_rad_s"] == 1.5 and s["eval/contact_episode_rate"] == 0.5
    assert s["eval/saturated_action_share_mean"] == pytest.approx(0.2)
    assert s["eval/grasp_held_until_unlatch_rate"] == 0.5
    # Why a hold fails: of five episodes, four unlatched: one held, one never grasped, two let go
    # (one of them grasped again before the latch released: still let go). The fifth never unlatched.
    parts = {"latch_released": np.array([True, True, True, True, False]),
             "grasped_before_unlatch": np.array([True, False, True, True, True]),
             "grasp_let_go_before_unlatch": np.array([False, False, True, True, False])}
    held = parts["latch_released"] & parts["grasped_before_unlatch"] & ~parts["grasp_let_go_before_unlatch"]
    h = summarize({**{k: np.zeros(5) for k in ("success", "final_distance_m", "episode_length", "action_change_sq",
                                                "joint_accel_sq")}, **parts, "grasp_held_until_unlatch": held})
    assert h["eval/latch_released_rate"] == 0.8 and h["eval/grasp_held_until_unlatch_rate"] == 0.2
    assert h["eval/unlatched_without_grasp_rate"] == 0.2 and h["eval/unlatched_after_letting_go_rate"] == 0.4
    assert h["eval/grasp_held_until_unlatch_rate"] + h["eval/unlatched_without_grasp_rate"] + \
        h["eval/unlatched_after_letting_go_rate"] == pytest.approx(h["eval/latch_released_rate"])
    assert summarize({**per, "time_to_success_s": np.full(2, np.nan)})["eval/time_to_success_mean_s"] == -1.0
    assert all(math.isfinite(v) for v in s.values())
    # The failures by cause: of four episodes, one success, one never at the target, two at the
    # target with violations (one with contact and a fast door, one with a fast grasp point).
    causes = {"success": np.array([True, False, False, False]),
              "door_reached_target": np.array([True, False, True, True]),
              "violation_contact": np.array([False, False, True, False]),
              "violation_door_speed": np.array([False, True, True, False]),
              "violation_grasp_speed": np.array([False, False, False, True])}
    s = summarize({**{k: np.zeros(4) for k in ("final_distance_m", "episode_length", "action_change_sq",
                                                 "joint_accel_sq")}, **causes})
    assert s["eval/failure_door_not_at_target_rate"] == 0.25
    assert s["eval/failure_at_target_with_violation_rate"] == 0.5
    # counted over failed episodes only (the never-at-target one was also too fast)
    assert s["eval/failure_with_contact_violation_rate"] == 0.25
    assert s["eval/failure_with_door_speed_violation_rate"] == 0.5
    assert s["eval/failure_with_grasp_speed_violation_rate"] == 0.25


def test_the_evaluator_reports_target_and_violations_per_episode(env):
    from door_rl.training.evaluate import make_evaluator

    # Arm still, the base turning at full yaw rate from the first step: the one change from
    # standstill is past the acceleration limit (1 rad/s in 0.02 s), the steps after it are not.
    turn_policy = lambda params, stats, obs: jnp.zeros((obs.shape[0], env.action_size)).at[:, 9].set(1.0)  # noqa: E731
    per = jax.device_get(make_evaluator(env, turn_policy, NUM_WORLDS, episode_length=3)({}, {}, jax.random.PRNGKey(2)))
    assert (per["base_overaccel_steps"] == 1.0).all()
    for k in ("door_reached_target", "violation_contact", "violation_door_speed", "violation_grasp_speed",
              "latch_released", "grasped_before_unlatch", "grasp_let_go_before_unlatch"):
        assert per[k].shape == (NUM_WORLDS,) and per[k].dtype == bool, k
    assert not per["door_reached_target"].any() and not per["success"].any()  # three steps from a closed door
    assert not per["latch_released"].any() and not per["grasped_before_unlatch"].any()
    s = summarize(per)
    assert s["eval/failure_door_not_at_target_rate"] == 1.0 and s["eval/failure_at_target_with_violation_rate"] == 0.0
    assert s["eval/base_overaccel_steps_mean"] == 1.0


def test_an_old_run_config_loads_with_the_door_angle_rule(tmp_path):
    run = tmp_path / "old"
    run.mkdir()
    shutil.copy(ROOT / "trained/door_open_ppo_world_frame/config.json", run / "config.json")
    record = json.loads((run / "config.json").read_text())
    assert "success_rule" not in record["env"]["config"]  # the format this is about
    config, run_config = run_dir.load_configs(run)
    assert dict(config.env_overrides)["success_rule"] == "door_angle"
    assert run_dir.run_env_fields(run)[1]["success_rule"] == "door_angle"
    assert run_dir.run_env_fields(run, {"success_rule": "strict"})[1]["success_rule"] == "strict"
    # The config hash of its checkpoints is the one it was saved with (the filled field hashes as absent).
    saved = config.replace(env_overrides={k: v for k, v in dict(config.env_overrides).items() if k != "success_rule"})
    assert run_dir.config_hash(config, run_config) == run_dir.config_hash(saved, run_config)
    # A config.json that names the rule keeps it.
    record["env"]["config"]["success_rule"] = "strict"
    (run / "config.json").write_text(json.dumps(record))
    assert "success_rule" not in dict(run_dir.load_configs(run)[0].env_overrides)


def test_a_checkpoint_without_the_violation_flags_restores_with_zeros(env, tmp_path):
    template = {"env_state": {"info": {"progress": np.ones(2, np.float32),
                                       "episode_violations": {k: np.ones(2, np.float32) for k in env.VIOLATIONS}}}}
    old = {"env_state": {"info": {"progress": np.full(2, 0.5, np.float32)}}}
    checkpoint.save(tmp_path, 1, old)
    with pytest.raises(checkpoint.CheckpointError):
        checkpoint.restore_latest(tmp_path, template)
    defaults = loop.added_info_defaults(env, template)
    assert sorted(defaults) == [f"env_state.info.episode_violations.{k}" for k in sorted(env.VIOLATIONS)]
    state, _, _ = checkpoint.restore_latest(tmp_path, template, None, defaults)
    np.testing.assert_array_equal(state["env_state"]["info"]["progress"], 0.5)
    assert all(np.all(v == 0) for v in state["env_state"]["info"]["episode_violations"].values())
    # A checkpoint that has them keeps its values.
    checkpoint.save(tmp_path, 2, template)
    state, _, _ = checkpoint.restore_latest(tmp_path, template, None, defaults)
    assert all(np.all(v == 1) for v in state["env_state"]["info"]["episode_violations"].values())


def test_a_saved_runs_config_given_to_train_keeps_its_old_rule():
    # `door-rl train --config RUN/config.json` rebuilds that run: a DoorOpen run saved before the
    # strict rule keeps "door_angle" (and its per-step auto-reset), as loading the run does.
    _, base, _ = cli.config_file(ROOT / "trained" / "door_open_ppo_world_frame" / "config.json")
    assert base["env_overrides"]["success_rule"] == "door_angle"
    assert base["env_overrides"]["reset_refresh"] == "step"


def test_episode_stats_splits_the_saturation_by_action_entry(env):
    """`episode_stats.summarize`: the share of a world's live steps at the bound, per action entry."""
    from door_rl.training import episode_stats

    T, W, A = 4, 2, env.action_size
    sat = np.zeros((T, W, A), bool)
    sat[:, :, 6] = True  # the gripper command at its bound throughout
    sat[0, 0, 0] = True  # joint 1 once
    sat[3, 1, 1] = True  # joint 2 on a step after world 1's episode ended: not counted
    alive = np.ones((T, W), bool)
    alive[3, 1] = False
    recs = {"alive": alive, "saturated": sat, "reward": np.zeros((T, W)), "distance_m": np.ones((T, W)),
            "fingers_closed": np.zeros((T, W)), "handle_rad": np.zeros((T, W)), "door_rad": np.zeros((T, W)),
            "success": np.zeros((T, W)), "progress": np.zeros((T, W)),
            **{f"term/{k}": np.zeros((T, W)) for k in episode_stats.TERMS},
            **{f"start/{k}": np.zeros(W) for k in ("progress", "expert_start", "door_rad", "handle_rad",
                                                    "right_hinged")}}
    share = episode_stats.summarize(env, recs)["saturated_share_by_entry"]
    assert len(share) == A
    assert share[6] == 1.0 and share[0] == pytest.approx(1 / 7, abs=1e-4) and share[1] == 0.0


def test_the_env_clamps_the_base_as_the_runners_envelope_does(world):
    """EnvConfig.base_accel_clamp: the base's commands change per step no faster than the runner's
    SafetyEnvelope lets them, command for command, and the term counts the ones it changed."""
    from door_rl.deploy.safety import SafetyConfig, SafetyEnvelope
    from door_rl.robot.scene_model import planar_to_world

    clamped = envs.make("DoorOpen", impl="warp", terminate_on_success=False, max_worlds=1, base_accel_clamp=True)
    assert "base_cmd" not in world.info  # off by default
    with pytest.raises(ValueError, match="base_accel_clamp must be true or false"):
        EnvConfig(base_accel_clamp=1)
    speed = np.asarray(clamped.config.base_speed)
    envelope = SafetyEnvelope(SafetyConfig(base_accel_limit=clamped.config.base_accel_limit,
                                           base_vel_limit=tuple(speed)), [-3.0] * 6, [3.0] * 6, clamped.dt,
                              mobile_base=True)
    envelope.reset(np.zeros(6), 0.0)
    step = jax.jit(clamped.step)
    state = jax.jit(clamped.reset)(jax.random.PRNGKey(5))
    np.testing.assert_array_equal(state.info["base_cmd"], np.zeros(3))
    rng = np.random.default_rng(0)
    base_actions = [[1.0, -1.0, 1.0], [1.0, -1.0, 1.0], [0.0, 0.0, 0.0], *rng.uniform(-1, 1, (3, 3)), [0.05, 0.0, 0.0],
                    [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.02, 0.01, -0.05]]  # the last two within the limit
    seen = set()
    for k, base in enumerate(base_actions):
        action = jnp.zeros(clamped.action_size).at[7:10].set(jnp.asarray(base, jnp.float32))
        yaw = float(state.pipeline_state.qpos[clamped.base_qpos[2]])
        state = step(state, action)
        want = envelope.limit_base(np.asarray(base) * speed, k)
        np.testing.assert_allclose(np.asarray(state.info["base_cmd"]) * speed, want, atol=1e-6)
        # the servos' command: the clamped velocity, turned into the world's frame at this step's start
        np.testing.assert_allclose(state.pipeline_state.ctrl[clamped.base_act], planar_to_world(want, yaw, xp=np),
                                   atol=1e-6)
        changed = not np.allclose(want, np.asarray(base) * speed, atol=1e-6)
        assert (float(state.metrics["reward/base_overaccel"]) > 0.0) == changed, k
        seen.add(changed)
    assert seen == {True, False}
