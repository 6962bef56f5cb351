"""Proximal policy optimisation (the paper's eq. 6) over the batched MJX environment, in one jit.

`make_train(config, vec_env)` returns a pure `train(key) -> (TrainState, metrics)`; `jax.vmap(train)`
trains several seeds in one compile. `make_learner(config, vec_env)` exposes the pieces the chunked
outer loop in `door_rl.training` needs: `init(key)`, `iterate(state, n)` (n iterations, jittable) and
the deterministic policy. Only `ppo_loss` and `update` are PPO's own; collection, GAE, networks and
normalisation are the shared modules of `door_rl.algos`. The environment comes in as a
`rollout.VecEnv` built by the training layer (`door_rl.training.env_spec.make_learner` builds
both from a config).

Layer: algos. May import jax, flax, optax and door_rl.algos, door_rl.validation; no environment.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from door_rl.algos import gae, networks, normalizer, rollout
from door_rl.algos.config import PPOConfig
from door_rl.algos.rollout import VecEnv


@struct.dataclass
class TrainState:
    """All of a run's state: enough to continue it exactly (and what a checkpoint holds)."""

    params: dict
    opt_state: Any
    obs_stats: normalizer.RunningStats
    env_state: Any  # brax State of num_envs worlds
    rng: jax.Array
    iteration: jnp.ndarray  # [] int32, updates done


# ----------------------------------------------------------------------------- the loss
def ppo_loss_terms(new_log_prob, old_log_prob, advantages, values, value_targets, entropy, clip_eps: float):
    """The clipped surrogate of eq. (6), the value loss and diagnostics, from network outputs ([N] each).

    Returns a dict: policy (−mean min(ρA, clip(ρ, 1±ε)A)), value (½ mean (V − target)²), entropy
    (mean), approx_kl (mean (ρ − 1) − log ρ), clip_frac (share of |ρ − 1| > ε).
    """
    log_ratio = new_log_prob - old_log_prob
    ratio = jnp.exp(log_ratio)
    surrogate = jnp.minimum(ratio * advantages, jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * advantages)
    return {
        "policy": -jnp.mean(surrogate),
        "value": 0.5 * jnp.mean((values - value_targets) ** 2),
        "entropy": jnp.mean(entropy),
        "approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
        "clip_frac": jnp.mean((jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32)),
    }


def ppo_loss(net: networks.ActorCritic, params, batch: dict, config: PPOConfig, adv_mean=None, adv_std=None):
    """Total loss on a minibatch {obs (normalised), action, log_prob, advantage, target} and its terms.

    `adv_mean`, `adv_std`: the advantage statistics to normalise with (default: this batch's);
    a device holding part of a minibatch passes the whole minibatch's.
    """
    mean, log_std = net.distribution(params, batch["obs"])
    new_log_prob = networks.gaussian_log_prob(mean, log_std, batch["action"])
    values = net.value_of(params, batch["obs"])
    adv = batch["advantage"]
    if config.normalize_advantages:
        adv_mean = adv.mean() if adv_mean is None else adv_mean
        adv_std = adv.std() if adv_std is None else adv_std
        adv = (adv - adv_mean) / (adv_std + 1e-8)
    entropy = jnp.broadcast_to(networks.gaussian_entropy(log_std), new_log_prob.shape)
    terms = ppo_loss_terms(new_log_prob, batch["log_prob"], adv, values, batch["target"], entropy, config.clip_eps)
    # The bonus sees the log std capped (PPOConfig.entropy_max_log_std); the logged entropy is the policy's.
    bonus = jnp.mean(networks.gaussian_entropy(jnp.minimum(log_std, config.entropy_max_log_std)))
    total = terms["policy"] + config.value_coef * terms["value"] - config.entropy_coef * bonus
    return total, {**terms, "total": total}


# ----------------------------------------------------------------------------- the learner
@dataclasses.dataclass(frozen=True)
class Learner:
    """The pure functions of a PPO run (`init`, `iterate`) and what the outer loop needs around them."""

    config: PPOConfig
    vec_env: VecEnv
    net: networks.ActorCritic
    init: Callable  # key -> TrainState
    iterate: Callable  # (TrainState, num_iterations: static int) -> (TrainState, metrics [n])
    policy: Callable  # (params, obs_stats, obs) -> deterministic action


