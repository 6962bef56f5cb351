"""From a learner's config to its environment: the run layer builds the env and hands it in.

A config names its environment (`env_name`, `env_overrides`); the learners in `door_rl.algos`
never build one themselves (the pattern of Brax's `train(environment=...)`). This module checks
those fields, builds the single-world env with MuJoCo Warp's shared buffers sized for every
world the run steps, wraps it into the learner's `VecEnv`, and builds learners from configs.

Layer: training. May import door_rl.envs and door_rl.algos.
"""

from __future__ import annotations

from door_rl import envs
from door_rl.algos import on_policy, registry
from door_rl.algos.rollout import GoalInterface, VecEnv
from door_rl.envs.config import ENV_FIELDS_ADDED_LATER  # noqa: F401 (the run layer reads it from here)


def check_env_fields(env_name: str, overrides) -> None:
    """Raises ValueError naming an unknown environment, or an EnvConfig field unknown or out of range."""
    if env_name not in envs.names():
        raise ValueError(f"PPOConfig.env_name must be one of {envs.names()}, got {env_name!r}")
    envs.default_config(env_name, **dict(overrides))


def reward_scales(env_name: str, overrides):
    """The env's `RewardScales` with `overrides` ({field: weight}) applied, or None for none;
    a ValueError names an unknown field or a weight that is not a finite number in [-1e4, 1e4]."""
    import math

    import jax.numpy as jnp

    from door_rl.envs.config import RewardScales

    overrides = dict(overrides)
    if not overrides:
        return None
    known = [f for f in RewardScales.__dataclass_fields__]
    for name, value in overrides.items():
        if name not in known:
            raise ValueError(f"reward_overrides: {name!r} is not a RewardScales field (known: {', '.join(known)})")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or abs(value) > 1e4:
            raise ValueError(f"reward_overrides.{name} must be a finite number in [-1e4, 1e4], got {value!r}")
    return RewardScales(**{k: jnp.asarray(float(v)) for k, v in overrides.items()})


def check_config(config) -> None:
    """A learner config's env fields and reward weights, checked (see `check_env_fields`)."""
    check_env_fields(config.env_name, config.env_overrides)
    reward_scales(config.env_name, getattr(config, "reward_overrides", ()))
    randomization(training_ranges(config))


def randomization(overrides) -> "envs.Randomization | None":
    """The default `Randomization` (the episode draws' ranges) with `overrides` ({field: [lo, hi]},
    or a number for `right_hinge_probability` and `arm_start_noise_rad`) applied, or None for
    none; a ValueError names an unknown field or a range outside what the models support
    (`config.RANDOMIZATION_LIMITS`). For evaluating a policy on doors it was not trained on."""
    import dataclasses

    import jax.numpy as jnp

    from door_rl.envs.config import Randomization, check_randomization

    overrides = dict(overrides or {})
    if not overrides:
        return None
    known = [f.name for f in dataclasses.fields(Randomization)]
    values = {}
    for name, value in overrides.items():
        if name not in known:
            raise ValueError(f"randomization: {name!r} is not a Randomization field (known: {', '.join(known)})")
        try:
            values[name] = jnp.asarray(value, dtype=jnp.float32)
        except (TypeError, ValueError):
            raise ValueError(f"randomization.{name} must be a number or [lo, hi], got {value!r}") from None
    r = Randomization(**values)
    check_randomization(r)
    return r


def training_ranges(config) -> dict:
    """The episode draws' ranges a config trains on that differ from the env's defaults ({field: value})."""
    return dict(getattr(config, "randomization_overrides", ()))


def make_env(config, num_seeds: int = 1, extra_worlds: int = 0, randomization_overrides=None):
    """The single-world environment of a run, with MuJoCo Warp's shared buffers sized for all its
    worlds, drawing its episodes from the config's ranges (`randomization_overrides` of the
    learner config) with `randomization_overrides` here on top (an evaluation on other doors; see
    `randomization`)."""
    check_config(config)
    overrides = dict(config.env_overrides)
    overrides.setdefault("max_worlds", max(config.num_envs * num_seeds, extra_worlds))
    scales = reward_scales(config.env_name, getattr(config, "reward_overrides", ()))
    ranges = {**training_ranges(config), **dict(randomization_overrides or {})}
    return envs.make(config.env_name, config=envs.default_config(config.env_name, **overrides),
                     randomization=randomization(ranges), reward_scales=scales)


def goal_interface(env) -> GoalInterface | None:
    """The environment's pure goal functions as a learner takes them, or None if it has none."""
    if not all(hasattr(env, name) for name in ("goal_record", "compute_reward", "goal_success", "goal_observation")):
        return None
    return GoalInterface(record=env.goal_record, reward=env.compute_reward, success=env.goal_success,
                         observation=env.goal_observation,
                         terminates_on_success=bool(getattr(env.config, "terminate_on_success", False)))


def vec_env(env, num_envs: int, episode_length: int | None = None, goals: bool = False) -> VecEnv:
    """`num_envs` worlds of `env` with its time limit and fresh randomized auto-reset (its
    `refresh` redraws the next starts, per `env.config.reset_refresh`); with `goals`, each step
    also keeps the env's goal record (what relabelling needs)."""
    from door_rl.envs.wrappers import make_batched

    interface = goal_interface(env) if goals else None
    if goals and interface is None:
        raise ValueError(f"{type(env).__name__} has no goal interface (goal_record, compute_reward, goal_success, "
                         "goal_observation): goal relabelling needs one (DoorReach and PointReach have it)")
    if goals and (getattr(env, "observation_perturbed", False) or getattr(env.config, "obs_latency_steps", 0)
                  or getattr(env.config, "act_latency_steps", 0)):
        raise ValueError("goal relabelling rebuilds a step's observation from the true goal and state: "
                         "EnvConfig.obs_* and act_latency_steps must be 0 (no observation perturbation) for it")
    if goals and getattr(env.config, "observe_as_right_hinged", False):
        raise ValueError("goal relabelling needs the world-frame observation: EnvConfig.observe_as_right_hinged must "
                         "be false")
    batched = make_batched(env, num_envs, episode_length, goal_record=env.goal_record if goals else None)
    return VecEnv(reset=batched.reset, step=batched.step, num_envs=num_envs, observation_size=env.observation_size,
                  action_size=env.action_size, env=env, goals=interface, refresh=batched.refresh)


def make_learner(config, env=None, **kwargs) -> on_policy.Learner:
    """The learner a config describes (its class names the algorithm), over `env` (built from the
    config when not given)."""
    env = env if env is not None else make_env(config)
    algorithm = registry.algorithm(config)
    return on_policy.make_learner(config, vec_env(env, config.num_envs, goals=algorithm.extra_fields), algorithm,
                                  **kwargs)


def make_train(config, env=None):
    """A pure `train(key) -> (TrainState, metrics)` for a config, its env built here when not given."""
    learner = make_learner(config, env)

    def train(key):
        return learner.iterate(learner.init(key), config.num_iterations)

    return train
