"""The paper's improved PPO: PPO whose experience pool is expanded with relabelled goals.

When the arm misses its target T, positions it actually reached stand in as substitute
targets, and those transitions join the batch: a sparse reward becomes a dense one (the
paper's §3.2; docs/improved_ppo.md says exactly what the paper says, what is done here and the
estimator and bias of each correction). Here it is hindsight relabelling of every collected
batch, inside the jitted update, with fixed shapes:

- `relabelled_worlds` worlds (a fixed share of this device's worlds, drawn afresh each
  iteration) are copied `relabel_k` times; each copy gets, per episode segment of the unroll
  window, one substitute goal g′ taken from the achieved goals of that segment:
  "future" an achieved goal at a step τ drawn uniformly from the segment, the copy ending at τ
  (steps after it weigh 0): every kept step's goal lies in its own future, HER's "future";
  "final" the segment's last achieved goal in the window; "episode" any achieved goal of the
  segment (the copy is not cut, so later steps see a goal already passed).
- Observations, rewards and terminations are recomputed for g′ through the environment's pure
  goal functions (`rollout.GoalInterface`), never by stepping the simulator; a success for g′
  ends the copy's episode where the environment ends episodes on success.
- Values, GAE advantages and the old log-probabilities are recomputed under g′ with the
  current (old) parameters; the PPO ratio is then π_θ(a|s,g′) / π_old(a|s,g′).
- Correction (`correction`): "none" treats the copies as collected under g′; "per_decision"
  weighs step t by min(c, Π_{j=s..t} π_old(a_j|s_j,g′) / π_old(a_j|s_j,g)) over its segment
  from its start s; "weighted" divides those weights by their mean over the copies at the
  same step (self-normalised, as in Hindsight Policy Gradients).
- An unroll window can cut an episode: a segment begun before the window has only its steps
  in the window to draw goals from, and one that runs past the window's end draws from its
  steps so far ("final" is then the last achieved goal in the window). The window's last step
  is bootstrapped from V(s′, g′) as it is for the collected batch.

With `relabel_share` 0 this is plain PPO, exactly (the same functions, the same draws).

Layer: algos (the learners; may import door_rl.algos and door_rl.validation, no environment).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from door_rl.algos import networks, on_policy, ppo
from door_rl.algos.config import ImprovedPPOConfig
from door_rl.algos.rollout import Transition


def segment_bounds(done):
    """(start [T], end [T]): for each step of one world's window [T], the first and last step of
    the episode segment it belongs to, within the window (`done[t]`: the episode ended after t)."""
    T = done.shape[0]
    t = jnp.arange(T)
    # A segment starts at 0 and after every done; it ends at a done or at the window's last step.
    starts_here = jnp.concatenate([jnp.ones(1, bool), done[:-1] > 0.5])
    start = jax.lax.cummax(jnp.where(starts_here, t, 0))
    ends_here = (done > 0.5) | (t == T - 1)
    end = jax.lax.cummin(jnp.where(ends_here, t, T - 1), reverse=True)
    return start, end


def substitute_steps(key, done, strategy: str, bounds=None):
    """(tau [T], cut: bool): the step whose achieved goal substitutes for step t's goal, one per
    segment, and whether the copy ends at tau ("future") or not ("final", "episode").
    `bounds`: `segment_bounds(done)` where the caller has it already."""
    start, end = segment_bounds(done) if bounds is None else bounds
    if strategy == "final":
        return end, False
    u = jax.random.uniform(key, done.shape)[start]  # one draw per segment (read at its first step)
    tau = start + jnp.minimum(jnp.floor(u * (end - start + 1)).astype(jnp.int32), end - start)
    return tau, strategy == "future"


def _segment_sum_before(x, start):
    """Σ_{j = start[t]}^{t-1} x[j] for each t (x [T])."""
    c = jnp.cumsum(x)
    before_t = c - x
    before_start = jnp.where(start > 0, c[jnp.maximum(start - 1, 0)], 0.0)
    return before_t - before_start


def relabel_world(key, tr: Transition, goals, strategy: str):
    """One copy of one world's window [T] with substitute goals: (Transition, keep weight [T], success [T])."""
    x = tr.extras
    done = jnp.maximum(tr.termination, tr.truncation)
    bounds = segment_bounds(done)
    tau, cut = substitute_steps(key, done, strategy, bounds)
    start = bounds[0]
    goal = x["achieved_goal"][tau]  # [T, g]
    achieved = x["achieved_goal"]
    reward = jax.vmap(goals.reward)(achieved, goal, x)
    success = jax.vmap(goals.success)(achieved, goal, x).astype(jnp.float32)
    t = jnp.arange(done.shape[0])
    keep = jnp.ones_like(reward)
    if cut:
        keep = keep * (t <= tau)
    if goals.terminates_on_success:
        # The copy's episode ends at its first success for g′; its later steps are not experience.
        keep = keep * (_segment_sum_before(success, start) < 0.5)
        termination = success
    else:
        termination = tr.termination
    # Where the copy's episode ends without terminating for g′ (the collected episode ended
    # there, or a "future" copy stops at tau), it is a truncation: bootstrap from V(s′, g′).
    ends = (done > 0.5) | ((t == tau) if cut else False)
    truncation = jnp.where(ends & (termination < 0.5), 1.0, 0.0)
    relabelled = tr.replace(obs=jax.vmap(goals.observation)(tr.obs, goal),
                            next_obs=jax.vmap(goals.observation)(tr.next_obs, goal),
                            reward=reward, termination=termination, truncation=truncation)
    return relabelled, keep, success


