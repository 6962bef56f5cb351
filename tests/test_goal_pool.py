"""Improved PPO's goal pool across iterations (`ImprovedPPOConfig.pool`): "batch" leaves the
learner, its state and its config hash as they were; "ring" keeps achieved goals across
iterations in the training state (filled, then wrapping), draws substitute goals only from
filled entries, resumes exactly, and learns a sparse-reward PointReach."""

from __future__ import annotations

import csv

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl import training
from door_rl.algos import improved_ppo
from door_rl.algos.config import ImprovedPPOConfig
from door_rl.io import checkpoint
from door_rl.training import loop, run_dir
from door_rl.training.config import RunConfig

# test_learners_cli.py's improved PPO shapes (16 worlds x 8 steps, 16-wide networks).
SMALL = dict(env_name="PointReach", num_envs=16, unroll_length=8, num_minibatches=2, update_epochs=2,
             policy_hidden=(16, 16), value_hidden=(16, 16), relabel_share=0.5, relabel_k=2)


def test_pool_fields_are_validated_naming_the_field_and_range():
    with pytest.raises(ValueError, match=r"ImprovedPPOConfig\.pool_size must be an integer in \[1, 1048576\], got 0"):
        ImprovedPPOConfig(pool_size=0)
    with pytest.raises(ValueError, match=r"ImprovedPPOConfig\.pool_size must be an integer in \[1, 1048576\]"):
        ImprovedPPOConfig(pool_size=(1 << 20) + 1)
    with pytest.raises(ValueError, match=r"ImprovedPPOConfig\.pool must be one of \['batch', 'ring'\], got 'heap'"):
        ImprovedPPOConfig(pool="heap")
    ring = ImprovedPPOConfig(pool="ring", pool_size=1 << 20)
    assert ImprovedPPOConfig.from_dict(ring.to_dict()) == ring and ring.to_dict()["pool"] == "ring"


# What the learner gave before the pool existed (the same config, key and two iterations, run on
# the code of 2026-12-25 without it, at the test suite's XLA settings; conftest.py): pool "batch"
# must give them still. The relative tolerance covers another CPU's rounding, not a change of
# draws or of what is computed (which moves these by far more).
# (The whole state after the two iterations was compared there too: the same bytes, every leaf.)
BEFORE_POOL = {"hash": "e9ef35a6cca85997", "hash_default": "f1291db4ce823f57", "params_abs_sum": 208.4532032237621,
               "relabel/success_rate": [0.3137255012989044, 0.24242424964904785],
               "loss/value": [14.908864974975586, 14.866297721862793],
               "train/reward_mean": [-0.6773893237113953, -0.6883381009101868]}


def test_pool_batch_is_the_learner_and_state_of_before():
    config = ImprovedPPOConfig(**SMALL, total_env_steps=16 * 8 * 2)
    assert config.pool == "batch"
    # The hash leaves the fields out at their defaults (run_dir.FIELDS_ADDED_LATER): saved runs
    # still resume; a config.json saved before the fields loads with them at their defaults.
    old = {k: v for k, v in config.to_dict().items() if k not in ("pool", "pool_size")}
    assert ImprovedPPOConfig.from_dict(old) == config == ImprovedPPOConfig.from_dict(config.to_dict())
    assert run_dir.config_hash(config, RunConfig(seeds=2)) == BEFORE_POOL["hash"]
    assert run_dir.config_hash(ImprovedPPOConfig(), RunConfig()) == BEFORE_POOL["hash_default"]
    learner = training.make_learner(config)
    assert learner.algorithm.init_state is None
    ts0 = jax.jit(learner.init)(jax.random.PRNGKey(3))
    assert ts0.algo_state is None
    assert not any(k.startswith("algo_state") for k in checkpoint.flatten(ts0))
    ts, m = jax.jit(lambda t: learner.iterate(t, 2))(ts0)
    assert "relabel/pool_fill" not in m
    abs_sum = sum(float(np.abs(np.asarray(x, np.float64)).sum()) for x in jax.tree_util.tree_leaves(ts.params))
    np.testing.assert_allclose(abs_sum, BEFORE_POOL["params_abs_sum"], rtol=1e-5)
    for k in ("relabel/success_rate", "loss/value", "train/reward_mean"):
        np.testing.assert_allclose(np.asarray(m[k]), BEFORE_POOL[k], rtol=1e-4, atol=1e-7, err_msg=k)


