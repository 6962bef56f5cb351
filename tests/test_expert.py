"""The scripted door opening (the paper's §2.4 trajectory) in plain MuJoCo."""

import math

import mujoco
import numpy as np
import pytest

from door_rl.robot.door import DoorParams
from door_rl.expert import ExpertConfig, expert_targets, make_plan
from door_rl.sim import run_scripted_opening, scene_state
from door_rl.sim import EpisodeRanges, Placement


def test_expert_opens_95_percent_of_50_random_doors(scene):
    rng = np.random.default_rng(12345)
    ranges = EpisodeRanges()
    results = [run_scripted_opening(scene, *ranges.sample(rng)) for _ in range(50)]
    rate = np.mean([r.success for r in results])
    failed = [(r.door_params, r.placement, round(r.final_door_angle_deg, 1)) for r in results if not r.success]
    assert rate >= 0.95, f"success {rate:.0%}; failures: {failed}"
    # Both hinge sides were exercised.
    assert {r.door_params.hinge_side for r in results} == {"left", "right"}
    assert scene.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0


def test_expert_episode_passes_through_the_phases(scene):
    s = run_scripted_opening(scene, DoorParams(), Placement())
    assert s.success and s.pregrasp_ok and s.ik_failures == 0
    assert s.max_handle_angle_deg > 30.0  # past the unlatch angle (A -> B)
    assert s.final_door_angle_deg >= 60.0  # swung about N (B -> C)
    assert s.grasp_contact_steps > 0


def test_plan_grasps_at_three_quarters_of_the_lever(scene):
    scene.reset(DoorParams(hinge_side="right"), Placement())
    st = scene_state(scene)
    plan = make_plan(st, scene.data.qpos[scene.ids.arm_qpos])
    cfg = ExpertConfig()
    # At the end of the approach the target is the grasp point itself, 3/4 of the lever from its pivot.
    t_grasp = cfg.phase_ends_s[1]
    tg = expert_targets(plan, t_grasp, cfg)
    pivot = scene.data.site_xpos[scene.ids.handle_pivot_site]
    np.testing.assert_allclose(np.asarray(tg.grasp_pos), st["handle_grasp"], atol=1e-5)
    assert np.linalg.norm(st["handle_grasp"] - pivot) == pytest.approx(0.75 * 0.13, abs=1e-6)
    # After the turn the grasp point has rotated about M by the planned handle angle.
    tg_b = expert_targets(plan, cfg.phase_ends_s[3], cfg)
    a = st["handle_grasp"] - pivot
    b = np.asarray(tg_b.grasp_pos) - pivot
    angle = math.acos(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    assert angle == pytest.approx(cfg.handle_turn_rad, abs=1e-4)
