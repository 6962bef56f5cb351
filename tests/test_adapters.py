"""Our envs under Brax's own wrappers and PPO trainer, and under Gymnasium's env checker."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl import compat, envs


def test_brax_ppo_trainer_runs_on_door_reach():
    # Brax's trainer is a comparison, not a dependency of training (docs/versions.md, "Brax"):
    # where it stops importing this test says so and the core goes on (tests/test_brax_optional.py).
    ppo = pytest.importorskip("brax.training.agents.ppo.train", reason="brax.training does not import here")

    # brax 0.14's PPO trainer calls jax.device_put_replicated, which jax >= 0.10 lacks.
    compat.ensure_brax_compat()

    env = envs.make("DoorReach", impl="warp", max_worlds=8)
    # Brax's training-episode metrics instead of its evaluator (which would compile a second
    # rollout of the env): the finished training episodes' sums, reported through progress_fn.
    seen = {}
    make_inference, params, _ = ppo.train(
        environment=env, num_timesteps=320, episode_length=10, num_envs=8, batch_size=8, num_minibatches=2,
        unroll_length=5, num_updates_per_batch=1, num_evals=1, learning_rate=3e-4, seed=0,
        normalize_observations=True, run_evals=False, log_training_metrics=True, training_metrics_steps=40,
        progress_fn=lambda step, metrics: seen.update(metrics),
    )
    assert np.isfinite(seen["episode/sum_reward"]) and seen["episode/length"] == 10
    # Our named reward terms come through Brax's episode metrics.
    assert "episode/reward/distance" in seen and np.isfinite(seen["episode/reward/distance"])
    policy = make_inference(params, deterministic=True)
    action, _ = policy(jnp.zeros(env.observation_size), jax.random.PRNGKey(0))
    assert action.shape == (env.action_size,)


def test_gymnasium_adapter_passes_env_checker():
    from gymnasium.utils.env_checker import check_env

    from door_rl.envs.gym_adapter import GymDoorEnv

    env = envs.make("DoorReach", impl="warp", max_worlds=1, episode_length=3)
    g = GymDoorEnv(env)
    check_env(g, skip_render_check=True)
    # The spaces have the env's sizes: actions in [-1, 1] (the range the env clips to), observations unbounded.
    assert g.observation_space.shape == (env.observation_size,) and g.observation_space.dtype == np.float32
    assert np.all(g.observation_space.low == -np.inf) and np.all(g.observation_space.high == np.inf)
    assert g.action_space.shape == (env.action_size,) == (7,) and g.action_space.dtype == np.float32
    assert np.all(g.action_space.low == -1.0) and np.all(g.action_space.high == 1.0)
    # Reset and steps are the env's own for the same seed and actions: reset(seed=s) draws the world
    # with the key PRNGKey(s) split once (the adapter's seeding), each step is env.step of the action.
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    obs, info = g.reset(seed=3)
    ref = reset(jax.random.split(jax.random.PRNGKey(3))[1])
    np.testing.assert_array_equal(obs, np.asarray(ref.obs))
    np.testing.assert_array_equal(info["desired_goal"], np.asarray(ref.info["desired_goal"]))
    assert not np.array_equal(g.reset(seed=4)[0], obs)  # another seed, another door
    np.testing.assert_array_equal(g.reset(seed=3)[0], obs)
    g.action_space.seed(0)
    for t in range(1, 4):
        a = g.action_space.sample()
        obs, reward, terminated, truncated, info = g.step(a)
        ref = step(ref, jnp.asarray(a))
        assert obs.dtype == np.float32 and obs.shape == g.observation_space.shape
        np.testing.assert_array_equal(obs, np.asarray(ref.obs))
        assert type(reward) is float and reward == float(ref.reward)
        assert info["reward/distance"] == float(ref.metrics["reward/distance"])
        np.testing.assert_array_equal(info["achieved_goal"], np.asarray(ref.info["achieved_goal"]))
        assert terminated is (float(ref.done) > 0.5) is False  # no success in 3 random steps: the time limit ends it
        assert truncated is (t == 3)
    with pytest.raises(ValueError, match="action must have shape"):
        g.step(np.zeros(3))
