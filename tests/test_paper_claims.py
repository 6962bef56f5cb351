"""The paper-claim statistics (door_rl.training.paper_claims) on curves whose answers are known."""

import json
import math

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


@pytest.mark.parametrize("reached, ci, verdict", [
    (500.0, (380.0, 700.0), "holds (about 400)"),  # the whole interval before the mark
    (650.0, (600.0, 750.0), "holds (but not about 400)"),
    (1000.0, (850.0, 1200.0), "does not hold (the opposite holds)"),  # the whole interval after it
    (math.inf, (math.inf, math.inf), "does not hold (the opposite holds)"),  # never reached
    (900.0, (600.0, 1200.0), "not resolved (the interval spans 800)"),  # spans the mark
    (700.0, (500.0, math.inf), "not resolved (the interval spans 800)"),  # some resamples never get there
])
def test_claim1_is_judged_three_ways_against_the_mark(reached, ci, verdict):
    r = {"at": 800.0, "reached_at": reached, "ci": ci}
    assert pc.match_verdict(r, about=400) == verdict
    assert pc.match_verdict(r) == verdict.split(" (about")[0].split(" (but")[0]


def test_claim1_three_ways_on_curves():
    slow = curves(lambda x: x / 1000)
    fast = curves(lambda x: 2 * x / 1000)
    # identical seeds: a point interval on the grid point just past 400, so "but not about 400"
    assert pc.match_verdict(pc.episodes_to_match(slow, fast, at=800, reps=200), about=400).startswith("holds")
    # the slow learner reaches the fast one's 800-episode return at 1600: the opposite
    assert pc.match_verdict(pc.episodes_to_match(fast, slow, at=800, reps=200)) == "does not hold (the opposite holds)"
    # the same learner twice, its seeds spread: it reaches its own return about at the mark
    spread = np.linspace(-0.3, 0.3, 8)
    same = pc.episodes_to_match(curves(lambda x: x / 1000, offsets=spread), curves(lambda x: x / 1000, offsets=spread[::-1]),
                                at=800, reps=300)
    assert same["ci"][0] < 800 < same["ci"][1]
    assert pc.match_verdict(same) == "not resolved (the interval spans 800)"
    # regime 2's marks are large: written out in full
    big = {"at": 4456448.0, "reached_at": 4e6, "ci": (3.4e6, 5e6)}
    assert pc.match_verdict(big) == "not resolved (the interval spans 4,456,448)"


def flat_end(x):
    return np.minimum(x / 1000, 1.0)  # learned by 1000 episodes, flat after


def oscillating_end(x):
    return flat_end(x) + 0.5 * np.cos(np.pi * x / 100)  # +-0.5 from chunk to chunk (chunks every 100 episodes)


def test_stable_ranges_read_the_chunks_of_the_last_quarter():
    ramp = curves(lambda x: x / 1000)  # chunks at 100, 200, .., 4000 episodes
    rows = pc.stable_rows(ramp)
    assert all(r.size == 11 for r in rows)  # 3000 .. 4000: the window's first chunk counts, 2900 does not
    assert pc.stable_ranges(ramp) == pytest.approx(np.full(8, 1.0))  # 4.0 - 3.0
    assert pc.stable_ranges(curves(flat_end)) == pytest.approx(np.zeros(8))
    assert pc.stable_ranges(curves(oscillating_end)) == pytest.approx(np.full(8, 1.0))
    with pytest.raises(ValueError, match="too few for a within-run range"):
        pc.stable_ranges(curves(flat_end, chunks=2))  # only the last chunk lies in the last quarter


def test_stable_fluctuation_smaller_for_runs_that_settle():
    flat, wobbly = curves(flat_end), curves(oscillating_end)
    r = pc.stable_fluctuation(wobbly, flat, reps=300)
    assert r["reference_iqm"] == pytest.approx(1.0) and r["candidate_iqm"] == pytest.approx(0.0)
    assert r["difference"] == pytest.approx(-1.0) and r["ci"][1] < 0
    assert r["rows_per_seed"] == {"reference": [11] * 8, "candidate": [11] * 8}
    assert pc.verdict_lower(r) == "holds"
    assert pc.verdict_lower(pc.stable_fluctuation(flat, wobbly, reps=300)) == "does not hold (the opposite holds)"


def test_claim2_within_run_and_between_seed_readings_can_disagree():
    # Reference: every seed flat once stable, but the seeds end far apart. Candidate: the seeds
    # end together, but each oscillates from chunk to chunk.
    apart = curves(flat_end, offsets=np.linspace(-1.0, 1.0, 8))
    together = curves(oscillating_end, offsets=np.linspace(-0.01, 0.01, 8))
    band = pc.stable_band(apart, together, reps=500)
    within = pc.stable_fluctuation(apart, together, reps=500)
    assert pc.verdict_lower(band) == "holds"  # the candidate's seeds agree more ...
    assert pc.verdict_lower(within) == "does not hold (the opposite holds)"  # ... while each run moves more
    assert within["reference_iqm"] == pytest.approx(0.0) and within["candidate_iqm"] == pytest.approx(1.0)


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
