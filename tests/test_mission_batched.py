"""The batched mission (door_rl.mission.batched): the rotating target offset against the stand-in
path's estimated target, the failure taxonomy and its summary, the config's checks, and two
doors through the sequence in MJX up to the estimate (alignment within tolerance, the handle
located within 1 cm). The MJX case builds and compiles the env, its moves and two renderers:
about two minutes on two cores, more than the suite's budget allows, so it runs only with
DOOR_RL_SLOW_TESTS=1 (the pure cases always run)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from door_rl import mission
from door_rl.mission import batched as mb


@pytest.mark.parametrize("right_hinged", [False, True])
def test_rotated_offset_is_the_estimated_targets_motion(right_hinged):
    # Two points fixed to the handle (the estimate and the truth), moved as the stand-in path moves
    # the estimate (mission.EstimatedTargetDriver): their difference is the rotated offset.
    truth = np.array([0.05, -0.62 if right_hinged else 0.62, 0.98])
    est = truth + np.array([0.004, -0.007, 0.003])
    d_est = mission.EstimatedTargetDriver(None, est, right_hinged, 0.9)
    d_true = mission.EstimatedTargetDriver(None, truth, right_hinged, 0.9)
    for h, d in [(0.0, 0.0), (0.3, 0.0), (0.52, 0.05), (0.1, 0.8), (0.0, math.radians(60.0)), (0.45, 1.2)]:
        want = d_est.target_in_door(h, d) - d_true.target_in_door(h, d)
        got = np.asarray(mb.rotate_offset(est - truth, d, right_hinged), float)
        np.testing.assert_allclose(got, want, atol=1e-6)
        back = np.asarray(mb.rotate_offset(got, -d, right_hinged), float)
        np.testing.assert_allclose(back, est - truth, atol=1e-6)


def _row(**kw):
    row = {"outcome": "opened", "success": False, "violations": {"contact": False}, "latch_released": True,
           "grasp_let_go_before_unlatch": False, "door_reached_target": True, "estimate_error_norm_m": 0.005}
    row.update(kw)
    return row


def test_failure_kinds_in_order():
    def kind(row):
        return mb.failure_kind(mb.row_facts(row))

    assert kind(_row(outcome="handle_not_found")) == "handle_not_found"
    assert kind(_row(outcome="not_aligned")) == "not_aligned"
    assert kind(_row(success=True)) is None
    assert kind(_row(success=True, violations={"contact": True})) == "collision"
    assert kind(_row(outcome="open_failed", estimate_error_norm_m=0.03, door_reached_target=False)) == "position_error"
    assert kind(_row(outcome="open_failed", latch_released=False, door_reached_target=False,
                     grasp_let_go_before_unlatch=True)) == "grasp_slip"
    assert kind(_row(outcome="open_failed", latch_released=False, door_reached_target=False)) == "latch_not_released"
    assert kind(_row(outcome="opened")) == "overspeed"
    assert kind(_row(outcome="open_failed", door_reached_target=False)) == "time_out"


def test_config_names_bad_fields():
    with pytest.raises(ValueError, match="BatchedConfig.yaw_error_rad"):
        mb.BatchedConfig(yaw_error_rad=(-0.6, 0.4))
    with pytest.raises(ValueError, match="BatchedConfig.batch_worlds"):
        mb.BatchedConfig(batch_worlds=0)
    with pytest.raises(ValueError, match="BatchedConfig.position_tolerance_m"):
        mb.BatchedConfig(position_tolerance_m=-1.0)
    with pytest.raises(ValueError, match=r"BatchedConfig.approach_from_m .* <= 4.0 m"):
        mb.BatchedConfig(approach_from_m=(1.5, 5.0))
    with pytest.raises(ValueError, match="BatchedConfig.approach_lateral_m"):
        mb.BatchedConfig(approach_from_m=(1.5, 3.0), approach_lateral_m=(0.2, -0.2))
    assert mb.BatchedConfig(approach_from_m=(1.5, 3.0)).approach_from_m == (1.5, 3.0)


def _full_row(outcome, failure, **kw):
    row = {"outcome": outcome, "failure": failure, "success": failure is None, "aligned": outcome != "not_aligned",
           "align_yaw_measured_rad": 0.001, "align_residual_yaw_true_rad": -0.001, "violations": {"contact": False},
           "contact_before_open": False, "found_at": "search1", "estimate_error_norm_m": 0.004,
           "estimate_error_m": [0.001, 0.002, -0.001], "peak_door_vel_rad_s": 0.5, "contact_steps": 0,
           "time_to_target_s": 4.4 if failure is None else None}
    row.update(kw)
    return row


def test_summary_counts_add_up():
    rows = [_full_row("opened", None), _full_row("opened", None), _full_row("open_failed", "time_out"),
            _full_row("not_aligned", "not_aligned", found_at=None, estimate_error_norm_m=None, estimate_error_m=None),
            _full_row("handle_not_found", "handle_not_found", found_at=None, estimate_error_norm_m=None,
                      estimate_error_m=None)]
    s = mb.summarize(rows, 0.02)
    assert s["doors"] == 5 and s["success_rate"] == 0.4
    assert s["failures"] == {"not_aligned": 1, "handle_not_found": 1, "time_out": 1}
    assert sum(s["failures"].values()) + s["phase_counts"]["success"] == s["doors"]
    assert s["phase_counts"] == {"aligned": 4, "handle_seen": 3, "located": 3, "door_reached_target": 2, "success": 2}
    assert s["time_to_target_s_median"] == 4.4 and s["estimate_error_median_mm"] == pytest.approx(4.0)


SLOW = os.environ.get("DOOR_RL_SLOW_TESTS") == "1"


@pytest.fixture(scope="module")
def two_doors():
    # The phases up to the estimate, on two doors (the whole sequence with the opening takes over
    # a minute on two cores; the opening's figures are the experiment's, docs/mission.md).
    config = mission.MissionConfig(settle_s=0.1)
    return mb.run_batched("trained/door_open_ppo", "trained/handle_detector", doors=2, seed=0, perturbed=False,
                          config=config, batched=mb.BatchedConfig(batch_worlds=2, align_settle_steps=5),
                          through="locate"), config


@pytest.mark.skipif(not SLOW, reason="the batched MJX mission on two doors takes ~2 min on two cores: "
                                     "set DOOR_RL_SLOW_TESTS=1 to run it")
def test_two_doors_align_and_locate_within_a_centimetre(two_doors):
    result, config = two_doors
    rows = result["rows"]
    assert len(rows) == 2
    for r in rows:
        assert r["aligned"], r
        assert abs(r["align_yaw_measured_rad"]) <= config.align_tolerance_rad
        assert abs(r["align_residual_yaw_true_rad"]) <= config.align_tolerance_rad + 2e-3
        assert r["estimate_error_norm_m"] is not None and r["estimate_error_norm_m"] < 0.01, r
        assert r["outcome"] == "located" and r["failure"] is None
    s = result["summary"]
    assert s["doors"] == 2 and s["phase_counts"]["aligned"] == 2 and s["phase_counts"]["located"] == 2
    assert not s["failures"]
