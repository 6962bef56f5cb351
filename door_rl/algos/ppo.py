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

from typing import Callable

import jax
import jax.numpy as jnp
import optax

from door_rl.algos import networks, on_policy
from door_rl.algos.config import PPOConfig
from door_rl.algos.rollout import VecEnv


# ----------------------------------------------------------------------------- the loss
# log ρ is bounded before exp: a sample whose ratio passes e^±20 lies far outside any clip range,
# where the clipped surrogate gives it no gradient anyway (or, for A > 0 and ρ → 0, a vanishing
# one), but exp overflows to inf and inf · 0 in the backward pass turns every gradient to NaN.
# Improved PPO's relabelled samples reach such ratios (actions drawn for another goal); plain
# PPO's never come near it, so its arithmetic is unchanged.
MAX_ABS_LOG_RATIO = 20.0


def ppo_loss_terms(new_log_prob, old_log_prob, advantages, values, value_targets, entropy, clip_eps: float,
                   old_values=None, value_clip: float = 0.0, weight=None, dual_clip: float = 0.0, collected=None):
    """The clipped surrogate of eq. (6), the value loss and diagnostics, from network outputs ([N] each).

    Returns a dict: policy (−mean min(ρA, clip(ρ, 1±ε)A)), value (½ mean (V − target)², or with
    `value_clip` > 0 ½ mean max((V − target)², (V_old + clip(V − V_old, ±c) − target)²)), entropy
    (mean), approx_kl (mean (ρ − 1) − log ρ), clip_frac (share of |ρ − 1| > ε). With `weight`
    [N] every mean is the weighted one (improved PPO's relabelled samples). With `dual_clip`
    c > 1 a sample with A < 0 contributes max(min(ρA, clip(ρ)A), cA): bounded, and no
    gradient once ρ > c.

    With `collected` [N] (1 for a collected sample, 0 for a relabelled one; needs `weight`),
    approx_kl and clip_frac are those of the collected samples, and relabelled_approx_kl and
    relabelled_clip_frac those of the others. A relabelled sample's action was drawn for another
    goal and may lie many standard deviations out, where a small change of the policy moves its
    log-probability a lot: mixed in, such samples make approx_kl (and a target-KL stop) say
    little about how far the policy moved on the states it acts in.
    """
    def weighted_mean(w):
        return lambda x: jnp.sum(w * x) / jnp.maximum(jnp.sum(w), 1e-8)

    mean = jnp.mean if weight is None else weighted_mean(weight)
    log_ratio = jnp.clip(new_log_prob - old_log_prob, -MAX_ABS_LOG_RATIO, MAX_ABS_LOG_RATIO)
    ratio = jnp.exp(log_ratio)
    surrogate = jnp.minimum(ratio * advantages, jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * advantages)
    if dual_clip > 0:
        surrogate = jnp.where(advantages < 0, jnp.maximum(surrogate, dual_clip * advantages), surrogate)
    value_err = (values - value_targets) ** 2
    if value_clip > 0:
        clipped = old_values + jnp.clip(values - old_values, -value_clip, value_clip)
        value_err = jnp.maximum(value_err, (clipped - value_targets) ** 2)
    kl = (ratio - 1.0) - log_ratio
    clipped = (jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32)
    terms = {"policy": -mean(surrogate), "value": 0.5 * mean(value_err), "entropy": mean(entropy)}
    if collected is None:
        return {**terms, "approx_kl": mean(kl), "clip_frac": mean(clipped)}
    on, off = weighted_mean(weight * collected), weighted_mean(weight * (1.0 - collected))
    return {**terms, "approx_kl": on(kl), "clip_frac": on(clipped),
            "relabelled_approx_kl": off(kl), "relabelled_clip_frac": off(clipped)}


