"""Our envs under Brax's own wrappers and PPO trainer, and under Gymnasium's env checker."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl import compat, envs


def test_brax_ppo_trainer_runs_on_door_reach():
    from brax.training.agents.ppo import train as ppo

    # brax 0.14's PPO trainer calls jax.device_put_replicated, which jax >= 0.10 lacks.
    compat.ensure_brax_compat()

    env = envs.make("DoorReach", impl="warp", max_worlds=8)
    make_inference, params, metrics = ppo.train(
        environment=env, num_timesteps=320, episode_length=10, num_envs=8, batch_size=8, num_minibatches=2,
        unroll_length=5, num_updates_per_batch=1, num_evals=2, learning_rate=3e-4, seed=0,
        normalize_observations=True, num_eval_envs=8,
    )
    assert np.isfinite(metrics["eval/episode_reward"])
    # Our named reward terms come through Brax's eval metrics.
    assert "eval/episode_reward/distance" in metrics
    policy = make_inference(params, deterministic=True)
    action, _ = policy(jnp.zeros(env.observation_size), jax.random.PRNGKey(0))
    assert action.shape == (env.action_size,)


def test_gymnasium_adapter_passes_env_checker():
    from gymnasium.utils.env_checker import check_env

    from door_rl.envs.gym_adapter import GymDoorEnv

    g = GymDoorEnv(envs.make("DoorReach", impl="warp", max_worlds=1, episode_length=5))
    check_env(g, skip_render_check=True)
    obs, _ = g.reset(seed=3)
    obs2, _ = g.reset(seed=3)
    np.testing.assert_array_equal(obs, obs2)
    truncated = False
    for _ in range(5):
        obs, reward, terminated, truncated, info = g.step(g.action_space.sample())
    assert truncated and obs.shape == g.observation_space.shape
    with pytest.raises(ValueError, match="action must have shape"):
        g.step(np.zeros(3))
