"""From a learner's config to its environment: the run layer builds the env and hands it in.

A config names its environment (`env_name`, `env_overrides`); the learners in `door_rl.algos`
never build one themselves (the pattern of Brax's `train(environment=...)`). This module checks
those fields, builds the single-world env with MuJoCo Warp's shared buffers sized for every
world the run steps, wraps it into the learner's `VecEnv`, and builds learners from configs.

Layer: training. May import door_rl.envs and door_rl.algos.
"""

from __future__ import annotations

from door_rl import envs
from door_rl.algos import ppo
from door_rl.algos.rollout import VecEnv


def check_env_fields(env_name: str, overrides) -> None:
    """Raises ValueError naming an unknown environment, or an EnvConfig field unknown or out of range."""
    if env_name not in envs.names():
        raise ValueError(f"PPOConfig.env_name must be one of {envs.names()}, got {env_name!r}")
    envs.default_config(env_name, **dict(overrides))


def check_config(config) -> None:
    """A learner config's env fields, checked (see `check_env_fields`)."""
    check_env_fields(config.env_name, config.env_overrides)


def make_env(config, num_seeds: int = 1, extra_worlds: int = 0):
    """The single-world environment of a run, with MuJoCo Warp's shared buffers sized for all its worlds."""
    check_config(config)
    overrides = dict(config.env_overrides)
    overrides.setdefault("max_worlds", max(config.num_envs * num_seeds, extra_worlds))
    return envs.make(config.env_name, **overrides)


def vec_env(env, num_envs: int, episode_length: int | None = None) -> VecEnv:
    """`num_envs` worlds of `env` with its time limit and fresh randomized auto-reset."""
    from door_rl.envs.wrappers import make_batched

    reset, step, _ = make_batched(env, num_envs, episode_length)
    return VecEnv(reset=reset, step=step, num_envs=num_envs, observation_size=env.observation_size,
                  action_size=env.action_size, env=env)


def make_learner(config, env=None, **kwargs) -> ppo.Learner:
    """The learner a config describes, over `env` (built from the config when not given)."""
    env = env if env is not None else make_env(config)
    return ppo.make_learner(config, vec_env(env, config.num_envs), **kwargs)


def make_train(config, env=None):
    """A pure `train(key)` for a config (see `door_rl.algos.ppo.make_train`), its env built here when not given."""
    env = env if env is not None else make_env(config)
    return ppo.make_train(config, vec_env(env, config.num_envs))
