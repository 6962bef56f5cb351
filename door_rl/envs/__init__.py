"""The environments, registered by name: `make("DoorReach")`, `make("DoorOpen")` (MJX), and
`make("PointReach")`, a physics-free goal-reaching point for testing learners quickly.

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import dataclasses

from door_rl.envs.config import EnvConfig, Randomization, RewardScales, StartCurriculum

_DEFAULT_EPISODE_LENGTH = {"DoorReach": 200, "DoorOpen": 500, "PointReach": 50}
# Defaults that differ from EnvConfig's per task (PointReach has no fingers to close: a looser target).
_DEFAULT_OVERRIDES = {"PointReach": {"success_distance_m": 0.05}}


def _registry():
    from door_rl.envs.point_reach import PointReach
    from door_rl.envs.tasks import DoorOpen, DoorReach

    return {"DoorReach": DoorReach, "DoorOpen": DoorOpen, "PointReach": PointReach}


def names() -> tuple[str, ...]:
    return tuple(_DEFAULT_EPISODE_LENGTH)


def default_config(name: str, **overrides) -> EnvConfig:
    """The task's default `EnvConfig`, with fields overridden by keyword."""
    if name not in _DEFAULT_EPISODE_LENGTH:
        raise ValueError(f"unknown environment {name!r}; known: {', '.join(names())}")
    fields = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown EnvConfig field(s) {unknown}; known: {sorted(fields)}")
    base = {"episode_length": _DEFAULT_EPISODE_LENGTH[name], **_DEFAULT_OVERRIDES.get(name, {})}
    base.update(overrides)
    return EnvConfig(**base)


def make(name: str, config: EnvConfig | None = None, randomization: Randomization | None = None,
         reward_scales: RewardScales | None = None, **overrides):
    """Builds a task by name. Keyword overrides go into its default `EnvConfig`."""
    if config is not None and overrides:
        raise ValueError("pass either config or keyword overrides, not both")
    config = config if config is not None else default_config(name, **overrides)
    if name not in _DEFAULT_EPISODE_LENGTH:
        raise ValueError(f"unknown environment {name!r}; known: {', '.join(names())}")
    return _registry()[name](config, randomization, reward_scales)


__all__ = ["EnvConfig", "Randomization", "RewardScales", "StartCurriculum", "make", "default_config", "names"]