def make_extend_batch(config: ImprovedPPOConfig):
    """on_policy.Algorithm.extend_batch: the relabelled copies of `relabelled_worlds` worlds."""

    def extend_batch(ctx: on_policy.Context, params, stats, tr: Transition, key):
        local_worlds = tr.reward.shape[1]
        if config.relabelled_worlds % ctx.sharding.num_shards:
            raise ValueError(f"ImprovedPPOConfig: the relabelled worlds ({config.relabelled_worlds}) must be a multiple "
                             f"of the number of devices ({ctx.sharding.num_shards})")
        n_relabel = config.relabelled_worlds // ctx.sharding.num_shards
        k_pick, k_goal = jax.random.split(jax.random.fold_in(key, ctx.sharding.index()))
        picked = jax.random.permutation(k_pick, local_worlds)[:n_relabel]
        # [T, n] -> [T, n * k]: every picked world k times, each copy its own goal draws.
        worlds = jnp.repeat(picked, config.relabel_k)
        sub = jax.tree_util.tree_map(lambda a: a[:, worlds], tr)
        copy_keys = jax.random.split(k_goal, worlds.shape[0])
        per_world = jax.vmap(lambda k, w: relabel_world(k, w, goals=ctx.goals, strategy=config.relabel_strategy),
                             in_axes=(0, 1), out_axes=1)
        relabelled, keep, success = per_world(copy_keys, sub)
        # The old policy's log-probabilities under g′ (the ratio's denominator), and under g.
        mean, log_std = ctx.net.distribution(params, ctx.norm(stats, relabelled.obs))
        log_prob_new_goal = networks.gaussian_log_prob(mean, log_std, relabelled.action)
        relabelled = relabelled.replace(log_prob=log_prob_new_goal)
        batch = ctx.make_batch(params, stats, relabelled)
        weight = keep
        if config.correction != "none":
            done = jnp.maximum(sub.termination, sub.truncation)
            starts = jax.vmap(lambda d: segment_bounds(d)[0], in_axes=1, out_axes=1)(done)
            log_rho = log_prob_new_goal - sub.log_prob  # π_old(a|s,g′) / π_old(a|s,g), per step
            # Per-decision products over the segment up to and including t.
            cum = jax.vmap(lambda lr, s: _segment_sum_before(lr, s) + lr, in_axes=1, out_axes=1)(log_rho, starts)
            rho = jnp.minimum(jnp.exp(cum), config.importance_clip)
            if config.correction == "weighted":
                rho = rho / jnp.maximum(jnp.sum(rho * keep, axis=1, keepdims=True)
                                        / jnp.maximum(jnp.sum(keep, axis=1, keepdims=True), 1.0), 1e-8)
            weight = keep * rho
        batch["weight"] = weight
        # success_rate: the share of kept relabelled steps that succeed for their substitute goal.
        metrics = {"relabel/success_rate": jnp.sum(success * keep) / jnp.maximum(jnp.sum(keep), 1.0),
                   "relabel/kept_share": jnp.mean(keep), "relabel/weight_mean": jnp.mean(weight)}
        return batch, metrics

    return extend_batch


def algorithm(config: ImprovedPPOConfig) -> on_policy.Algorithm:
    """Improved PPO; with nothing to relabel it is PPO's algorithm itself."""
    tx = ppo.make_optimizer(config)
    if config.relabelled_worlds == 0:
        return on_policy.Algorithm(name="improved_ppo", init_opt=tx.init, update=ppo.make_update(config, tx))
    return on_policy.Algorithm(name="improved_ppo", init_opt=tx.init, update=ppo.make_update(config, tx, weighted=True),
                               extend_batch=make_extend_batch(config), extra_fields=True)
