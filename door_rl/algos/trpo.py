"""Trust region policy optimisation (Schulman et al. 2015) over the shared on-policy learner, in one jit.

Each update takes one natural-gradient step of the importance-sampled surrogate
L(θ) = mean(exp(log π_θ(a|s) − log π_old(a|s)) · Â) inside the trust region mean KL(π_old || π_θ) ≤ δ:

  g = ∇L(θ_old);  x ≈ F⁻¹g by conjugate gradient on Fisher-vector products (F + damping·I)v, the
  Hessian of the mean KL at θ_old, forward-over-reverse (`jax.jvp` of `jax.grad`), optionally on a
  random share of the batch (TRPOConfig.fvp_subsample);
  step = sqrt(2δ / xᵀFx) · x (the largest step the quadratic model of the KL allows);
  a backtracking line search over step · coef^j, j < backtrack_iters, accepts the first try that
  improves the surrogate and keeps the exact mean KL ≤ δ; if none does, the policy stays as it was.

The policy's parameters (the mean network and the state-independent log std) move only by that
step; the value function is fitted apart, by Adam on ½(V − target)² over minibatch epochs
(`init_opt` builds that optimiser's state, the TrainState's opt_state). Collection, GAE, networks
and normalisation are the shared modules (`door_rl.algos.on_policy`); only `update` is TRPO's.

Defaults (door_rl.algos.config.TRPOConfig) follow the standard implementations: OpenAI Spinning Up's
TRPO (δ = 0.01, damping 0.1, backtrack coefficient 0.8 and 10 tries, 10 CG iterations, value
learning rate 1e-3) and sb3-contrib's TRPO (the same δ, damping, shrinking factor and tries; advantages
normalised over the batch; the value function fitted by minibatch epochs).

Data parallelism (`ctx.sharding.axis_name` set): the batch is gathered so every device sees all of
it in world order; each device then evaluates its own share of the samples and the sums (gradients,
Fisher-vector products, the line search's KL and surrogate, the value gradients) are summed over the
axis, so every device takes the same step, equal to the single-device one to float rounding.

Layer: algos (the learners; may import door_rl.algos and door_rl.validation, no environment).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from door_rl.algos import networks, on_policy
from door_rl.algos.config import TRPOConfig


# ----------------------------------------------------------------------------- linear algebra
def _vdot(a, b):
    """Σ a·b over every leaf (pytrees or flat vectors alike)."""
    return sum(jnp.vdot(x, y) for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def _axpy(alpha, x, y):
    """alpha·x + y, leaf by leaf."""
    return jax.tree_util.tree_map(lambda a, b: alpha * a + b, x, y)


def conjugate_gradient(fvp: Callable, b, iters: int, residual_tol: float = 1e-10):
    """x ≈ A⁻¹b for a symmetric positive-definite A given only as `fvp(v) = A v`; (x, ‖b − A x‖).

    `b` a flat vector or any pytree (x has its structure). At most `iters` iterations, fewer once
    the squared residual drops below `residual_tol` (Spinning Up's and baselines' test): past that
    point pᵀAp is rounding noise and another step would divide by it. Starts from x = 0, so the
    first iterate is the steepest-descent step; in exact arithmetic it is exact after dim(b) steps.
    The returned norm is that of the recursively updated residual (equal to ‖b − A x‖ up to rounding).
    """
    x0 = jax.tree_util.tree_map(jnp.zeros_like, b)
    r0 = b  # b − A·0
    rr0 = _vdot(r0, r0)

    def cond(carry):
        i, _, _, _, rr = carry
        return (i < iters) & (rr >= residual_tol)

    def body(carry):
        i, x, r, p, rr = carry
        ap = fvp(p)
        alpha = rr / _vdot(p, ap)
        x = _axpy(alpha, p, x)
        r = _axpy(-alpha, ap, r)
        rr_new = _vdot(r, r)
        p = _axpy(rr_new / rr, p, r)  # the next direction, A-conjugate to all before
        return i + 1, x, r, p, rr_new

    _, x, _, _, rr = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), x0, r0, r0, rr0))
    return x, jnp.sqrt(rr)


# ----------------------------------------------------------------------------- KL and its Fisher products
def diagonal_gaussian_kl(mean0, log_std0, mean1, log_std1):
    """KL(N(mean0, σ0²) || N(mean1, σ1²)) of diagonal Gaussians, summed over the last axis. [..., act] -> [...]

    The closed form Σ log σ1/σ0 + (σ0² + (μ0 − μ1)²) / (2σ1²) − ½: exact, and its second
    derivatives at θ_old are the Fisher matrix without sampling noise.
    """
    var0, var1 = jnp.exp(2.0 * log_std0), jnp.exp(2.0 * log_std1)
    return jnp.sum(log_std1 - log_std0 + (var0 + (mean0 - mean1) ** 2) / (2.0 * var1) - 0.5, axis=-1)


def fisher_vector_product(kl_fn: Callable, theta0, damping: float, reduce: Callable = lambda t: t) -> Callable:
    """v -> (∇²kl_fn(θ0)) v + damping·v, forward-over-reverse (a `jax.jvp` of `jax.grad`).

    `kl_fn(θ)`: the (local part of the) mean KL(π_old || π_θ), with π_old = π_θ0 held fixed, so its
    Hessian at θ0 is the Fisher information. `reduce` sums the Hessian-vector products of the
    devices' shares (`Sharding.sum`) before the damping is added once. Forward-over-reverse costs
    about one gradient per product, never the whole matrix.
    """
    grad_kl = jax.grad(kl_fn)

    def fvp(v):
        hv = jax.jvp(grad_kl, (theta0,), (v,))[1]
        return _axpy(damping, v, reduce(hv))

    return fvp


# ----------------------------------------------------------------------------- sharing the samples out
def _my_share(sharding: on_policy.Sharding, idx):
    """This device's contiguous share of the sample indices `idx` [m] and a 0/1 mask of the real ones.

    `idx` is padded to a multiple of the devices (with index 0, mask 0), so any m splits evenly and
    a sum of mask-weighted terms over all devices is exactly the sum over `idx`.
    """
    m = idx.shape[0]
    per = -(-m // sharding.num_shards)
    pad = per * sharding.num_shards - m
    idx = jnp.concatenate([idx, jnp.zeros((pad,), idx.dtype)])
    mask = jnp.concatenate([jnp.ones((m,), jnp.float32), jnp.zeros((pad,), jnp.float32)])
    if sharding.num_shards == 1:
        return idx, mask
    start = sharding.index() * per
    return jax.lax.dynamic_slice_in_dim(idx, start, per), jax.lax.dynamic_slice_in_dim(mask, start, per)


# ----------------------------------------------------------------------------- the update
def make_value_optimizer(config: TRPOConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.value_learning_rate))


def make_update(config: TRPOConfig, value_tx: optax.GradientTransformation) -> Callable:
    """TRPO's update (on_policy.Algorithm.update): one trust-region policy step, then value epochs."""

    def update(ctx: on_policy.Context, params, opt_state, batch, key):
        """batch {name: [T, worlds, ...]} of this device's worlds."""
        sh, net = ctx.sharding, ctx.net
        batch = sh.gather_worlds(batch)  # every device sees the whole batch, in world order
        explained = on_policy.explained_variance(batch["value"], batch["target"])
        batch = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), batch)
        n = batch["advantage"].shape[0]
        k_fvp, k_value = jax.random.split(key)

        adv = batch["advantage"]
        if config.normalize_advantages:  # over the whole batch: one step, one set of statistics
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)

        flat0, unravel = ravel_pytree(params["policy"])

        def distribution(flat, obs):
            return net.distribution({"policy": unravel(flat)}, obs)

        # ---- this device's share of the batch: the surrogate, its gradient and the line search's KL
        idx, mask = _my_share(sh, jnp.arange(n))
        obs, action, old_log_prob, my_adv = (batch["obs"][idx], batch["action"][idx], batch["log_prob"][idx],
                                             adv[idx])
        # π_old is the policy that sampled the batch (the update runs before anything else moves it).
        old_mean, old_log_std = jax.lax.stop_gradient(distribution(flat0, obs))

        def surrogate_sum(flat):
            mean, log_std = distribution(flat, obs)
            ratio = jnp.exp(networks.gaussian_log_prob(mean, log_std, action) - old_log_prob)
            return jnp.sum(mask * ratio * my_adv)

        def kl_sum(flat, obs_, old_mean_, old_log_std_, mask_):
            mean, log_std = distribution(flat, obs_)
            return jnp.sum(mask_ * diagonal_gaussian_kl(old_mean_, old_log_std_, mean, log_std))

        def surrogate(flat):
            return sh.sum(surrogate_sum(flat)) / n

        def mean_kl(flat):
            return sh.sum(kl_sum(flat, obs, old_mean, old_log_std, mask)) / n

        surrogate0 = surrogate(flat0)
        g = sh.sum(jax.grad(surrogate_sum)(flat0)) / n

        # ---- Fisher-vector products, on a random share of the batch if asked (the TRPO paper's cheaper Fisher):
        # the products dominate the cost, while the gradient and the line search keep the whole batch.
        if config.fvp_subsample < 1.0:
            m = max(1, int(round(config.fvp_subsample * n)))
            f_idx, f_mask = _my_share(sh, jax.random.permutation(k_fvp, n)[:m])
            f_obs = batch["obs"][f_idx]
            f_mean, f_log_std = jax.lax.stop_gradient(distribution(flat0, f_obs))
        else:
            m, f_obs, f_mean, f_log_std, f_mask = n, obs, old_mean, old_log_std, mask
        fvp = fisher_vector_product(lambda flat: kl_sum(flat, f_obs, f_mean, f_log_std, f_mask) / m, flat0,
                                    config.cg_damping, reduce=sh.sum)

        # ---- the natural-gradient direction and the largest step the quadratic KL model allows
        x, cg_residual = conjugate_gradient(fvp, g, config.cg_iters)
        xhx = jnp.vdot(x, fvp(x))
        # xHx > 0 whenever x ≠ 0 (damping > 0 or F positive definite); the floor keeps x = 0
        # (a zero gradient) from dividing 0 by 0: the step is then 0 and the search rejects it.
        full_step = jnp.sqrt(2.0 * config.max_kl / jnp.maximum(xhx, 1e-20)) * x

        # ---- backtracking line search on the exact KL and surrogate (the quadratic model may be off)
        def try_j(j):
            flat = flat0 + (config.backtrack_coef ** j.astype(jnp.float32)) * full_step
            return flat, mean_kl(flat), surrogate(flat) - surrogate0

        def ls_cond(c):
            j, found, _, _ = c
            return (~found) & (j < config.backtrack_iters)

        def ls_body(c):
            j, _, _, _ = c
            _, kl, improvement = try_j(j)
            ok = (improvement > 0.0) & (kl <= config.max_kl)  # NaNs compare False: rejected
            # j stays at the accepted try; otherwise on to the next, ending at backtrack_iters.
            return jnp.where(ok, j, j + 1), ok, kl, improvement

        zero = jnp.zeros((), jnp.float32)
        j, found, kl, improvement = jax.lax.while_loop(ls_cond, ls_body,
                                                       (jnp.zeros((), jnp.int32), jnp.zeros((), bool), zero, zero))
        new_policy = unravel(flat0 + (config.backtrack_coef ** j.astype(jnp.float32)) * full_step)
        # Selecting leaf by leaf keeps a rejected step's parameters bit for bit.
        policy = jax.tree_util.tree_map(lambda new, old: jnp.where(found, new, old), new_policy, params["policy"])

        # ---- the value function, fitted apart on ½(V − target)²
        value_params, opt_state, value_loss = _fit_value(ctx, value_tx, params["value"], opt_state, batch, k_value)

        params = {**params, "policy": policy, "value": value_params}
        losses = {
            "kl": jnp.where(found, kl, 0.0),
            "backtracks": j.astype(jnp.float32),
            "surrogate_improvement": jnp.where(found, improvement, 0.0),
            "xHx": xhx,
            "cg_residual": cg_residual,
            "step_accepted": found.astype(jnp.float32),
            "value": value_loss,
            "explained_variance": explained,
            "entropy": networks.gaussian_entropy(policy["log_std"]),  # the updated policy's (std is state-free)
        }
        return params, opt_state, losses

    def _fit_value(ctx, tx, value_params, opt_state, batch, key):
        """value_epochs passes of value_minibatches Adam steps; (params, opt_state, mean minibatch loss)."""
        sh, net = ctx.sharding, ctx.net
        n = batch["target"].shape[0]
        if n % config.value_minibatches:
            raise ValueError(f"TRPOConfig.value_minibatches ({config.value_minibatches}) must divide the batch ({n})")
        mb = n // config.value_minibatches

        def loss_sum(vp, obs, target, mask):
            v = net.value_of({"value": vp}, obs)
            return jnp.sum(mask * 0.5 * (v - target) ** 2)

        def step(carry, idx):
            vp, os = carry
            mine, mask = _my_share(sh, idx)
            loss, grads = jax.value_and_grad(loss_sum)(vp, batch["obs"][mine], batch["target"][mine], mask)
            loss, grads = sh.sum((loss / mb, jax.tree_util.tree_map(lambda x: x / mb, grads)))
            updates, os = tx.update(grads, os, vp)
            return (optax.apply_updates(vp, updates), os), loss

        def epoch(carry, k):
            minibatches = jax.random.permutation(k, n).reshape(config.value_minibatches, mb)
            return jax.lax.scan(step, carry, minibatches)

        (value_params, opt_state), losses = jax.lax.scan(epoch, (value_params, opt_state),
                                                         jax.random.split(key, config.value_epochs))
        return value_params, opt_state, jnp.mean(losses)

    return update


def algorithm(config: TRPOConfig) -> on_policy.Algorithm:
    """TRPO as an on-policy algorithm: opt_state is the value function's Adam state."""
    tx = make_value_optimizer(config)
    return on_policy.Algorithm(name="trpo", init_opt=lambda params: tx.init(params["value"]),
                               update=make_update(config, tx))


__all__ = ["TRPOConfig", "algorithm", "conjugate_gradient", "diagonal_gaussian_kl", "fisher_vector_product",
           "make_update", "make_value_optimizer"]
