"""Proximal policy optimisation (the paper's eq. 6) over the batched MJX environment, in one jit.

`make_train(config)` returns a pure `train(key) -> (TrainState, metrics)`; `jax.vmap(train)`
trains several seeds in one compile. `make_learner(config)` exposes the pieces the chunked outer
loop in `door_rl.train` needs: `init(key)`, `run(state, n)` (n iterations, jittable) and the
deterministic policy. Only `ppo_loss` and `update` are PPO's own; collection, GAE, networks and
normalisation are the shared modules of `door_rl.algos`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from door_rl import envs
from door_rl.algos import gae, networks, normalizer, rollout
from door_rl.envs.wrappers import make_batched
from door_rl.validation import check_range


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Everything that defines a PPO run (saved with it; changing a field recompiles).

    Attributes:
      env_name: a registered environment ("DoorReach", "DoorOpen", "PointReach").
      env_overrides: EnvConfig fields to change, as (name, value) pairs, e.g. (("episode_length", 100),).
      num_envs: parallel worlds per seed.
      unroll_length: steps per world collected before each update.
      num_minibatches: minibatches the num_envs x unroll_length batch is split into.
      update_epochs: passes over the batch per update.
      total_env_steps: environment steps per seed; rounded down to whole iterations.
      learning_rate: Adam's step size.
      lr_schedule: "constant" or "linear" (decays to 0 over the run).
      max_grad_norm: global gradient-norm clip.
      gamma: discount per step.
      gae_lambda: GAE's lambda.
      clip_eps: the surrogate's ratio clip epsilon (eq. 6).
      value_coef: weight of the value loss.
      entropy_coef: weight of the entropy bonus.
      normalize_observations: keep running mean/std of observations and feed the networks z-scores.
      normalize_advantages: z-score advantages per minibatch.
      reward_scaling: rewards are multiplied by this before GAE.
      policy_hidden, value_hidden: hidden-layer widths.
      activation: "tanh", "relu", "silu" or "elu".
      init_log_std: initial log standard deviation of the Gaussian policy.
    """

    env_name: str = "DoorReach"
    env_overrides: tuple = ()
    num_envs: int = 2048
    unroll_length: int = 32
    num_minibatches: int = 16
    update_epochs: int = 4
    total_env_steps: int = 20_000_000
    learning_rate: float = 3e-4
    lr_schedule: str = "constant"
    max_grad_norm: float = 0.5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    value_coef: float = 0.5
    entropy_coef: float = 0.0
    normalize_observations: bool = True
    normalize_advantages: bool = True
    reward_scaling: float = 1.0
    policy_hidden: tuple = (256, 256)
    value_hidden: tuple = (256, 256)
    activation: str = "tanh"
    init_log_std: float = -0.5

    def __post_init__(self):
        if self.env_name not in envs.names():
            raise ValueError(f"PPOConfig.env_name must be one of {envs.names()}, got {self.env_name!r}")
        object.__setattr__(self, "env_overrides", _as_pairs(self.env_overrides))
        object.__setattr__(self, "policy_hidden", tuple(int(w) for w in self.policy_hidden))
        object.__setattr__(self, "value_hidden", tuple(int(w) for w in self.value_hidden))
        for name, lo, hi in (("num_envs", 1, 1 << 20), ("unroll_length", 1, 10_000), ("num_minibatches", 1, 1 << 16),
                             ("update_epochs", 1, 1000), ("total_env_steps", 1, 1 << 50)):
            _check_int(f"PPOConfig.{name}", getattr(self, name), lo, hi)
        batch = self.num_envs * self.unroll_length
        if batch % self.num_minibatches:
            raise ValueError(f"PPOConfig.num_minibatches ({self.num_minibatches}) must divide num_envs x unroll_length "
                             f"({self.num_envs} x {self.unroll_length} = {batch})")
        if self.total_env_steps < batch:
            raise ValueError(f"PPOConfig.total_env_steps must be at least num_envs x unroll_length = {batch}, "
                             f"got {self.total_env_steps}")
        check_range("PPOConfig.learning_rate", self.learning_rate, 1e-8, 1.0)
        if self.lr_schedule not in ("constant", "linear"):
            raise ValueError(f"PPOConfig.lr_schedule must be 'constant' or 'linear', got {self.lr_schedule!r}")
        check_range("PPOConfig.max_grad_norm", self.max_grad_norm, 1e-6, 1e6)
        check_range("PPOConfig.gamma", self.gamma, 0.0, 1.0)
        check_range("PPOConfig.gae_lambda", self.gae_lambda, 0.0, 1.0)
        check_range("PPOConfig.clip_eps", self.clip_eps, 1e-4, 1.0)
        check_range("PPOConfig.value_coef", self.value_coef, 0.0, 1e3)
        check_range("PPOConfig.entropy_coef", self.entropy_coef, 0.0, 10.0)
        check_range("PPOConfig.reward_scaling", self.reward_scaling, 1e-6, 1e6)
        check_range("PPOConfig.init_log_std", self.init_log_std, -10.0, 2.0)
        if self.activation not in networks.ACTIVATIONS:
            raise ValueError(f"PPOConfig.activation must be one of {sorted(networks.ACTIVATIONS)}, got {self.activation!r}")
        for field in ("policy_hidden", "value_hidden"):
            widths = getattr(self, field)
            if not widths or any(w < 1 or w > 65536 for w in widths):
                raise ValueError(f"PPOConfig.{field} must be 1 to n widths in [1, 65536], got {widths}")
        envs.default_config(self.env_name, **dict(self.env_overrides))  # names and ranges of the env fields

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.unroll_length

    @property
    def num_iterations(self) -> int:
        return self.total_env_steps // self.batch_size

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["env_overrides"] = dict(self.env_overrides)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "PPOConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown PPOConfig field(s) {unknown}; known: {sorted(known)}")
        return cls(**d)

    def replace(self, **changes) -> "PPOConfig":
        return dataclasses.replace(self, **changes)


