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
- Correction (`correction`): "none" treats the copies as collected under g′; "one_step_clip"
  does too but keeps the collected π_old(a|s,g) as the ratio's denominator, so that PPO's clip
  bounds the one-step ratio π_θ(a|s,g′) / π_old(a|s,g) (the other reading of "no correction");
  "per_decision"
  weighs step t by min(c, Π_{j=s..t} π_old(a_j|s_j,g′) / π_old(a_j|s_j,g)) over its segment
  from its start s; "weighted" divides those weights by their mean over the copies at the
  same step (self-normalised, as in Hindsight Policy Gradients).
- An unroll window can cut an episode: a segment begun before the window has only its steps
  in the window to draw goals from, and one that runs past the window's end draws from its
  steps so far ("final" is then the last achieved goal in the window). The window's last step
  is bootstrapped from V(s′, g′) as it is for the collected batch.
- Pool (`pool`): "batch" is the above. "ring" keeps a ring buffer of achieved goals across
  iterations in the training state (`TrainState.algo_state`: goals [pool_size, g], the next
  slot to write, the count of filled slots). Each iteration every world of the run writes the
  achieved goal of one step drawn uniformly from its window (a random `pool_size` of them if
  there are more worlds) over the oldest entries; then every copy draws, per segment, g′
  uniformly from the filled entries, and is not cut (no τ on its own trajectory: "episode"'s
  treatment). Writing before drawing means the pool is never empty when drawn from, and this
  rollout's goals are candidates too. The writes are gathered over devices and drawn with a
  key that does not depend on the device, so every device holds the same pool.

With `relabel_share` 0 this is plain PPO, exactly (the same functions, the same draws).

Layer: algos (the learners; may import door_rl.algos and door_rl.validation, no environment).
"""

from __future__ import annotations

import functools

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


def relabel_world(key, tr: Transition, goals, strategy: str, pool=None):
    """One copy of one world's window [T] with substitute goals: (Transition, keep weight [T], success [T]).
    With a goal `pool` (pool "ring") each segment's goal is drawn from it instead, the copy not cut."""
    x = tr.extras
    done = jnp.maximum(tr.termination, tr.truncation)
    bounds = segment_bounds(done)
    start = bounds[0]
    if pool is None:
        tau, cut = substitute_steps(key, done, strategy, bounds)
        goal = x["achieved_goal"][tau]  # [T, g]
    else:
        tau, cut = None, False
        goal = draw_from_pool(key, pool, start)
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


# ----------------------------------------------------------------------------- the goal pool (pool "ring")
# Folded into the iteration's relabelling key for the pool's writes: beyond any device index,
# so it never equals the key a device folds its own index into (the writes must not depend on it).
_POOL_WRITE = 0x7FFF_FFFF


def init_pool(config: ImprovedPPOConfig, env_state) -> dict:
    """An empty goal pool: goals [pool_size, g], write (the next slot) and count (filled slots), [] int32.
    The goal's size and dtype are those of the goal record's placeholder in the fresh env state."""
    achieved = env_state.info["goal_record"]["achieved_goal"]  # [worlds, g]
    return {"goals": jnp.zeros((config.pool_size,) + achieved.shape[1:], achieved.dtype),
            "write": jnp.zeros((), jnp.int32), "count": jnp.zeros((), jnp.int32)}


def write_pool(pool: dict, new_goals) -> dict:
    """The pool with `new_goals` [n, g] (n <= pool_size: distinct slots) written from its write
    index on, wrapping round over the oldest entries."""
    size, n = pool["goals"].shape[0], new_goals.shape[0]
    slots = (pool["write"] + jnp.arange(n, dtype=jnp.int32)) % size
    return {"goals": pool["goals"].at[slots].set(new_goals), "write": (pool["write"] + n) % size,
            "count": jnp.minimum(pool["count"] + n, size)}


def goals_to_write(key, achieved, sharding: on_policy.Sharding, num_envs: int, pool_size: int):
    """[min(pool_size, num_envs), g]: every world's achieved goal at a step drawn uniformly from
    its window (`achieved`: this device's [T, worlds, g]), gathered over the devices in world
    order; a random pool_size of them when there are more worlds. The same on every device.

    One goal per world and iteration, not the window's T x worlds: those would overwrite a pool
    of the default size every iteration (2048 worlds x 32 steps), leaving it no memory of
    earlier ones; this way it spans pool_size / num_envs iterations."""
    T, local = achieved.shape[:2]
    k_step, k_subset = jax.random.split(key)
    # Steps drawn for all worlds and sliced, as the actions' noise is: independent of the devices.
    steps = jax.lax.dynamic_slice_in_dim(jax.random.randint(k_step, (num_envs,), 0, T),
                                         sharding.index() * local, local)
    mine = achieved[steps, jnp.arange(local)]  # [worlds, g]
    every = sharding.gather_worlds(mine[None])[0]  # [num_envs, g]
    if pool_size < num_envs:
        every = every[jax.random.permutation(k_subset, num_envs)[:pool_size]]
    return every


