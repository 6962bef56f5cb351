"""`RunConfig.keep_best`: each seed's policy at its best evaluation, kept beside the newest
checkpoint and read by `load_policy(which="best")`, `keep_policy` and `door-rl eval --checkpoint best`."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from door_rl.algos.config import PPOConfig
from door_rl.io import checkpoint
from door_rl.training import export, kept, loop
from door_rl.training.best import SCORE, BestPolicies
from door_rl.training.config import RunConfig

CONFIG = PPOConfig(env_name="PointReach", num_envs=16, unroll_length=8, num_minibatches=2, update_epochs=2,
                   policy_hidden=(16, 16), value_hidden=(16, 16), total_env_steps=16 * 8 * 4)
KEPT_REACH = Path(__file__).resolve().parents[1] / "trained" / "door_reach_ppo"


def _policy(value: float) -> dict:
    return {"params": {"w": np.full((2, 3), value, np.float32)}, "obs_stats": {"mean": np.full((2, 1), value)}}


def test_each_seed_keeps_its_best_and_a_tie_goes_to_the_later(tmp_path):
    best = BestPolicies(tmp_path / "best", _policy(0.0))
    steps = [([0.5, 0.2], 1.0), ([0.4, 0.2], 2.0), ([0.6, 0.1], 3.0), ([float("nan"), 0.0], 4.0)]
    picked = [best.update(_policy(v), [{SCORE: s} for s in scores], int(v) * 10, int(v) * 100).tolist()
              for scores, v in steps]
    assert picked == [[True, True], [False, True], [True, False], [False, False]]
    np.testing.assert_array_equal(best.tree["params"]["w"][:, 0], [3.0, 2.0])
    np.testing.assert_array_equal(best.iteration, [30, 20])
    # Read back from the folder (a resumed run): the same picks, and the pick goes on from them.
    again = BestPolicies(tmp_path / "best", _policy(0.0))
    np.testing.assert_array_equal(again.tree["params"]["w"], best.tree["params"]["w"])
    np.testing.assert_array_equal(again.score, [0.6, 0.2])
    assert again.update(_policy(5.0), [{SCORE: 0.5}, {SCORE: 0.3}], 50, 500).tolist() == [False, True]
    assert checkpoint.list_steps(tmp_path / "best") == [4]  # one checkpoint, numbered by writes
    # A process that is not the writer (several training processes) neither reads nor writes the folder.
    reader = BestPolicies(tmp_path / "best", _policy(0.0), write=False)
    assert reader.tree is None and reader.update(_policy(1.0), [{SCORE: 0.1}, {SCORE: 0.1}], 10, 100).all()
    assert checkpoint.list_steps(tmp_path / "best") == [4]


def test_a_run_keeps_each_seeds_best_policy_and_evaluates_it(tmp_path):
    out = tmp_path / "run"
    run_config = RunConfig(seeds=2, chunk_iterations=1, checkpoint_every=1, keep_checkpoints=10, eval_every=1,
                           eval_episodes=8, keep_best=True, tensorboard=False)
    summary = loop.train(CONFIG, run_config, out, log=lambda m: None)
    with open(out / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get(SCORE)]
    for s in range(2):
        scores = [(float(r[SCORE]), int(r["iteration"])) for r in rows if int(r["seed"]) == s]
        assert len(scores) == 4  # three evaluations during the run and the final one
        top = max(v for v, _ in scores)
        it = max(i for v, i in scores if v == top)  # a tie goes to the later
        assert summary["best"]["score_per_seed"][s] == top and summary["best"]["iteration_per_seed"][s] == it
        # Seed s of the best policies is seed s of the checkpoint at that iteration.
        state, _ = checkpoint.read(out / "checkpoints" / checkpoint.step_dir_name(it))
        _, _, params, stats, meta, _ = kept.load_policy(out, which="best")
        np.testing.assert_array_equal(np.asarray(params["policy"]["log_std"])[s], state["params.policy.log_std"][s])
        np.testing.assert_array_equal(np.asarray(stats.mean)[s], state["obs_stats.mean"][s])
    assert meta["best_iteration_per_seed"] == summary["best"]["iteration_per_seed"]
    assert meta["config_hash"] == checkpoint.latest_meta(out / "checkpoints")["config_hash"]
    record = loop.evaluate_run(out, episodes=8, which="best", log=lambda m: None)
    assert record["which"] == "best" and record["best_iteration_per_seed"] == meta["best_iteration_per_seed"]
    dest = kept.keep_policy(out, tmp_path / "kept", which="best")
    _, _, params_kept, _, kept_meta, _ = kept.load_policy(dest)
    np.testing.assert_array_equal(np.asarray(params_kept["policy"]["log_std"]), np.asarray(params["policy"]["log_std"]))
    assert kept_meta["best_iteration_per_seed"] == meta["best_iteration_per_seed"]
    assert json.loads((dest / "config.json").read_text())["run"]["keep_best"] is True
    # The export's seed is the best of the kept policies' own scores, not of eval.json (which
    # scores the last checkpoint): an eval.json favouring the other seed does not move it.
    want = int(np.argmax(kept_meta["best_score_per_seed"]))
    record = json.loads((dest / "eval.json").read_text())
    for k, seed in enumerate(record["seeds"]):
        seed["eval/success_rate"] = 0.0 if k == want else 1.0
    (dest / "eval.json").write_text(json.dumps(record))
    assert export.best_seed(dest) == want


def test_best_needs_evaluations_and_a_run_that_kept_them():
    with pytest.raises(ValueError, match="keep_best needs RunConfig.eval_every > 0"):
        RunConfig(keep_best=True)
    with pytest.raises(ValueError, match="keep_best must be true or false"):
        RunConfig(keep_best=1, eval_every=1)
    with pytest.raises(ValueError, match="holds no best policies"):
        kept.load_policy(KEPT_REACH, which="best")
    with pytest.raises(ValueError, match="which checkpoint must be one of"):
        kept.load_policy(KEPT_REACH, which="first")
