"""Improved PPO's relabelling: substitute goals come from the same episode (and, for "future",
later in time), shapes are fixed, rewards for a substitute goal equal the environment's own for
that goal set directly, and with nothing relabelled the learner is PPO exactly."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl.algos import improved_ppo, on_policy, ppo, registry
from door_rl.algos.config import ImprovedPPOConfig, PPOConfig

# Episodes end after steps 2, 3 and 7 of a 10-step window (the last segment runs past it).
DONE = jnp.array([0, 0, 1, 1, 0, 0, 0, 1, 0, 0], jnp.float32)


def test_segments_of_a_window():
    start, end = improved_ppo.segment_bounds(DONE)
    np.testing.assert_array_equal(start, [0, 0, 0, 3, 4, 4, 4, 4, 8, 8])
    np.testing.assert_array_equal(end, [2, 2, 2, 3, 7, 7, 7, 7, 9, 9])


@pytest.mark.parametrize("strategy", ["future", "final", "episode"])
def test_substitute_goals_come_from_the_same_episode(strategy):
    start, end = improved_ppo.segment_bounds(DONE)
    taus = []
    for seed in range(64):
        tau, cut = improved_ppo.substitute_steps(jax.random.PRNGKey(seed), DONE, strategy)
        tau = np.asarray(tau)
        assert tau.shape == DONE.shape and tau.dtype == np.int32
        assert np.all((tau >= start) & (tau <= end)), (strategy, tau)  # the same segment
        # One substitute per segment: every step of a segment points at the same step.
        for s in np.unique(start):
            assert len(set(tau[np.asarray(start) == s])) == 1
        assert cut == (strategy == "future")
        taus.append(tau)
    taus = np.stack(taus)
    if strategy == "final":
        np.testing.assert_array_equal(taus, np.broadcast_to(end, taus.shape))
    else:  # drawn over the whole segment: every step of the 4-step segment is drawn sometimes
        assert set(taus[:, 4]) == {4, 5, 6, 7}


def test_future_copies_keep_only_steps_at_or_before_their_goal():
    # For "future", a kept step's goal lies in its own future (t <= tau); later steps weigh 0.
    from door_rl.algos.rollout import GoalInterface, Transition

    T, g = DONE.shape[0], 3
    achieved = jnp.arange(T * g, dtype=jnp.float32).reshape(T, g)
    goals = GoalInterface(record=None, reward=lambda a, d, x: -jnp.linalg.norm(a - d),
                          success=lambda a, d, x: jnp.linalg.norm(a - d) < 1e-6,
                          observation=lambda obs, d: obs.at[:g].set(d), terminates_on_success=False)
    tr = Transition(obs=jnp.zeros((T, 5)), action=jnp.zeros((T, 2)), log_prob=jnp.zeros(T), reward=jnp.zeros(T),
                    termination=jnp.zeros(T), truncation=DONE, next_obs=jnp.zeros((T, 5)), episode={},
                    extras={"achieved_goal": achieved})
    for seed in range(16):
        key = jax.random.PRNGKey(seed)
        tau, _ = improved_ppo.substitute_steps(key, DONE, "future")
        out, keep, success = improved_ppo.relabel_world(key, tr, goals, "future")
        t = np.arange(T)
        np.testing.assert_array_equal(np.asarray(keep), (t <= np.asarray(tau)).astype(np.float32))
        np.testing.assert_allclose(np.asarray(out.obs[:, :g]), np.asarray(achieved[tau]))
        # The goal is reached exactly at tau, and the copy ends there (a truncation: bootstrap).
        np.testing.assert_array_equal(np.asarray(success), (t == np.asarray(tau)).astype(np.float32))
        assert np.all(np.asarray(out.truncation)[np.asarray(tau)] == 1.0)
        np.testing.assert_allclose(np.asarray(out.reward),
                                   -np.linalg.norm(np.asarray(achieved) - np.asarray(achieved[tau]), axis=-1), rtol=1e-6)


def test_a_share_of_zero_is_ppo_itself():
    config = ImprovedPPOConfig(env_name="PointReach", num_envs=16, unroll_length=8, num_minibatches=4,
                               total_env_steps=16 * 8 * 2, relabel_share=0.0)
    alg = improved_ppo.algorithm(config)
    assert alg.extend_batch is None and not alg.extra_fields
    assert registry.name_of(config) == "improved_ppo"
    # The defaults are the long-run setting (docs/paper_comparison.md), not PPO's dual clip of 0.
    d = ImprovedPPOConfig()
    assert (d.relabel_share, d.correction, d.dual_clip) == (0.25, "per_decision", 3.0) and PPOConfig().dual_clip == 0.0
    with pytest.raises(ValueError, match="relabel_strategy"):
        ImprovedPPOConfig(relabel_strategy="past")
    with pytest.raises(ValueError, match="correction"):
        ImprovedPPOConfig(correction="magic")


TINY = dict(env_name="PointReach", num_envs=64, unroll_length=16, num_minibatches=4, update_epochs=4,
            learning_rate=1e-3, policy_hidden=(64, 64), value_hidden=(64, 64))


def test_the_reward_for_a_substitute_goal_is_the_envs_own_for_that_goal():
    # Step PointReach with goal g while recording; then step the same worlds with g′ set as their
    # goal directly: compute_reward(achieved, g′, record) must be the env's own reward.
    from door_rl import envs
    from door_rl.training import env_spec

    env = envs.make("PointReach", episode_length=50)
    vec = env_spec.vec_env(env, 8, goals=True)
    s = jax.jit(vec.reset)(jax.random.PRNGKey(0))
    actions = jax.random.uniform(jax.random.PRNGKey(1), (8, 3), minval=-1, maxval=1)
    s1 = jax.jit(vec.step)(s, actions)
    record = s1.info["goal_record"]
    substitute = record["achieved_goal"] + jnp.array([0.02, -0.01, 0.0])
    pure = jax.vmap(vec.goals.reward)(record["achieved_goal"], substitute, record)
    direct_start = s.replace(info={**s.info, "desired_goal": substitute},
                             obs=jax.vmap(env.goal_observation)(s.obs, substitute))
    direct = jax.jit(vec.step)(direct_start, actions)
    np.testing.assert_allclose(np.asarray(pure), np.asarray(direct.reward), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.asarray(jax.vmap(env.goal_observation)(s1.info["final_obs"], substitute)),
                               np.asarray(direct.info["final_obs"]), atol=1e-6)


def test_share_zero_trains_bit_for_bit_like_ppo():
    from door_rl import training

    steps = 16 * 16 * 3
    ppo_cfg = PPOConfig(**{**TINY, "num_envs": 16}, total_env_steps=steps)
    imp_cfg = ImprovedPPOConfig(**{**TINY, "num_envs": 16}, total_env_steps=steps, relabel_share=0.0, dual_clip=0.0)
    key = jax.random.PRNGKey(5)
    a, _ = jax.jit(training.make_train(ppo_cfg))(key)
    b, _ = jax.jit(training.make_train(imp_cfg))(key)
    for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_tiny_improved_ppo_run_learns_to_reach():
    from door_rl import training
    from door_rl.training.evaluate import make_evaluator, summarize

    # Sparse reward (the paper's setting: success only), where relabelling is what helps.
    config = ImprovedPPOConfig(**TINY, total_env_steps=64 * 16 * 50, relabel_share=0.5, relabel_k=2,
                               correction="none", dual_clip=0.0, env_overrides={"sparse_reward": True})
    learner = training.make_learner(config)
    ts0 = jax.jit(learner.init)(jax.random.PRNGKey(0))
    ts, metrics = jax.jit(lambda t: learner.iterate(t, config.num_iterations))(ts0)
    evaluate = make_evaluator(learner.vec_env.env, learner.policy, 256)
    before = summarize(evaluate(ts0.params, ts0.obs_stats, jax.random.PRNGKey(7)))
    after = summarize(evaluate(ts.params, ts.obs_stats, jax.random.PRNGKey(7)))
    assert before["eval/success_rate"] < 0.1
    assert after["eval/success_rate"] > 0.5, (before, after)
    # Relabelled steps succeed for their substitute goals from the first iteration on (each
    # "future" copy reaches its goal at its last kept step), while the collected sparse reward
    # starts near zero: that is what makes the reward dense. Measured: 0.15 in the first
    # iterations, 0.24 over the run (a share of kept steps, about one per copy).
    assert float(np.asarray(metrics["relabel/success_rate"])[0]) > 0.1


def test_the_one_step_clip_reading_keeps_the_collected_probability_as_the_ratios_denominator():
    # "No correction" read two ways: the copies' old log-probabilities recomputed under g′ ("none"),
    # or the collected π_old(a|s,g) kept, so PPO's clip bounds π_θ(a|s,g′) / π_old(a|s,g).
    from door_rl.algos import improved_ppo, on_policy, ppo
    from door_rl.algos.rollout import GoalInterface, Transition

    T, B, g = 4, 2, 3
    goals = GoalInterface(record=None, reward=lambda a, d, x: -jnp.linalg.norm(a - d),
                          success=lambda a, d, x: jnp.linalg.norm(a - d) < 0.01,
                          observation=lambda o, d: o.at[..., :g].set(d), terminates_on_success=True)
    k = jax.random.split(jax.random.PRNGKey(0), 4)
    tr = Transition(obs=jax.random.normal(k[0], (T, B, 5)), action=jax.random.normal(k[1], (T, B, 2)),
                    log_prob=jnp.full((T, B), -7.0), reward=jnp.zeros((T, B)), termination=jnp.zeros((T, B)),
                    truncation=jnp.zeros((T, B)), next_obs=jax.random.normal(k[2], (T, B, 5)), episode={},
                    extras={"achieved_goal": jax.random.normal(k[3], (T, B, g))})
    seen = {}
    for correction in ("none", "one_step_clip"):
        config = ImprovedPPOConfig(**TINY, total_env_steps=10_000, relabel_share=1.0, relabel_k=1,
                                   correction=correction)
        config = config.replace(num_envs=B)
        net = ppo.make_network(config, 5, 2)
        params = net.init(jax.random.PRNGKey(1), 5)
        ctx = on_policy.Context(config=config, net=net, sharding=on_policy.Sharding(None, 1), norm=lambda s, o: o,
                                make_batch=lambda p, s, t: {"log_prob": t.log_prob}, goals=goals)
        batch, _, _ = improved_ppo.make_extend_batch(config)(ctx, params, None, tr, jax.random.PRNGKey(2), None)
        seen[correction] = np.asarray(batch["log_prob"])
    np.testing.assert_array_equal(seen["one_step_clip"], -7.0)  # the collected π_old(a|s,g)
    assert np.all(seen["none"] != -7.0)  # recomputed under g′ with the old parameters