def ppo_loss(net: networks.ActorCritic, params, batch: dict, config: PPOConfig, adv_mean=None, adv_std=None,
             weighted: bool = False):
    """Total loss on a minibatch {obs (normalised), action, log_prob, advantage, target, value,
    weight} and its terms.

    `adv_mean`, `adv_std`: the advantage statistics to normalise with (default: this batch's);
    a device holding part of a minibatch passes the whole minibatch's. `weighted`: use the
    samples' weights (relabelled samples past their copy's end weigh 0).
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
    terms = ppo_loss_terms(new_log_prob, batch["log_prob"], adv, values, batch["target"], entropy, config.clip_eps,
                           old_values=batch.get("value"), value_clip=config.value_clip,
                           weight=batch["weight"] if weighted else None, dual_clip=config.dual_clip,
                           collected=batch.get("collected") if weighted else None)
    # The bonus sees the log std capped (PPOConfig.entropy_max_log_std); the logged entropy is the policy's.
    bonus = jnp.mean(networks.gaussian_entropy(jnp.minimum(log_std, config.entropy_max_log_std)))
    total = terms["policy"] + config.value_coef * terms["value"] - config.entropy_coef * bonus
    extra = {}
    if config.action_bound_coef > 0:  # off: the loss (and its logged terms) exactly as before
        excess = jnp.sum(jnp.maximum(jnp.abs(mean) - config.action_bound, 0.0) ** 2, axis=-1)
        w = batch["weight"] if weighted else jnp.ones_like(excess)
        extra["action_bound"] = jnp.sum(w * excess) / jnp.maximum(jnp.sum(w), 1e-8)
        total = total + config.action_bound_coef * extra["action_bound"]
    return total, {**terms, **extra, "total": total}


# ----------------------------------------------------------------------------- the update
def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    updates_per_run = config.num_iterations * config.update_epochs * config.num_minibatches
    if config.lr_schedule == "linear":
        lr = optax.linear_schedule(config.learning_rate, 0.0, max(updates_per_run, 1))
    else:
        lr = config.learning_rate
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(lr, eps=1e-5))


def make_update(config: PPOConfig, tx: optax.GradientTransformation, weighted: bool = False) -> Callable:
    """PPO's update: epochs of minibatch steps on the clipped surrogate (on_policy.Algorithm.update).

    `weighted`: the loss weighs samples by batch["weight"] (improved PPO); plain PPO's means are
    unweighted, so its arithmetic is unchanged.
    """

    def update(ctx: on_policy.Context, params, opt_state, batch, key):
        """batch {name: [T, worlds, ...]} of this device's worlds."""
        sh = ctx.sharding
        batch = sh.gather_worlds(batch)  # every device sees the whole batch, in world order
        explained = on_policy.explained_variance(batch["value"], batch["target"])
        batch = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), batch)
        n = batch["advantage"].shape[0]
        if n % config.num_minibatches:
            raise ValueError(f"PPOConfig.num_minibatches ({config.num_minibatches}) must divide the batch ({n})")
        mb = n // config.num_minibatches
        if mb % sh.num_shards:
            raise ValueError(f"the minibatch size ({mb}) must be a multiple of the number of devices ({sh.num_shards})")
        part = mb // sh.num_shards  # this device's share of a minibatch

        def minibatch_step(carry, idx):
            params, opt_state, stop = carry
            adv = batch["advantage"][idx]
            mine = jax.lax.dynamic_slice_in_dim(idx, sh.index() * part, part)
            minibatch = jax.tree_util.tree_map(lambda x: x[mine], batch)
            if weighted:  # the advantage statistics of the samples that count
                w = batch["weight"][idx]
                adv_mean = jnp.sum(w * adv) / jnp.maximum(jnp.sum(w), 1e-8)
                adv_std = jnp.sqrt(jnp.sum(w * (adv - adv_mean) ** 2) / jnp.maximum(jnp.sum(w), 1e-8))
            else:
                adv_mean, adv_std = adv.mean(), adv.std()
            loss = lambda p: ppo_loss(ctx.net, p, minibatch, config, adv_mean, adv_std, weighted)
            grads, aux = jax.grad(loss, has_aux=True)(params)
            grads, aux = sh.mean((grads, aux))
            updates, new_opt_state = tx.update(grads, opt_state, params)
            new_params = optax.apply_updates(params, updates)
            # A step with a non-finite gradient is dropped (and counted), not applied: one NaN in
            # the parameters would end the run for good.
            finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(g)) for g in jax.tree_util.tree_leaves(grads)]))
            skip = stop | ~finite if config.target_kl > 0 else ~finite
            keep = lambda new, old: jax.tree_util.tree_map(lambda a, b: jnp.where(skip, b, a), new, old)  # noqa: E731
            new_params, new_opt_state = keep(new_params, params), keep(new_opt_state, opt_state)
            return (new_params, new_opt_state, stop), {**aux, "skipped": stop.astype(jnp.float32),
                                                       "nonfinite_steps": (~finite).astype(jnp.float32)}

        def epoch(carry, k):
            minibatches = jax.random.permutation(k, n).reshape(config.num_minibatches, mb)
            (params, opt_state, stop), aux = jax.lax.scan(minibatch_step, carry, minibatches)
            if config.target_kl > 0:
                stop = stop | (jnp.mean(aux["approx_kl"] * (1.0 - aux["skipped"])) > config.target_kl)
            return (params, opt_state, stop), aux

        (params, opt_state, _), aux = jax.lax.scan(epoch, (params, opt_state, jnp.zeros((), bool)),
                                                   jax.random.split(key, config.update_epochs))
        losses = jax.tree_util.tree_map(jnp.mean, aux)
        losses["nonfinite_steps"] = jnp.sum(aux["nonfinite_steps"])  # steps dropped this update
        skipped = losses.pop("skipped")
        if config.target_kl > 0:
            losses["epochs_done"] = config.update_epochs * (1.0 - skipped)
        losses["explained_variance"] = explained
        return params, opt_state, losses

    return update


def algorithm(config: PPOConfig) -> on_policy.Algorithm:
    """PPO as an on-policy algorithm (its optimiser and update over the shared rollout and GAE)."""
    tx = make_optimizer(config)
    return on_policy.Algorithm(name="ppo", init_opt=tx.init, update=make_update(config, tx))


def make_learner(config: PPOConfig, vec_env: VecEnv, axis_name: str | None = None, num_shards: int = 1):
    """PPO's learner over `vec_env` (see `door_rl.algos.on_policy.make_learner`)."""
    return on_policy.make_learner(config, vec_env, algorithm(config), axis_name, num_shards)


def make_train(config: PPOConfig, vec_env: VecEnv) -> Callable:
    """A pure `train(key) -> (TrainState, metrics [num_iterations])`; vmap it over keys for seeds."""
    learner = make_learner(config, vec_env)

    def train(key):
        return learner.iterate(learner.init(key), config.num_iterations)

    return train


make_network = on_policy.make_network
env_steps = on_policy.env_steps
Learner = on_policy.Learner
TrainState = on_policy.TrainState

__all__ = ["PPOConfig", "TrainState", "Learner", "algorithm", "make_learner", "make_train", "ppo_loss",
           "ppo_loss_terms", "env_steps", "make_network"]