def _as_pairs(overrides) -> tuple:
    items = overrides.items() if isinstance(overrides, dict) else overrides
    pairs = []
    for item in items:
        name, value = item
        pairs.append((str(name), tuple(value) if isinstance(value, list) else value))
    return tuple(sorted(pairs))


def _check_int(name, value, lo, hi):
    if isinstance(value, bool) or not isinstance(value, int) or not (lo <= value <= hi):
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")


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


def ppo_loss(net: networks.ActorCritic, params, batch: dict, config: PPOConfig):
    """Total loss on a minibatch {obs (normalised), action, log_prob, advantage, target} and its terms."""
    mean, log_std = net.distribution(params, batch["obs"])
    new_log_prob = networks.gaussian_log_prob(mean, log_std, batch["action"])
    values = net.value_of(params, batch["obs"])
    adv = batch["advantage"]
    if config.normalize_advantages:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    entropy = jnp.broadcast_to(networks.gaussian_entropy(log_std), new_log_prob.shape)
    terms = ppo_loss_terms(new_log_prob, batch["log_prob"], adv, values, batch["target"], entropy, config.clip_eps)
    total = terms["policy"] + config.value_coef * terms["value"] - config.entropy_coef * terms["entropy"]
    return total, {**terms, "total": total}


# ----------------------------------------------------------------------------- the learner
@dataclasses.dataclass(frozen=True)
class Learner:
    """The pure functions of a PPO run (`init`, `run`) and what the outer loop needs around them."""

    config: PPOConfig
    env: Any  # the raw environment
    net: networks.ActorCritic
    init: Callable  # key -> TrainState
    run: Callable  # (TrainState, num_iterations: static int) -> (TrainState, metrics [n])
    policy: Callable  # (params, obs_stats, obs) -> deterministic action


def make_env(config: PPOConfig, num_seeds: int = 1, extra_worlds: int = 0):
    """The raw environment of a run, with MuJoCo Warp's shared buffers sized for all its worlds."""
    overrides = dict(config.env_overrides)
    overrides.setdefault("max_worlds", max(config.num_envs * num_seeds, extra_worlds))
    return envs.make(config.env_name, **overrides)


