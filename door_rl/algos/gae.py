"""Generalised advantage estimation with truncation and termination kept apart.

A terminated step (success, failure) has no future: its target is the reward alone. A truncated
step (time limit) does: it bootstraps from the value of the true next observation (the one the
episode reached, before the reset). Both end the trace of the next episode's advantages.

Layer: algos (the learners; may import door_rl.algos and door_rl.validation, no environment).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def compute_gae(rewards, values, next_values, terminations, truncations, gamma: float, gae_lambda: float):
    """Advantages and value targets of a rollout.

    Args (all [T, B]): rewards r_t; values V(s_t); next_values V(s'_t) of the observation each
      step reached (pre-reset); terminations and truncations in {0, 1} (the step ended the
      episode by termination / by the time limit).
    Returns (advantages [T, B], value_targets [T, B]).
    """
    not_term = 1.0 - terminations
    not_done = 1.0 - jnp.maximum(terminations, truncations)
    deltas = rewards + gamma * not_term * next_values - values

    def backward(adv_next, xs):
        delta, nd = xs
        adv = delta + gamma * gae_lambda * nd * adv_next
        return adv, adv

    _, adv = jax.lax.scan(backward, jnp.zeros_like(deltas[0]), (deltas, not_done), reverse=True)
    return adv, adv + values