def make_network(config: PPOConfig, observation_size: int, action_size: int) -> networks.ActorCritic:
    """The policy and value networks a config describes."""
    return networks.make_actor_critic(observation_size, action_size, config.policy_hidden, config.value_hidden,
                                      config.activation, config.init_log_std)


def make_learner(config: PPOConfig, vec_env: VecEnv, axis_name: str | None = None, num_shards: int = 1) -> Learner:
    """Builds the learner over `vec_env` (config.num_envs worlds).

    Data parallelism: with `axis_name` (a mesh axis of `num_shards` devices, under `shard_map`)
    `iterate` receives this device's slice of the worlds (`num_envs / num_shards` of them, in world
    order) and all else replicated. Randomness is drawn for all worlds and sliced, the
    rollout batch is gathered so every device sees the same minibatches, each device takes
    the gradient of its share of a minibatch, and gradients, losses and statistics are averaged
    over the axis: the run equals the single-device run with the same total batch to float
    rounding, whatever the number of devices. `init` always builds the whole state.
    """
    if vec_env.num_envs != config.num_envs:
        raise ValueError(f"the environment has {vec_env.num_envs} worlds, PPOConfig.num_envs is {config.num_envs}")
    env = vec_env
    if num_shards > 1 and axis_name is None:
        raise ValueError("num_shards > 1 needs an axis_name")
    if config.num_envs % num_shards or (config.batch_size // config.num_minibatches) % num_shards:
        raise ValueError(f"PPOConfig.num_envs ({config.num_envs}) and the minibatch size "
                         f"({config.batch_size // config.num_minibatches}) must be multiples of the number of "
                         f"devices ({num_shards})")
    local_envs = config.num_envs // num_shards
    batched_reset, batched_step = vec_env.reset, vec_env.step
    net = make_network(config, env.observation_size, env.action_size)
    updates_per_run = config.num_iterations * config.update_epochs * config.num_minibatches
    if config.lr_schedule == "linear":
        lr = optax.linear_schedule(config.learning_rate, 0.0, max(updates_per_run, 1))
    else:
        lr = config.learning_rate
    tx = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(lr, eps=1e-5))

    def norm(stats, obs):
        return normalizer.normalize(stats, obs) if config.normalize_observations else obs

    def init(key):
        k_net, k_env, k_run = jax.random.split(key, 3)
        params = net.init(k_net, env.observation_size)
        return TrainState(params=params, opt_state=tx.init(params), obs_stats=normalizer.init(env.observation_size),
                          env_state=batched_reset(k_env), rng=k_run, iteration=jnp.zeros((), jnp.int32))

    def shard_index():
        return jax.lax.axis_index(axis_name) if axis_name is not None else 0

    def iterate(ts: TrainState, _):
        rng, k_roll, k_update = jax.random.split(ts.rng, 3)
        stats = ts.obs_stats

        def act(k, obs):
            mean, log_std = net.distribution(ts.params, norm(stats, obs))
            # Noise for every world of the run, then this device's slice: the draws do not
            # depend on how the worlds are spread over devices.
            noise = jax.random.normal(k, (config.num_envs, env.action_size))
            noise = jax.lax.dynamic_slice_in_dim(noise, shard_index() * local_envs, local_envs)
            return networks.action_from_noise(mean, log_std, noise)

        env_state, tr = rollout.collect(batched_step, act, ts.env_state, k_roll, config.unroll_length)
        obs_n, next_obs_n = norm(stats, tr.obs), norm(stats, tr.next_obs)
        values = net.value_of(ts.params, obs_n)
        next_values = net.value_of(ts.params, next_obs_n)
        adv, targets = gae.compute_gae(tr.reward * config.reward_scaling, values, next_values, tr.termination,
                                       tr.truncation, config.gamma, config.gae_lambda)
        batch = {"obs": obs_n, "action": tr.action, "log_prob": tr.log_prob, "advantage": adv, "target": targets}
        params, opt_state, losses = update(ts.params, ts.opt_state, batch, k_update)
        # The normaliser learns from this rollout after the update, so that the update used the
        # same statistics the actions were sampled with.
        count, mean, m2 = normalizer.batch_moments(tr.obs)
        if axis_name is not None:
            count, mean, m2 = _merge_over_axis(count, mean, m2, axis_name)
        new_stats = normalizer.merge(stats, count, mean, m2)
        summary = rollout.episode_summary(tr.episode)
        reward_mean = jnp.mean(tr.reward)
        if axis_name is not None:
            summary = jax.lax.psum(summary, axis_name)
            reward_mean = jax.lax.pmean(reward_mean, axis_name)
        metrics = {**{f"loss/{k}": v for k, v in losses.items()}, **{f"episodes/{k}": v for k, v in summary.items()},
                   "train/reward_mean": reward_mean, "train/action_std": jnp.mean(
                       jnp.exp(ts.params["policy"]["log_std"]))}
        ts = TrainState(params=params, opt_state=opt_state, obs_stats=new_stats, env_state=env_state, rng=rng,
                        iteration=ts.iteration + 1)
        return ts, metrics

    def update(params, opt_state, batch, key):
        """Epochs of minibatch steps on a rollout batch {name: [T, worlds, ...]} (this device's worlds)."""
        if axis_name is not None:  # every device sees the whole batch, in world order
            batch = jax.tree_util.tree_map(lambda x: jax.lax.all_gather(x, axis_name, axis=1, tiled=True), batch)
        batch = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), batch)
        n = config.batch_size
        mb = n // config.num_minibatches
        part = mb // num_shards  # this device's share of a minibatch

        def minibatch_step(carry, idx):
            params, opt_state = carry
            adv = batch["advantage"][idx]
            mine = jax.lax.dynamic_slice_in_dim(idx, shard_index() * part, part)
            minibatch = jax.tree_util.tree_map(lambda x: x[mine], batch)
            loss = lambda p: ppo_loss(net, p, minibatch, config, adv.mean(), adv.std())
            grads, aux = jax.grad(loss, has_aux=True)(params)
            if axis_name is not None:
                grads, aux = jax.lax.pmean((grads, aux), axis_name)
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), aux

        def epoch(carry, k):
            minibatches = jax.random.permutation(k, n).reshape(config.num_minibatches, mb)
            return jax.lax.scan(minibatch_step, carry, minibatches)

        (params, opt_state), aux = jax.lax.scan(epoch, (params, opt_state),
                                                jax.random.split(key, config.update_epochs))
        return params, opt_state, jax.tree_util.tree_map(jnp.mean, aux)

    def iterate_n(ts: TrainState, num_iterations: int):
        return jax.lax.scan(iterate, ts, None, length=num_iterations)

    def policy(params, obs_stats, obs):
        mean, _ = net.distribution(params, norm(obs_stats, obs))
        return networks.deterministic_action(mean)

    return Learner(config=config, vec_env=vec_env, net=net, init=init, iterate=iterate_n, policy=policy)


def _merge_over_axis(count, mean, m2, axis_name):
    """Batch moments of the union of all devices' batches (equal counts on every device)."""
    total = jax.lax.psum(count, axis_name)
    global_mean = jax.lax.psum(mean * count, axis_name) / total
    m2 = jax.lax.psum(m2 + count * (mean - global_mean) ** 2, axis_name)
    return total, global_mean, m2


def make_train(config: PPOConfig, vec_env: VecEnv) -> Callable:
    """A pure `train(key) -> (TrainState, metrics [num_iterations])`; vmap it over keys for seeds."""
    learner = make_learner(config, vec_env)

    def train(key):
        return learner.iterate(learner.init(key), config.num_iterations)

    return train


def env_steps(config: PPOConfig, iteration) -> int:
    """Environment steps per seed after `iteration` updates."""
    return int(iteration) * config.batch_size


__all__ = ["PPOConfig", "TrainState", "Learner", "make_learner", "make_train", "ppo_loss", "ppo_loss_terms",
           "env_steps", "make_network"]
