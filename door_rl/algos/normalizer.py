"""Running observation normalisation: mean and variance merged batch by batch (Chan et al.).

A pytree, so it lives in the training state, is checkpointed with it and can be averaged across
devices (merge the per-device moments).

Layer: algos (the learners; may import door_rl.algos and door_rl.validation, no environment).
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

CLIP = 10.0  # normalised observations are clipped to ±CLIP standard deviations


@struct.dataclass
class RunningStats:
    count: jnp.ndarray  # [] number of observations merged (float32)
    mean: jnp.ndarray  # [obs]
    m2: jnp.ndarray  # [obs] sum of squared deviations from the mean


def init(observation_size: int) -> RunningStats:
    return RunningStats(jnp.zeros(()), jnp.zeros(observation_size), jnp.zeros(observation_size))


def batch_moments(x):
    """(count, mean, m2) of a batch [..., obs], reduced over all leading axes."""
    flat = x.reshape(-1, x.shape[-1])
    n = jnp.asarray(flat.shape[0], jnp.float32)
    mean = jnp.mean(flat, axis=0)
    m2 = jnp.sum((flat - mean) ** 2, axis=0)
    return n, mean, m2


def merge(stats: RunningStats, count, mean, m2) -> RunningStats:
    """Stats of the union of what `stats` saw and a batch with moments (count, mean, m2)."""
    total = stats.count + count
    delta = mean - stats.mean
    new_mean = stats.mean + delta * count / total
    new_m2 = stats.m2 + m2 + delta**2 * stats.count * count / total
    return RunningStats(total, new_mean, new_m2)


def update(stats: RunningStats, x) -> RunningStats:
    return merge(stats, *batch_moments(x))


def std(stats: RunningStats):
    var = jnp.where(stats.count > 1, stats.m2 / jnp.maximum(stats.count - 1, 1.0), 1.0)
    return jnp.sqrt(jnp.maximum(var, 1e-8))


def normalize(stats: RunningStats, obs):
    """(obs - mean) / std, clipped; the identity before any data was seen."""
    z = (obs - stats.mean) / std(stats)
    return jnp.where(stats.count > 0, jnp.clip(z, -CLIP, CLIP), obs)
