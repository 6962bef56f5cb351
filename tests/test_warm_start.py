"""`RunConfig.init_from` (`door-rl train --init-from`): a run that starts from another run's
policy, value function and normaliser; what must match, checked before anything runs."""

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from door_rl.algos.config import PPOConfig
from door_rl.training import kept, loop, run_dir
from door_rl.training.config import RunConfig

CONFIG = PPOConfig(env_name="PointReach", num_envs=16, unroll_length=8, num_minibatches=2, update_epochs=2,
                   policy_hidden=(16, 16), value_hidden=(16, 16), total_env_steps=16 * 8 * 2)
KEPT_REACH = Path(__file__).resolve().parents[1] / "trained" / "door_reach_ppo"


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    out = tmp_path_factory.mktemp("source") / "run"
    loop.train(CONFIG, RunConfig(seeds=2, eval_episodes=8, tensorboard=False), out, log=lambda m: None)
    return out


def test_the_fine_tuned_run_starts_from_the_source_and_is_another_run(source, tmp_path):
    run_config = RunConfig(seeds=3, eval_episodes=8, tensorboard=False, init_from=str(source))
    trainer = loop.Trainer(CONFIG, run_config)
    ts = trainer.fresh_state()
    _, _, params, stats, _, _ = kept.load_policy(source)
    for a, b in zip(jax.tree_util.tree_leaves((params, stats)), jax.tree_util.tree_leaves((ts.params, ts.obs_stats))):
        np.testing.assert_array_equal(np.asarray(a)[[0, 1, 0]], np.asarray(b))  # seed k <- source seed k mod 2
    assert run_dir.config_hash(CONFIG, run_config) != run_dir.config_hash(CONFIG, RunConfig(seeds=3))
    out = tmp_path / "tuned"
    loop.train(CONFIG, run_config, out, trainer=trainer, log=lambda m: None)
    assert json.loads((out / "config.json").read_text())["run"]["init_from"] == str(source)


def test_a_source_that_does_not_fit_is_refused_before_anything_is_written(source, tmp_path):
    wider = dataclasses.replace(CONFIG, policy_hidden=(32, 32))
    with pytest.raises(ValueError, match=r"init_from .*networks differ.*\(16,\) there, \(32,\) here"):
        loop.train(wider, RunConfig(init_from=str(source), tensorboard=False), tmp_path / "a", log=lambda m: None)
    with pytest.raises(ValueError, match="init_from .*trained on DoorReach, this run is PointReach"):
        loop.train(CONFIG, RunConfig(init_from=str(KEPT_REACH), tensorboard=False), tmp_path / "b",
                 log=lambda m: None)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    with pytest.raises(ValueError, match="RunConfig.init_from"):
        RunConfig(init_from=3)


def test_fresh_std_takes_everything_from_the_source_but_the_action_noise(source):
    fresh = dataclasses.replace(CONFIG, init_log_std=-1.5)
    run_config = RunConfig(seeds=2, tensorboard=False, init_from=str(source), init_from_fresh_std=True)
    ts = loop.Trainer(fresh, run_config).fresh_state()
    _, _, params, _, _, _ = kept.load_policy(source)
    for path, a in jax.tree_util.tree_leaves_with_path(ts.params):
        if loop._is_log_std(path):
            np.testing.assert_array_equal(np.asarray(a), -1.5)
        else:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(_leaf(params, path)))
    assert run_dir.config_hash(fresh, run_config) != run_dir.config_hash(
        fresh, dataclasses.replace(run_config, init_from_fresh_std=False))
    with pytest.raises(ValueError, match="init_from_fresh_std needs RunConfig.init_from"):
        RunConfig(init_from_fresh_std=True)


def _leaf(tree, path):
    for k in path:
        tree = tree[k.key]
    return tree