def test_substitute_goals_come_only_from_filled_entries():
    # A pool of 8 slots of which 3 are filled; the others hold a goal no draw may return.
    goals = jnp.full((8, 3), 99.0).at[:3].set(jnp.arange(9.0).reshape(3, 3))
    pool = {"goals": goals, "write": jnp.int32(3), "count": jnp.int32(3)}
    done = jnp.array([0, 0, 1, 1, 0, 0, 0, 1, 0, 0], jnp.float32)
    start, _ = improved_ppo.segment_bounds(done)
    drawn = np.stack([np.asarray(improved_ppo.draw_from_pool(jax.random.PRNGKey(s), pool, start)) for s in range(64)])
    assert drawn.shape == (64, 10, 3) and np.all(drawn < 99.0)
    for s in np.unique(start):  # one goal per segment
        assert np.all(drawn[:, np.asarray(start) == s] == drawn[:, [int(s)]])
    assert {tuple(g) for g in drawn[:, 0]} == {tuple(g) for g in np.asarray(goals[:3])}  # every filled entry drawn
    # Writes wrap over the oldest entries: 6 goals from slot 5 go to 5, 6, 7, 0, 1, 2.
    new = jnp.arange(18.0).reshape(6, 3) + 100
    after = improved_ppo.write_pool({**pool, "write": jnp.int32(5), "count": jnp.int32(5)}, new)
    np.testing.assert_array_equal(np.asarray(after["goals"])[[5, 6, 7, 0, 1, 2]], np.asarray(new))
    np.testing.assert_array_equal(np.asarray(after["goals"])[3:5], np.asarray(goals[3:5]))
    assert int(after["write"]) == 3 and int(after["count"]) == 8


RING = ImprovedPPOConfig(**SMALL, total_env_steps=16 * 8 * 6, pool="ring", pool_size=40)
RING_RUN = RunConfig(seeds=2, chunk_iterations=1, checkpoint_every=1, keep_checkpoints=10, eval_episodes=8,
                     tensorboard=False)


def _rows(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in ("wall_s", "perf/sps")} for r in csv.DictReader(f)]


