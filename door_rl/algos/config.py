"""Configuration of the learners (`PPOConfig`).

Frozen dataclasses, validated on construction with messages naming the field and its range;
one source for the code, the `door-rl train` options (their help is the Attributes below) and
the `config.json` saved with every run. The env fields a config names (`env_name`,
`env_overrides`) are checked by the layer that builds the environment
(`door_rl.training.env_spec.check_env_fields`), not here.

Layer: algos. Imports nothing but the standard library and door_rl.validation (no jax), so the
command line builds its options without loading jax.
"""

from __future__ import annotations

import dataclasses

from door_rl.validation import check_int, check_known_fields, check_range

# The hidden layers' activations (door_rl.algos.networks maps each name to its function).
ACTIVATIONS = ("tanh", "relu", "silu", "elu")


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
      entropy_max_log_std: the bonus counts each action's log std only up to this value. The env
        clips actions to [-1, 1]; past a std of about 1 most samples sit on the bounds, so more
        Gaussian entropy buys no exploration, and with nothing pulling back the bonus would grow
        the std without limit (a DoorOpen run's rose from 0.6 to 6.4). The policy's std itself is
        not bounded; only the bonus stops pushing it.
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
    entropy_max_log_std: float = 0.0
    normalize_observations: bool = True
    normalize_advantages: bool = True
    reward_scaling: float = 1.0
    policy_hidden: tuple = (256, 256)
    value_hidden: tuple = (256, 256)
    activation: str = "tanh"
    init_log_std: float = -0.5

    def __post_init__(self):
        if not isinstance(self.env_name, str) or not self.env_name:
            raise ValueError(f"PPOConfig.env_name must be a registered environment's name, got {self.env_name!r}")
        object.__setattr__(self, "env_overrides", _as_pairs(self.env_overrides))
        object.__setattr__(self, "policy_hidden", tuple(int(w) for w in self.policy_hidden))
        object.__setattr__(self, "value_hidden", tuple(int(w) for w in self.value_hidden))
        for name, lo, hi in (("num_envs", 1, 1 << 20), ("unroll_length", 1, 10_000), ("num_minibatches", 1, 1 << 16),
                             ("update_epochs", 1, 1000), ("total_env_steps", 1, 1 << 50)):
            check_int(f"PPOConfig.{name}", getattr(self, name), lo, hi)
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
        check_range("PPOConfig.entropy_max_log_std", self.entropy_max_log_std, -10.0, 2.0)
        check_range("PPOConfig.reward_scaling", self.reward_scaling, 1e-6, 1e6)
        check_range("PPOConfig.init_log_std", self.init_log_std, -10.0, 2.0)
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"PPOConfig.activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        for field in ("policy_hidden", "value_hidden"):
            widths = getattr(self, field)
            if not widths or any(w < 1 or w > 65536 for w in widths):
                raise ValueError(f"PPOConfig.{field} must be 1 to n widths in [1, 65536], got {widths}")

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
        check_known_fields("PPOConfig", d, {f.name for f in dataclasses.fields(cls)})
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
