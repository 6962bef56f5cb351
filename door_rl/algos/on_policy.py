"""What every on-policy learner here shares: the training state, one iteration (the env's
refresh of its next starts, rollout, normalisation, GAE, the algorithm's update, the
normaliser's update, metrics) and the deterministic policy. An algorithm (PPO, TRPO, improved
PPO) supplies only an `Algorithm`: its optimiser state, its update of the parameters on a
batch, and optionally a hook that extends the batch (the relabelled goals of improved PPO)
with a state it carries across iterations (improved PPO's goal pool).

    learner = make_learner(config, vec_env, algorithm)
    ts = learner.init(key)                          # TrainState
    ts, metrics = learner.iterate(ts, n)            # n iterations, jittable, vmappable over seeds

Data parallelism: with `axis_name` (a mesh axis of `num_shards` devices, under `shard_map`)
`iterate` receives this device's slice of the worlds (`num_envs / num_shards` of them, in world
order) and all else replicated. Randomness is drawn for all worlds and sliced, the batch is
gathered so every device sees the same one, and gradients, losses and statistics are averaged
over the axis (`Sharding`): the run equals the single-device run with the same total batch to
float rounding, whatever the number of devices. `init` always builds the whole state.

Layer: algos (the learners; may import door_rl.algos and door_rl.validation, no environment).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from door_rl.algos import gae, networks, normalizer, rollout
from door_rl.algos.rollout import VecEnv


@struct.dataclass
class TrainState:
    """All of a run's state: enough to continue it exactly (and what a checkpoint holds).

    The same shape for every learner: `opt_state` is the learner's own optimiser state (PPO's
    Adam over both networks, TRPO's value-function optimiser). `algo_state` is anything else an
    algorithm carries from one iteration to the next (`Algorithm.init_state`; improved PPO's
    goal pool); None for the others, which adds no leaf to the state or its checkpoints.
    """

    params: dict
    opt_state: Any
    obs_stats: normalizer.RunningStats
    env_state: Any  # brax State of num_envs worlds
    rng: jax.Array
    iteration: jnp.ndarray  # [] int32, updates done
    algo_state: Any = None  # replicated over devices, like everything but env_state


class Sharding(NamedTuple):
    """How this device's part relates to the whole (a mesh axis under shard_map, or one device)."""

    axis_name: str | None
    num_shards: int

    def index(self):
        return jax.lax.axis_index(self.axis_name) if self.axis_name is not None else 0

    def gather_worlds(self, tree):
        """[T, local worlds, ...] leaves -> [T, all worlds, ...] on every device (world order kept)."""
        if self.axis_name is None:
            return tree
        return jax.tree_util.tree_map(lambda x: jax.lax.all_gather(x, self.axis_name, axis=1, tiled=True), tree)

    def mean(self, tree):
        return jax.lax.pmean(tree, self.axis_name) if self.axis_name is not None else tree

    def sum(self, tree):
        return jax.lax.psum(tree, self.axis_name) if self.axis_name is not None else tree


class Context(NamedTuple):
    """What an algorithm's functions get besides the batch."""

    config: Any
    net: networks.ActorCritic
    sharding: Sharding
    norm: Callable  # (obs_stats, obs) -> the networks' input
    make_batch: Callable  # (params, stats, tr: Transition [T, B]) -> batch dict [T, B, ...] (see below)
    goals: Any = None  # the environment's rollout.GoalInterface, for algorithms that relabel goals


class Algorithm(NamedTuple):
    """An on-policy algorithm, as pure functions over the shared pieces.

    init_opt(params) -> opt_state.
    update(ctx, params, opt_state, batch, key) -> (params, opt_state, losses {name: scalar}):
      batch holds [T, B, ...] arrays of this device's worlds: obs (normalised), action,
      log_prob, advantage, target, value, weight (1 for collected samples); with an
      extend_batch also collected (1 for the collected samples, 0 for the appended ones).
    extend_batch(ctx, params, stats, tr, key, algo_state) -> (batch of the same keys to append
      along the worlds axis (improved PPO's relabelled goals), metrics, algo_state), or None.
    extra_fields: names the rollout must record besides the transition (see
      `rollout.collect`), asked of the env's goal interface.
    init_state(env_state) -> the algorithm's own state across iterations (`TrainState.algo_state`,
      from the fresh env state of all worlds), or None for none. It must stay the same on every
      device (the state outside env_state is replicated): extend_batch updates it from data
      gathered over the devices and from draws that do not depend on the device.
    """

    name: str
    init_opt: Callable
    update: Callable
    extend_batch: Callable | None = None
    extra_fields: bool = False
    init_state: Callable | None = None