def test_the_ring_keeps_goals_across_iterations_and_resumes_exactly(tmp_path):
    trainer = loop.Trainer(RING, RING_RUN)  # one compiled chunk for the three runs below
    quiet = dict(log=lambda m: None, trainer=trainer)
    loop.train(RING, RING_RUN, tmp_path / "whole", **quiet)
    loop.train(RING, RING_RUN, tmp_path / "split", stop_after_chunks=3, **quiet)
    loop.train(RING, RING_RUN, tmp_path / "split", resume=True, **quiet)

    # 16 worlds write one goal each per iteration into 40 slots: filled 16, 32, then 40; the
    # write index wraps at 40 (48 -> 8, ...).
    ck = tmp_path / "whole" / "checkpoints"
    assert checkpoint.list_steps(ck) == [1, 2, 3, 4, 5, 6]
    pools = [checkpoint.read(ck / checkpoint.step_dir_name(i))[0] for i in range(1, 7)]
    assert [p["algo_state.goals"].shape for p in pools] == [(2, 40, 3)] * 6
    np.testing.assert_array_equal([p["algo_state.count"] for p in pools], [[n, n] for n in (16, 32, 40, 40, 40, 40)])
    np.testing.assert_array_equal([p["algo_state.write"] for p in pools], [[n, n] for n in (16, 32, 8, 24, 0, 16)])
    g = [p["algo_state.goals"] for p in pools]
    assert np.all(np.isfinite(g[-1])) and np.all(g[0][:, 16:] == 0) and not np.any(np.all(g[0][:, :16] == 0, -1))
    # Goals written in earlier iterations stay until the ring comes round to them.
    np.testing.assert_array_equal(g[1][:, :16], g[0][:, :16])  # iteration 1's, kept in iteration 2
    np.testing.assert_array_equal(g[2][:, 8:32], g[1][:, 8:32])  # iterations 1 and 2's, in iteration 3
    assert not np.array_equal(g[2][:, :8], g[1][:, :8])  # iteration 3 wrapped over slots 0..7
    assert not np.array_equal(g[0][0], g[0][1])  # each seed its own pool
    rows = [r for r in _rows(tmp_path / "whole" / "metrics.csv") if r.get("relabel/pool_fill")]
    fill = [[float(r["relabel/pool_fill"]) for r in rows if r["seed"] == s] for s in ("0", "1")]
    np.testing.assert_allclose(fill, [[0.4, 0.8, 1.0, 1.0, 1.0, 1.0]] * 2)
    assert all(0.0 <= float(r["relabel/success_rate"]) <= 1.0 for r in rows)

    # The run split after 3 chunks and resumed ends exactly as the whole one: pool included.
    assert _rows(tmp_path / "split" / "metrics.csv") == _rows(tmp_path / "whole" / "metrics.csv")
    a, _, _ = checkpoint.restore_latest(ck)
    b, _, _ = checkpoint.restore_latest(tmp_path / "split" / "checkpoints")
    assert a.keys() == b.keys() and {"algo_state.goals", "algo_state.write", "algo_state.count"} <= a.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_a_tiny_sparse_reward_run_with_the_ring_learns_to_reach():
    from door_rl.training.evaluate import make_evaluator, summarize

    # test_improved_ppo.py's sparse PointReach run (its shapes and settings), with the ring pool.
    # Measured on this workplace's CPU (2026-12-25), evaluation success after the 50 iterations
    # from keys 0, 1, 2: 0.21, 0.16, 0.09 with the ring; 1.0 each with pool "batch"; 0.035, 0.008,
    # 0.012 with nothing relabelled. A goal drawn from the pool seldom lies on the copy's own path
    # (0.1 % of its steps succeed, against 25 % with "batch"), so the ring's signal is far weaker.
    config = ImprovedPPOConfig(env_name="PointReach", num_envs=64, unroll_length=16, num_minibatches=4,
                               update_epochs=4, learning_rate=1e-3, policy_hidden=(64, 64), value_hidden=(64, 64),
                               total_env_steps=64 * 16 * 50, relabel_share=0.5, relabel_k=2, correction="none",
                               dual_clip=0.0, env_overrides={"sparse_reward": True}, pool="ring", pool_size=1024)
    learner = training.make_learner(config)
    ts0 = jax.jit(learner.init)(jax.random.PRNGKey(0))
    ts, metrics = jax.jit(lambda t: learner.iterate(t, config.num_iterations))(ts0)
    evaluate = make_evaluator(learner.vec_env.env, learner.policy, 256)
    before = summarize(evaluate(ts0.params, ts0.obs_stats, jax.random.PRNGKey(7)))
    after = summarize(evaluate(ts.params, ts.obs_stats, jax.random.PRNGKey(7)))
    assert before["eval/success_rate"] < 0.1
    assert after["eval/success_rate"] > 0.1, (before, after)
    assert float(np.sum(np.asarray(metrics["relabel/success_rate"]))) > 0.0  # reported, and some copies succeed
    fill = np.asarray(metrics["relabel/pool_fill"])
    np.testing.assert_allclose(fill[:3], [64 / 1024, 128 / 1024, 192 / 1024])
    assert fill[-1] == 1.0
