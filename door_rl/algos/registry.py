"""The learners by name: `door-rl train --algo NAME` and a run's config.json pick one here.

    config_class("trpo")            -> TRPOConfig (jax-free: the command line builds its options)
    algorithm(config)               -> the on_policy.Algorithm the config's class names
    make_learner(config, vec_env)   -> its Learner (init, iterate, policy)

Every learner shares the rollout, networks, normaliser, GAE, training state and outer loop
(`door_rl.algos.on_policy`, `door_rl.training`); each module adds only its update.

Layer: algos (the learners; may import door_rl.algos and door_rl.validation, no environment).
"""

from __future__ import annotations

from door_rl.algos.config import ImprovedPPOConfig, OnPolicyConfig, PPOConfig, TRPOConfig


# Each learner's `algorithm(config)`, imported when first asked for, so that this module (which the
# command line reads for its options) imports no jax; written out rather than as import strings
# so that a reader, or a tool, can follow `--algo trpo` to TRPO's update.
def _ppo(config):
    from door_rl.algos import ppo

    return ppo.algorithm(config)


def _trpo(config):
    from door_rl.algos import trpo

    return trpo.algorithm(config)


def _improved_ppo(config):
    from door_rl.algos import improved_ppo

    return improved_ppo.algorithm(config)


# name -> (config class, the function that builds its on_policy.Algorithm)
_LEARNERS = {
    "ppo": (PPOConfig, _ppo),
    "trpo": (TRPOConfig, _trpo),
    "improved_ppo": (ImprovedPPOConfig, _improved_ppo),
}


def names() -> list[str]:
    return list(_LEARNERS)


def config_class(name: str) -> type[OnPolicyConfig]:
    if name not in _LEARNERS:
        raise ValueError(f"--algo must be one of {names()}, got {name!r}")
    return _LEARNERS[name][0]


def name_of(config: OnPolicyConfig) -> str:
    for name, (cls, _) in _LEARNERS.items():
        if type(config) is cls:
            return name
    raise ValueError(f"{type(config).__name__} is not a registered learner's config")


def algorithm(config: OnPolicyConfig):
    """The `on_policy.Algorithm` of a config (its module imported on first use)."""
    return _LEARNERS[name_of(config)][1](config)


def make_learner(config: OnPolicyConfig, vec_env, axis_name: str | None = None, num_shards: int = 1):
    from door_rl.algos import on_policy

    return on_policy.make_learner(config, vec_env, algorithm(config), axis_name, num_shards)
