"""The paper-claim statistics (door_rl.training.paper_claims) on curves whose answers are known."""

import json

import numpy as np
import pytest

from door_rl.training import paper_claims as pc


def curves(fn, seeds=8, episodes=4000.0, chunks=40, offsets=None):
    out = []
    for s in range(seeds):
        x = np.linspace(episodes / chunks, episodes, chunks)
        off = 0.0 if offsets is None else offsets[s]
        out.append({"episodes": x, "env_steps": x * 100, "wall_s": x / 10, "return": fn(x) + off})
    return out


def test_episodes_to_match_finds_where_the_faster_learner_gets_there():
    slow = curves(lambda x: x / 1000)  # 0.8 at 800 episodes
    fast = curves(lambda x: 2 * x / 1000)  # 0.8 at 400
    r = pc.episodes_to_match(slow, fast, at=800, reps=200)
    assert r["reference_return"] == pytest.approx(0.8)
    spacing = (r["range"][1] - r["range"][0]) / 399
    assert 400 <= r["reached_at"] <= 400 + spacing
    assert r["ci"][0] <= r["reached_at"] <= r["ci"][1]
    never = pc.episodes_to_match(fast, curves(lambda x: 0 * x), at=800, reps=50)
    assert never["reached_at"] == np.inf and never["ci"][1] == np.inf
    by_steps = pc.episodes_to_match(slow, fast, at_fraction=0.5, x_axis="env_steps", reps=50)
    assert by_steps["at"] == pytest.approx(0.5 * (100 * 100 + 4000 * 100))
    with pytest.raises(ValueError, match="outside the range"):
        pc.episodes_to_match(slow, fast, at=10, reps=10)


def test_stable_band_narrower_for_seeds_that_agree():
    spread = np.linspace(-1.0, 1.0, 8)
    wide = curves(lambda x: np.minimum(x / 1000, 1.0), offsets=spread)
    narrow = curves(lambda x: np.minimum(x / 1000, 1.0), offsets=0.1 * spread)
    r = pc.stable_band(wide, narrow, reps=500)
    assert r["candidate_band"] == pytest.approx(0.1 * r["reference_band"])
    assert r["difference"] < 0 and r["ci"][1] < 0
    assert pc.verdict_lower(r) == "holds"
    assert pc.verdict_lower(pc.stable_band(narrow, wide, reps=500)).startswith("does not hold")


def test_trpo_convergence_criterion():
    saturated = curves(lambda x: np.minimum(x / 1000, 1.0), episodes=8000)
    r = pc.trpo_converged(saturated, reps=200)
    assert r["converged"] and r["fraction"] == pytest.approx(1.0, abs=0.02)
    linear = curves(lambda x: x / 1000, episodes=8000)  # still climbing at 2000 episodes
    r = pc.trpo_converged(linear, reps=200)
    # start: mean over 0..100 held flat at the first chunk (0.2), window 1.9, final mean over 7200..8000 = 7.6
    assert r["fraction"] == pytest.approx((1.9 - 0.2) / (7.6 - 0.2), abs=0.01)
    assert not r["converged"] and r["ci"][1] < 0.95
    with pytest.raises(ValueError, match="fewer than the window"):
        pc.trpo_converged(curves(lambda x: x, episodes=1500))


def test_eval_difference_from_eval_files(tmp_path):
    for name, values in (("a", [1.0, 1.1, 0.9, 1.0]), ("b", [0.5, 0.55, 0.45, 0.5])):
        (tmp_path / name).mkdir()
        (tmp_path / name / "eval.json").write_text(json.dumps(
            {"seeds": [{"seed": i, "eval/action_change_sq_mean": v} for i, v in enumerate(values)]}))
    r = pc.eval_difference(tmp_path / "a", tmp_path / "b", "eval/action_change_sq_mean", reps=300)
    assert r["difference"] == pytest.approx(-0.5)
    assert pc.verdict_lower(r) == "holds"


def test_protocol_difference_resamples_within_targets():
    rng = np.random.default_rng(1)
    record = {"policies": {
        "near": {"per_target": [{"final_distances_m": list(0.01 + 0.002 * rng.standard_normal(50))} for _ in range(18)]},
        "far": {"per_target": [{"final_distances_m": list(0.03 + 0.01 * rng.standard_normal(50))} for _ in range(18)]}}}
    r = pc.protocol_difference(record, "near", "far", reps=300)
    assert r["difference"] == pytest.approx(-0.02, abs=0.002)
    assert pc.verdict_lower(r) == "holds"
    assert r["band_10_90_m"]["near"] < r["band_10_90_m"]["far"]
    with pytest.raises(ValueError, match="no policy 'other'"):
        pc.protocol_difference(record, "other", "far")