def draw_from_pool(key, pool: dict, start):
    """[T, g]: one goal per segment (`start`: each step's segment start, `segment_bounds`), drawn
    uniformly from the pool's filled entries. The pool is written before it is drawn from, so
    count >= 1 here."""
    u = jax.random.uniform(key, start.shape)[start]  # one draw per segment (read at its first step)
    count = pool["count"]
    index = jnp.minimum(jnp.floor(u * count).astype(jnp.int32), count - 1)
    return pool["goals"][index]


def make_extend_batch(config: ImprovedPPOConfig):
    """on_policy.Algorithm.extend_batch: the relabelled copies of `relabelled_worlds` worlds
    (`algo_state`: the goal pool with pool "ring", None with "batch")."""

    def extend_batch(ctx: on_policy.Context, params, stats, tr: Transition, key, algo_state=None):
        local_worlds = tr.reward.shape[1]
        if config.relabelled_worlds % ctx.sharding.num_shards:
            raise ValueError(f"ImprovedPPOConfig: the relabelled worlds ({config.relabelled_worlds}) must be a multiple "
                             f"of the number of devices ({ctx.sharding.num_shards})")
        n_relabel = config.relabelled_worlds // ctx.sharding.num_shards
        k_pick, k_goal = jax.random.split(jax.random.fold_in(key, ctx.sharding.index()))
        pool = None
        if config.pool == "ring":
            # This iteration's goals go in before the draws (see the module's docstring).
            pool = write_pool(algo_state, goals_to_write(jax.random.fold_in(key, _POOL_WRITE),
                                                         tr.extras["achieved_goal"], ctx.sharding, config.num_envs,
                                                         config.pool_size))
        picked = jax.random.permutation(k_pick, local_worlds)[:n_relabel]
        # [T, n] -> [T, n * k]: every picked world k times, each copy its own goal draws.
        worlds = jnp.repeat(picked, config.relabel_k)
        sub = jax.tree_util.tree_map(lambda a: a[:, worlds], tr)
        copy_keys = jax.random.split(k_goal, worlds.shape[0])
        per_world = jax.vmap(lambda k, w: relabel_world(k, w, goals=ctx.goals, strategy=config.relabel_strategy,
                                                        pool=pool),
                             in_axes=(0, 1), out_axes=1)
        relabelled, keep, success = per_world(copy_keys, sub)
        # The old policy's log-probabilities under g′ (the ratio's denominator), and under g.
        mean, log_std = ctx.net.distribution(params, ctx.norm(stats, relabelled.obs))
        log_prob_new_goal = networks.gaussian_log_prob(mean, log_std, relabelled.action)
        if config.correction != "one_step_clip":
            relabelled = relabelled.replace(log_prob=log_prob_new_goal)
        # else the collected π_old(a|s,g) stays the ratio's denominator: PPO's clip then bounds
        # π_θ(a|s,g′) / π_old(a|s,g), a one-step importance ratio, and acts as the correction.
        batch = ctx.make_batch(params, stats, relabelled)
        weight = keep
        if config.correction in ("per_decision", "weighted"):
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
        if pool is not None:
            metrics["relabel/pool_fill"] = pool["count"] / config.pool_size  # filled share of the pool
        return batch, metrics, pool

    return extend_batch


def algorithm(config: ImprovedPPOConfig) -> on_policy.Algorithm:
    """Improved PPO; with nothing to relabel it is PPO's algorithm itself."""
    tx = ppo.make_optimizer(config)
    if config.relabelled_worlds == 0:
        return on_policy.Algorithm(name="improved_ppo", init_opt=tx.init, update=ppo.make_update(config, tx))
    # Only pool "ring" carries a state: "batch" runs keep the state (and checkpoints) they always had.
    init_state = functools.partial(init_pool, config) if config.pool == "ring" else None
    return on_policy.Algorithm(name="improved_ppo", init_opt=tx.init, update=ppo.make_update(config, tx, weighted=True),
                               extend_batch=make_extend_batch(config), extra_fields=True, init_state=init_state)
