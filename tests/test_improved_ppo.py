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
    with pytest.raises(ValueError, match="relabel_strategy"):
        ImprovedPPOConfig(relabel_strategy="past")
    with pytest.raises(ValueError, match="correction"):
        ImprovedPPOConfig(correction="magic")
