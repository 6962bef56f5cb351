"""The training layer: the chunked run loop over vmapped seeds (`loop`), its configuration
(`config.RunConfig`), the run folder's config.json (`run_dir`), the environment a config names (`env_spec`), atomic checkpoints
(`checkpoint`), the device mesh (`parallel`), evaluation (`evaluate`, `episode_stats`), logs
and plots (`run_log`, `plotting`) and kept policies (`kept`).

    from door_rl import training
    summary = training.train(PPOConfig(env_name="DoorReach"), training.RunConfig(seeds=4), "runs/reach")

The names below load their modules on first use, so `door_rl.training.config` (what the
command line needs for its options) imports no jax.

Layer: training. May import door_rl.algos, door_rl.envs, door_rl.robot, door_rl.expert and
door_rl.validation; the learners never import it.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "RunConfig": "config", "Trainer": "loop", "train": "loop", "run": "loop", "resume": "loop", "evaluate_run": "loop",
    "load_configs": "run_dir", "run_env_fields": "run_dir", "seed_keys": "run_dir", "CONFIG_FILE": "loop",
    "load_policy": "kept", "policy_functions": "kept", "keep_policy": "kept", "make_learner": "env_spec",
    "make_env": "env_spec", "make_train": "env_spec",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
