"""Every learner through the command line: `door-rl train --algo NAME` writes a run, a split run
resumed equals the uninterrupted one exactly, `door-rl eval` evaluates it, and a config.json of
format version 1 (PPO's, as every kept policy has) still loads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from door_rl import cli, training
from door_rl.io import checkpoint
from door_rl.training import run_dir

BASE = ["--env", "PointReach", "--num-envs", "16", "--unroll-length", "8", "--total-steps", str(16 * 8 * 3),
        "--policy-hidden", "16", "--value-hidden", "16", "--chunk-iterations", "1", "--checkpoint-every", "1",
        "--eval-episodes", "8", "--tensorboard", "false", "--seeds", "2"]
OWN = {"ppo": ["--num-minibatches", "2", "--update-epochs", "2"],
       "trpo": ["--value-minibatches", "2", "--value-epochs", "2", "--cg-iters", "5"],
       "improved_ppo": ["--num-minibatches", "2", "--update-epochs", "2", "--relabel-share", "0.5", "--relabel-k", "2"]}


def _rows(path):
    import csv

    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in ("wall_s", "perf/sps")} for r in csv.DictReader(f)]


@pytest.mark.parametrize("algo", ["trpo", "improved_ppo"])
def test_a_learner_trains_resumes_exactly_and_evaluates(algo, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    args = ["train", "--algo", algo, *BASE, *OWN[algo]]
    assert cli.main(args + ["--out", "full"]) == 0
    assert cli.main(args + ["--out", "split", "--stop-after-chunks", "1"]) == 0
    assert cli.main(["train", "--resume", "split"]) == 0
    record = json.loads((tmp_path / "split" / "config.json").read_text())
    assert record["format_version"] == 2 and record["algo"] == algo and "learner" in record
    assert _rows(tmp_path / "split" / "metrics.csv") == _rows(tmp_path / "full" / "metrics.csv")
    a, _, _ = checkpoint.restore_latest(tmp_path / "full" / "checkpoints")
    b, _, _ = checkpoint.restore_latest(tmp_path / "split" / "checkpoints")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    header = next(iter(_rows(tmp_path / "full" / "metrics.csv")))
    wanted = {"trpo": ("loss/kl", "loss/backtracks", "loss/xHx", "loss/cg_residual", "loss/explained_variance"),
              "improved_ppo": ("relabel/success_rate", "loss/explained_variance", "loss/relabelled_approx_kl",
                               "loss/relabelled_clip_frac")}[algo]
    assert set(wanted) <= set(header), sorted(header)
    config, _ = training.load_configs(tmp_path / "split")
    assert type(config).__name__ == {"trpo": "TRPOConfig", "improved_ppo": "ImprovedPPOConfig"}[algo]
    assert cli.main(["eval", "split", "--episodes", "8"]) == 0
    result = json.loads((tmp_path / "split" / "eval_8x_seed0.json").read_text())
    assert len(result["per_seed"]) == 2 and result["episodes_per_seed"] == 8


def test_a_version_1_config_still_loads_as_ppo(tmp_path):
    import shutil

    kept = Path(__file__).resolve().parent.parent / "trained" / "door_reach_ppo"
    record = json.loads((kept / "config.json").read_text())
    assert record.get("format_version", 1) == 1 and "ppo" in record  # as kept before version 2
    config, run_config = training.load_configs(kept)
    assert type(config).__name__ == "PPOConfig" and config.env_name == "DoorReach"
    # and a v1 file names no other learner
    shutil.copytree(kept, tmp_path / "v1")
    record["algo"] = "trpo"
    (tmp_path / "v1" / "config.json").write_text(json.dumps(record))
    with pytest.raises(ValueError, match="version 1 config.json holds PPO runs only"):
        training.load_configs(tmp_path / "v1")


def test_the_training_ranges_reach_the_env_and_leave_old_hashes_alone(tmp_path):
    """PPOConfig.randomization_overrides (`door-rl train --randomization-set`): the run's env draws
    from them, an evaluation's ranges go on top, config.json keeps them, and a config without
    them hashes as before (its saved checkpoints still resume)."""
    from door_rl.algos.config import PPOConfig
    from door_rl.training import env_spec, loop

    config = PPOConfig(env_name="DoorReach", num_envs=4, unroll_length=4, num_minibatches=2, total_env_steps=16,
                       randomization_overrides={"grasp_friction": [0.6, 1.8], "door_damping": [1.0, 20.0]})
    d = json.loads(json.dumps(config.to_dict()))
    assert d["randomization_overrides"] == {"door_damping": [1.0, 20.0], "grasp_friction": [0.6, 1.8]}
    assert PPOConfig.from_dict(d) == config
    env = env_spec.make_env(config)
    np.testing.assert_allclose(env.randomization.grasp_friction, [0.6, 1.8])
    np.testing.assert_allclose(env.randomization.door_damping, [1.0, 20.0])
    default = training.make_env(config.replace(randomization_overrides=())).randomization
    np.testing.assert_array_equal(env.randomization.handle_stiffness, default.handle_stiffness)
    at_eval = env_spec.make_env(config, randomization_overrides={"grasp_friction": [0.7, 0.9]}).randomization
    np.testing.assert_allclose(at_eval.grasp_friction, [0.7, 0.9])
    np.testing.assert_allclose(at_eval.door_damping, [1.0, 20.0])
    with pytest.raises(ValueError, match="'stiffness' is not a Randomization field"):
        env_spec.check_config(config.replace(randomization_overrides={"stiffness": [1, 2]}))
    # the hash of a config saved before the field existed
    # (the four-seed TRPO run's config.json and meta.json as trained, tests/data/kept_formats/)
    kept_dir = Path(__file__).resolve().parent / "data" / "kept_formats" / "door_reach_trpo"
    kept = training.load_configs(kept_dir)
    meta = checkpoint.latest_meta(kept_dir / "checkpoints")
    assert run_dir.config_hash(*kept) == meta["config_hash"]
    assert run_dir.config_hash(config, kept[1]) != run_dir.config_hash(config.replace(randomization_overrides=()), kept[1])