def make_learner(config: PPOConfig, env=None, axis_name: str | None = None) -> Learner:
    """Builds the learner. `axis_name`: average gradients and statistics over this mapped axis."""
    env = env if env is not None else make_env(config)
    batched_reset, batched_step, _ = make_batched(env, config.num_envs)
    net = networks.make_actor_critic(env.observation_size, env.action_size, config.policy_hidden,
                                     config.value_hidden, config.activation, config.init_log_std)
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

    def iterate(ts: TrainState, _):
        rng, k_roll, k_update = jax.random.split(ts.rng, 3)
        stats = ts.obs_stats

        def act(k, obs):
            mean, log_std = net.distribution(ts.params, norm(stats, obs))
            return networks.sample_action(k, mean, log_std)

        env_state, tr = rollout.collect(batched_step, act, ts.env_state, k_roll, config.unroll_length)
        obs_n, next_obs_n = norm(stats, tr.obs), norm(stats, tr.next_obs)
        values = net.value_of(ts.params, obs_n)
        next_values = net.value_of(ts.params, next_obs_n)
        adv, targets = gae.compute_gae(tr.reward * config.reward_scaling, values, next_values, tr.termination,
                                       tr.truncation, config.gamma, config.gae_lambda)
        batch = {"obs": obs_n, "action": tr.action, "log_prob": tr.log_prob, "advantage": adv, "target": targets}
        batch = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), batch)
        params, opt_state, losses = update(ts.params, ts.opt_state, batch, k_update)
        # The normaliser learns from this rollout after the update, so that the update used the
        # same statistics the actions were sampled with.
        count, mean, m2 = normalizer.batch_moments(tr.obs)
        if axis_name is not None:
            count, mean, m2 = _merge_over_axis(count, mean, m2, axis_name)
        new_stats = normalizer.merge(stats, count, mean, m2)
        summary = rollout.episode_summary(tr.episode)
        if axis_name is not None:
            summary = jax.lax.psum(summary, axis_name)
            losses = jax.lax.pmean(losses, axis_name)
        metrics = {**{f"loss/{k}": v for k, v in losses.items()}, **{f"episodes/{k}": v for k, v in summary.items()},
                   "train/reward_mean": jnp.mean(tr.reward), "train/action_std": jnp.mean(
                       jnp.exp(ts.params["policy"]["log_std"]))}
        ts = TrainState(params=params, opt_state=opt_state, obs_stats=new_stats, env_state=env_state, rng=rng,
                        iteration=ts.iteration + 1)
        return ts, metrics

    def update(params, opt_state, batch, key):
        n = config.batch_size
        mb = n // config.num_minibatches

        def minibatch_step(carry, minibatch):
            params, opt_state = carry
            grads, aux = jax.grad(lambda p: ppo_loss(net, p, minibatch, config), has_aux=True)(params)
            if axis_name is not None:
                grads = jax.lax.pmean(grads, axis_name)
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), aux

        def epoch(carry, k):
            perm = jax.random.permutation(k, n)
            shuffled = jax.tree_util.tree_map(lambda x: x[perm].reshape((config.num_minibatches, mb) + x.shape[1:]),
                                              batch)
            return jax.lax.scan(minibatch_step, carry, shuffled)

        (params, opt_state), aux = jax.lax.scan(epoch, (params, opt_state),
                                                jax.random.split(key, config.update_epochs))
        return params, opt_state, jax.tree_util.tree_map(jnp.mean, aux)

    def run(ts: TrainState, num_iterations: int):
        return jax.lax.scan(iterate, ts, None, length=num_iterations)

    def policy(params, obs_stats, obs):
        mean, _ = net.distribution(params, norm(obs_stats, obs))
        return networks.deterministic_action(mean)

    return Learner(config=config, env=env, net=net, init=init, run=run, policy=policy)


def _merge_over_axis(count, mean, m2, axis_name):
    """Batch moments of the union of all devices' batches (equal counts on every device)."""
    total = jax.lax.psum(count, axis_name)
    global_mean = jax.lax.psum(mean * count, axis_name) / total
    m2 = jax.lax.psum(m2 + count * (mean - global_mean) ** 2, axis_name)
    return total, global_mean, m2


def make_train(config: PPOConfig, env=None) -> Callable:
    """A pure `train(key) -> (TrainState, metrics [num_iterations])`; vmap it over keys for seeds."""
    learner = make_learner(config, env)

    def train(key):
        return learner.run(learner.init(key), config.num_iterations)

    return train


def env_steps(config: PPOConfig, iteration) -> int:
    """Environment steps per seed after `iteration` updates."""
    return int(iteration) * config.batch_size


__all__ = ["PPOConfig", "TrainState", "Learner", "make_learner", "make_train", "make_env", "ppo_loss", "ppo_loss_terms",
           "env_steps"]