@dataclasses.dataclass(frozen=True)
class Learner:
    """The pure functions of a run (`init`, `iterate`) and what the outer loop needs around them."""

    config: Any
    algorithm: Algorithm
    vec_env: VecEnv
    net: networks.ActorCritic
    init: Callable  # key -> TrainState
    iterate: Callable  # (TrainState, num_iterations: static int) -> (TrainState, metrics [n])
    policy: Callable  # (params, obs_stats, obs) -> deterministic action


def make_network(config, observation_size: int, action_size: int) -> networks.ActorCritic:
    """The policy and value networks a config describes."""
    return networks.make_actor_critic(observation_size, action_size, config.policy_hidden, config.value_hidden,
                                      config.activation, config.init_log_std)


def make_learner(config, vec_env: VecEnv, algorithm: Algorithm, axis_name: str | None = None,
                 num_shards: int = 1) -> Learner:
    """The learner of `algorithm` over `vec_env` (config.num_envs worlds), on one device or a mesh axis."""
    if vec_env.num_envs != config.num_envs:
        raise ValueError(f"the environment has {vec_env.num_envs} worlds, {type(config).__name__}.num_envs is "
                         f"{config.num_envs}")
    if num_shards > 1 and axis_name is None:
        raise ValueError("num_shards > 1 needs an axis_name")
    if config.num_envs % num_shards:
        raise ValueError(f"{type(config).__name__}.num_envs ({config.num_envs}) must be a multiple of the number "
                         f"of devices ({num_shards})")
    if algorithm.extra_fields and vec_env.goals is None:
        raise ValueError(f"{algorithm.name} relabels goals: the environment has no goal interface")
    sharding = Sharding(axis_name, num_shards)
    local_envs = config.num_envs // num_shards
    net = make_network(config, vec_env.observation_size, vec_env.action_size)

    def norm(stats, obs):
        return normalizer.normalize(stats, obs) if config.normalize_observations else obs

    def make_batch(params, stats, tr: rollout.Transition) -> dict:
        """Normalised observations, GAE advantages and value targets of a [T, B] trajectory."""
        obs_n, next_obs_n = norm(stats, tr.obs), norm(stats, tr.next_obs)
        values = net.value_of(params, obs_n)
        next_values = net.value_of(params, next_obs_n)
        adv, targets = gae.compute_gae(tr.reward * config.reward_scaling, values, next_values, tr.termination,
                                       tr.truncation, config.gamma, config.gae_lambda)
        return {"obs": obs_n, "action": tr.action, "log_prob": tr.log_prob, "advantage": adv, "target": targets,
                "value": values, "weight": jnp.ones_like(adv)}

    ctx = Context(config=config, net=net, sharding=sharding, norm=norm, make_batch=make_batch, goals=vec_env.goals)

    def init(key):
        k_net, k_env, k_run = jax.random.split(key, 3)
        params = net.init(k_net, vec_env.observation_size)
        env_state = vec_env.reset(k_env)
        algo_state = algorithm.init_state(env_state) if algorithm.init_state is not None else None
        return TrainState(params=params, opt_state=algorithm.init_opt(params),
                          obs_stats=normalizer.init(vec_env.observation_size), env_state=env_state,
                          rng=k_run, iteration=jnp.zeros((), jnp.int32), algo_state=algo_state)

    def one_iteration(ts: TrainState, _):
        rng, k_roll, k_update = jax.random.split(ts.rng, 3)
        stats = ts.obs_stats

        def act(k, obs):
            mean, log_std = net.distribution(ts.params, norm(stats, obs))
            # Noise for every world of the run, then this device's slice: the draws do not
            # depend on how the worlds are spread over devices.
            noise = jax.random.normal(k, (config.num_envs, vec_env.action_size))
            noise = jax.lax.dynamic_slice_in_dim(noise, sharding.index() * local_envs, local_envs)
            return networks.action_from_noise(mean, log_std, noise)

        goals = vec_env.goals if algorithm.extra_fields else None
        # New starts for the worlds that finish during this rollout (once per iteration, not per step).
        env_state = vec_env.refresh(ts.env_state)
        env_state, tr = rollout.collect(vec_env.step, act, env_state, k_roll, config.unroll_length, goals=goals)
        batch = make_batch(ts.params, stats, tr)
        extra_metrics = {}
        algo_state = ts.algo_state
        if algorithm.extend_batch is not None:
            # Its own key (folded from the update's), so the collected batch's draws do not move.
            extra, extra_metrics, algo_state = algorithm.extend_batch(ctx, ts.params, stats, tr,
                                                                      jax.random.fold_in(k_update, 7), algo_state)
            # Which samples were collected (the update's diagnostics keep them apart from the added ones).
            batch = {**batch, "collected": jnp.ones_like(batch["weight"])}
            extra = {**extra, "collected": jnp.zeros_like(extra["weight"])}
            batch = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b], axis=1), batch, extra)
        params, opt_state, losses = algorithm.update(ctx, ts.params, ts.opt_state, batch, k_update)
        # The normaliser learns from this rollout after the update, so that the update used the
        # same statistics the actions were sampled with.
        count, mean, m2 = normalizer.batch_moments(tr.obs)
        if axis_name is not None:
            count, mean, m2 = _merge_over_axis(count, mean, m2, axis_name)
        new_stats = normalizer.merge(stats, count, mean, m2)
        summary = sharding.sum(rollout.episode_summary(tr.episode))
        reward_mean = sharding.mean(jnp.mean(tr.reward))
        metrics = {**{f"loss/{k}": v for k, v in losses.items()}, **{f"episodes/{k}": v for k, v in summary.items()},
                   **extra_metrics, "train/reward_mean": reward_mean,
                   "train/action_std": jnp.mean(jnp.exp(ts.params["policy"]["log_std"]))}
        ts = TrainState(params=params, opt_state=opt_state, obs_stats=new_stats, env_state=env_state, rng=rng,
                        iteration=ts.iteration + 1, algo_state=algo_state)
        return ts, metrics

    def iterate(ts: TrainState, num_iterations: int, active=None):
        if active is None:
            return jax.lax.scan(one_iteration, ts, None, length=num_iterations)
        # Only the first `active` (a traced count) of the `num_iterations` run; the others pass
        # the state through with zero metrics. One compiled chunk length then serves a run's
        # shorter last chunk too, instead of compiling the whole iteration a second time.
        _, metric_shapes = jax.eval_shape(one_iteration, ts, None)

        def skip(t):
            return t, jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), metric_shapes)

        def step(t, i):
            return jax.lax.cond(i < active, lambda u: one_iteration(u, None), skip, t)

        return jax.lax.scan(step, ts, jnp.arange(num_iterations))

    def policy(params, obs_stats, obs):
        mean, _ = net.distribution(params, norm(obs_stats, obs))
        return networks.deterministic_action(mean)

    return Learner(config=config, algorithm=algorithm, vec_env=vec_env, net=net, init=init, iterate=iterate,
                   policy=policy)


def explained_variance(values, targets):
    """1 - Var[target - V] / Var[target] (CleanRL's diagnostic): 1 is a perfect value function, <= 0 none."""
    var = jnp.var(targets)
    return jnp.where(var > 0, 1.0 - jnp.var(targets - values) / jnp.where(var > 0, var, 1.0), jnp.nan)


def _merge_over_axis(count, mean, m2, axis_name):
    """Batch moments of the union of all devices' batches (equal counts on every device)."""
    total = jax.lax.psum(count, axis_name)
    global_mean = jax.lax.psum(mean * count, axis_name) / total
    m2 = jax.lax.psum(m2 + count * (mean - global_mean) ** 2, axis_name)
    return total, global_mean, m2


def env_steps(config, iteration) -> int:
    """Environment steps per seed after `iteration` updates."""
    return int(iteration) * config.batch_size
