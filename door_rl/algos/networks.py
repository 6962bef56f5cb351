"""Policy and value networks (Flax), and the Gaussian policy's distribution math.

The policy is a Gaussian with a state-independent log standard deviation whose samples are
clipped to the action box [-1, 1] by the environment (the log-probability is that of the
unclipped sample, as in CleanRL): exact entropy and log-probabilities, and a deterministic
action `clip(mean)` that an exported numpy runner reproduces with a matrix product per layer.

Layer: algos (the learners; may import door_rl.algos and door_rl.validation, no environment).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

ACTIVATIONS = {"tanh": nn.tanh, "relu": nn.relu, "silu": nn.silu, "elu": nn.elu}


def one_at_a_time_under_vmap(init_one):
    """`init_one(key) -> params`, which under `jax.vmap` runs key after key (`lax.map`) instead
    of batched, with the same values.

    The orthogonal initialisation is a QR per layer, and vmapped over seeds a batched QR. On the
    CPU jaxlib 0.10 spreads a batched LAPACK call over the thread pool that runs it and waits
    for the parts, so two at once on a 2-core machine wait for each other for ever (8 seeds of
    the default 256-wide networks hung every time). One key at a time, no call has a batch.
    Initialisation runs once a run; the loop costs nothing.
    """
    fn = jax.custom_batching.custom_vmap(init_one)

    @fn.def_vmap
    def _batched(axis_size, in_batched, key):
        del axis_size
        if not in_batched[0]:
            out = fn(key)
            return out, jax.tree.map(lambda _: False, out)
        out = jax.lax.map(fn, key)
        return out, jax.tree.map(lambda _: True, out)

    return fn


class MLP(nn.Module):
    """Dense layers with orthogonal initialisation; the last layer is linear."""

    hidden: Sequence[int]
    out_size: int
    activation: str = "tanh"
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x):
        act = ACTIVATIONS[self.activation]
        for i, width in enumerate(self.hidden):
            x = act(nn.Dense(width, kernel_init=nn.initializers.orthogonal(math.sqrt(2.0)), name=f"hidden_{i}")(x))
        return nn.Dense(self.out_size, kernel_init=nn.initializers.orthogonal(self.out_scale), name="out")(x)


class GaussianPolicy(nn.Module):
    """obs [..., obs] -> (mean [..., act], log_std [act])."""

    hidden: Sequence[int]
    action_size: int
    activation: str = "tanh"
    init_log_std: float = -0.5

    @nn.compact
    def __call__(self, obs):
        # A small last layer starts the policy near the zero action (CleanRL's 0.01).
        mean = MLP(self.hidden, self.action_size, self.activation, out_scale=0.01, name="mean")(obs)
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std), (self.action_size,))
        return mean, log_std


class ValueNet(nn.Module):
    """obs [..., obs] -> value [...]."""

    hidden: Sequence[int]
    activation: str = "tanh"

    @nn.compact
    def __call__(self, obs):
        return MLP(self.hidden, 1, self.activation, out_scale=1.0, name="value")(obs)[..., 0]


@dataclasses.dataclass(frozen=True)
class ActorCritic:
    """The two networks of an on-policy learner, as pure init / apply functions."""

    policy: GaussianPolicy
    value: ValueNet

    def init(self, key: jax.Array, observation_size: int) -> dict:
        def init_one(k):
            k_pi, k_v = jax.random.split(k)
            dummy = jnp.zeros((1, observation_size))
            return {"policy": self.policy.init(k_pi, dummy)["params"], "value": self.value.init(k_v, dummy)["params"]}

        return one_at_a_time_under_vmap(init_one)(key)

    def distribution(self, params: dict, obs):
        return self.policy.apply({"params": params["policy"]}, obs)

    def value_of(self, params: dict, obs):
        return self.value.apply({"params": params["value"]}, obs)


def make_actor_critic(observation_size: int, action_size: int, policy_hidden=(256, 256), value_hidden=(256, 256),
                      activation: str = "tanh", init_log_std: float = -0.5) -> ActorCritic:
    del observation_size  # shapes are inferred at init
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    return ActorCritic(GaussianPolicy(tuple(policy_hidden), action_size, activation, init_log_std),
                       ValueNet(tuple(value_hidden), activation))


def gaussian_log_prob(mean, log_std, x):
    """log N(x; mean, exp(log_std)^2), summed over the last axis. [..., act] -> [...]"""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * math.log(2.0 * math.pi), axis=-1)


def gaussian_entropy(log_std):
    """Entropy of the diagonal Gaussian [nats], summed over actions."""
    return jnp.sum(log_std + 0.5 * math.log(2.0 * math.pi * math.e), axis=-1)


def sample_action(key, mean, log_std):
    """(action, log_prob): a reparameterised Gaussian sample (clipped later by the env)."""
    x = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    return x, gaussian_log_prob(mean, log_std, x)


def action_from_noise(mean, log_std, noise):
    """(action, log_prob) of the Gaussian sample mean + std * noise, noise ~ N(0, 1) of mean's shape."""
    x = mean + jnp.exp(log_std) * noise
    return x, gaussian_log_prob(mean, log_std, x)


def deterministic_action(mean):
    return jnp.clip(mean, -1.0, 1.0)
