"""Configuration of the learners: `PPOConfig`, `TRPOConfig`, `ImprovedPPOConfig`, each an
`OnPolicyConfig` (the fields every learner shares: environment, batch, discounting, networks)
plus its algorithm's own fields.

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
class OnPolicyConfig:
    """What every on-policy learner here shares (saved with a run; changing a field recompiles).

    Attributes:
      env_name: a registered environment ("DoorReach", "DoorOpen", "PointReach").
      env_overrides: EnvConfig fields to change, as (name, value) pairs, e.g. (("episode_length", 100),).
      reward_overrides: RewardScales fields to change (the reward's weights, docs/rewards.md), as
        (name, value) pairs or a dict, e.g. {"door_overspeed": 1.0}; empty keeps the env's defaults.
      randomization_overrides: ranges of the episode draws to train on (`Randomization` fields:
        [lo, hi], or a number for `right_hinge_probability` and `arm_start_noise_rad`), as pairs
        or a dict, e.g. {"grasp_friction": [0.6, 1.8]}; empty keeps the env's defaults. The
        run's evaluations draw from the same ranges.
      num_envs: parallel worlds per seed.
      unroll_length: steps per world collected before each update.
      total_env_steps: environment steps per seed; rounded down to whole iterations.
      gamma: discount per step.
      gae_lambda: GAE's lambda.
      normalize_observations: keep running mean/std of observations and feed the networks z-scores.
      normalize_advantages: z-score advantages (per minibatch in PPO, per batch in TRPO).
      reward_scaling: rewards are multiplied by this before GAE.
      policy_hidden, value_hidden: hidden-layer widths.
      activation: "tanh", "relu", "silu" or "elu".
      init_log_std: initial log standard deviation of the Gaussian policy.
    """

    env_name: str = "DoorReach"
    env_overrides: tuple = ()
    reward_overrides: tuple = ()
    randomization_overrides: tuple = ()
    num_envs: int = 2048
    unroll_length: int = 32
    total_env_steps: int = 20_000_000
    gamma: float = 0.99
    gae_lambda: float = 0.95
    normalize_observations: bool = True
    normalize_advantages: bool = True
    reward_scaling: float = 1.0
    policy_hidden: tuple = (256, 256)
    value_hidden: tuple = (256, 256)
    activation: str = "tanh"
    init_log_std: float = -0.5

    ALGO = ""  # the registry name (door_rl.algos.registry)

    def _name(self, field: str) -> str:
        return f"{type(self).__name__}.{field}"

    def __post_init__(self):
        n = self._name
        if not isinstance(self.env_name, str) or not self.env_name:
            raise ValueError(f"{n('env_name')} must be a registered environment's name, got {self.env_name!r}")
        object.__setattr__(self, "env_overrides", _as_pairs(self.env_overrides))
        object.__setattr__(self, "reward_overrides", _as_pairs(self.reward_overrides))
        object.__setattr__(self, "randomization_overrides", _as_pairs(self.randomization_overrides))
        object.__setattr__(self, "policy_hidden", tuple(int(w) for w in self.policy_hidden))
        object.__setattr__(self, "value_hidden", tuple(int(w) for w in self.value_hidden))
        for name, lo, hi in (("num_envs", 1, 1 << 20), ("unroll_length", 1, 10_000), ("total_env_steps", 1, 1 << 50)):
            check_int(n(name), getattr(self, name), lo, hi)
        batch = self.num_envs * self.unroll_length
        if self.total_env_steps < batch:
            raise ValueError(f"{n('total_env_steps')} must be at least num_envs x unroll_length = {batch}, "
                             f"got {self.total_env_steps}")
        check_range(n("gamma"), self.gamma, 0.0, 1.0)
        check_range(n("gae_lambda"), self.gae_lambda, 0.0, 1.0)
        check_range(n("reward_scaling"), self.reward_scaling, 1e-6, 1e6)
        check_range(n("init_log_std"), self.init_log_std, -10.0, 2.0)
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"{n('activation')} must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        for field in ("policy_hidden", "value_hidden"):
            widths = getattr(self, field)
            if not widths or any(w < 1 or w > 65536 for w in widths):
                raise ValueError(f"{n(field)} must be 1 to n widths in [1, 65536], got {widths}")

    @property
    def batch_size(self) -> int:
        """Environment steps collected per iteration (and per seed)."""
        return self.num_envs * self.unroll_length

    @property
    def num_iterations(self) -> int:
        return self.total_env_steps // self.batch_size

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["env_overrides"] = dict(self.env_overrides)
        d["reward_overrides"] = dict(self.reward_overrides)
        d["randomization_overrides"] = {k: list(v) if isinstance(v, tuple) else v
                                        for k, v in self.randomization_overrides}
        return d

    @classmethod
    def from_dict(cls, d: dict):
        check_known_fields(cls.__name__, d, {f.name for f in dataclasses.fields(cls)})
        return cls(**d)

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass(frozen=True)
class PPOConfig(OnPolicyConfig):
    """PPO (the paper's eq. 6): the clipped surrogate, minibatch epochs with Adam.

    Attributes:
      num_minibatches: minibatches the num_envs x unroll_length batch is split into.
      update_epochs: passes over the batch per update.
      learning_rate: Adam's step size.
      lr_schedule: "constant" or "linear" (decays to 0 over the run).
      max_grad_norm: global gradient-norm clip.
      clip_eps: the surrogate's ratio clip epsilon (eq. 6).
      value_coef: weight of the value loss.
      value_clip: clip the value function's change per update to this (CleanRL's clip_vloss, the
        value's own scale); 0 turns it off.
      target_kl: stop an update's epochs once an epoch's mean approximate KL exceeds this
        (CleanRL's target_kl); 0 turns it off.
      dual_clip: for samples with a negative advantage the surrogate is bounded below by
        dual_clip x advantage (dual-clip PPO, Ye et al. 2020), so a sample whose ratio has grown
        far past 1 + clip_eps stops pulling; 0 turns it off, otherwise it must exceed 1. Plain PPO
        rarely needs it; improved PPO's relabelled samples, whose actions were drawn for another
        goal, can have ratios that grow without bound (docs/improved_ppo.md).
      entropy_coef: weight of the entropy bonus.
      entropy_max_log_std: the bonus counts each action's log std only up to this value. The env
        clips actions to [-1, 1]; past a std of about 1 most samples sit on the bounds, so more
        Gaussian entropy buys no exploration, and with nothing pulling back the bonus would grow
        the std without limit (a DoorOpen run's rose from 0.6 to 6.4). The policy's std itself is
        not bounded; only the bonus stops pushing it.
      action_bound_coef: weight of a loss on the policy's mean action past `action_bound`
        (mean over the batch of the sum over entries of max(|mean| - bound, 0)²). The env clips
        actions to [-1, 1], so a mean at 3 acts like a mean at 1 and nothing in the surrogate pulls
        it back: the policy drifts into bang-bang control (docs/rewards.md, "Saturated actions: the bound loss").
        0 turns it off.
      action_bound: where that loss starts, in action units (0 < bound <= 1).
    """

    num_minibatches: int = 16
    update_epochs: int = 4
    learning_rate: float = 3e-4
    lr_schedule: str = "constant"
    max_grad_norm: float = 0.5
    clip_eps: float = 0.2
    value_coef: float = 0.5
    value_clip: float = 0.0
    target_kl: float = 0.0
    dual_clip: float = 0.0
    entropy_coef: float = 0.0
    entropy_max_log_std: float = 0.0
    action_bound_coef: float = 0.0
    action_bound: float = 0.9

    ALGO = "ppo"

    def __post_init__(self):
        super().__post_init__()
        n = self._name
        for name, lo, hi in (("num_minibatches", 1, 1 << 16), ("update_epochs", 1, 1000)):
            check_int(n(name), getattr(self, name), lo, hi)
        batch = self.num_envs * self.unroll_length
        if batch % self.num_minibatches:
            raise ValueError(f"{n('num_minibatches')} ({self.num_minibatches}) must divide num_envs x unroll_length "
                             f"({self.num_envs} x {self.unroll_length} = {batch})")
        check_range(n("learning_rate"), self.learning_rate, 1e-8, 1.0)
        if self.lr_schedule not in ("constant", "linear"):
            raise ValueError(f"{n('lr_schedule')} must be 'constant' or 'linear', got {self.lr_schedule!r}")
        check_range(n("max_grad_norm"), self.max_grad_norm, 1e-6, 1e6)
        check_range(n("clip_eps"), self.clip_eps, 1e-4, 1.0)
        check_range(n("value_coef"), self.value_coef, 0.0, 1e3)
        check_range(n("value_clip"), self.value_clip, 0.0, 1e6)
        check_range(n("target_kl"), self.target_kl, 0.0, 10.0)
        check_range(n("dual_clip"), self.dual_clip, 0.0, 100.0)
        if 0.0 < self.dual_clip <= 1.0:
            raise ValueError(f"{n('dual_clip')} must be 0 (off) or greater than 1, got {self.dual_clip}")
        check_range(n("entropy_coef"), self.entropy_coef, 0.0, 10.0)
        check_range(n("entropy_max_log_std"), self.entropy_max_log_std, -10.0, 2.0)
        check_range(n("action_bound_coef"), self.action_bound_coef, 0.0, 1e3)
        check_range(n("action_bound"), self.action_bound, 1e-3, 1.0)


@dataclasses.dataclass(frozen=True)
class TRPOConfig(OnPolicyConfig):
    """TRPO: a natural-gradient step of the surrogate inside a KL trust region (conjugate gradient
    on Fisher-vector products, backtracking line search); the value function fitted apart.

    Attributes:
      max_kl: the trust region δ: mean KL(old || new) allowed per step.
      cg_iters: conjugate-gradient iterations.
      cg_damping: added to the Fisher matrix (F + damping·I) for a stable solve.
      backtrack_coef: the line search shrinks the step by this factor per try.
      backtrack_iters: tries before the line search gives up (and the parameters stay).
      fvp_subsample: share of the batch the Fisher-vector products use (1: all of it).
      value_learning_rate: Adam's step size for the value function.
      value_epochs: passes of value-function fitting over the batch per update.
      value_minibatches: minibatches per value epoch.
      max_grad_norm: global gradient-norm clip of the value function's steps.
    """

    max_kl: float = 0.01
    cg_iters: int = 10
    cg_damping: float = 0.1
    backtrack_coef: float = 0.8
    backtrack_iters: int = 10
    fvp_subsample: float = 1.0
    value_learning_rate: float = 1e-3
    value_epochs: int = 5
    value_minibatches: int = 16
    max_grad_norm: float = 0.5

    ALGO = "trpo"

    def __post_init__(self):
        super().__post_init__()
        n = self._name
        check_range(n("max_kl"), self.max_kl, 1e-6, 1.0)
        check_int(n("cg_iters"), self.cg_iters, 1, 1000)
        check_range(n("cg_damping"), self.cg_damping, 0.0, 100.0)
        check_range(n("backtrack_coef"), self.backtrack_coef, 0.01, 0.99)
        check_int(n("backtrack_iters"), self.backtrack_iters, 1, 100)
        check_range(n("fvp_subsample"), self.fvp_subsample, 1e-3, 1.0)
        check_range(n("value_learning_rate"), self.value_learning_rate, 1e-8, 1.0)
        check_int(n("value_epochs"), self.value_epochs, 1, 1000)
        check_int(n("value_minibatches"), self.value_minibatches, 1, 1 << 16)
        check_range(n("max_grad_norm"), self.max_grad_norm, 1e-6, 1e6)
        batch = self.num_envs * self.unroll_length
        if batch % self.value_minibatches:
            raise ValueError(f"{n('value_minibatches')} ({self.value_minibatches}) must divide num_envs x "
                             f"unroll_length ({batch})")
        if int(round(self.fvp_subsample * batch)) < 1:
            raise ValueError(f"{n('fvp_subsample')} x the batch ({batch}) must be at least one sample")


RELABEL_STRATEGIES = ("future", "final", "episode")
CORRECTIONS = ("none", "one_step_clip", "per_decision", "weighted")
POOLS = ("batch", "ring")


@dataclasses.dataclass(frozen=True)
class ImprovedPPOConfig(PPOConfig):
    """The paper's improved PPO: PPO whose experience pool is expanded with relabelled goals —
    positions the arm actually reached stand in for the target it missed (docs/improved_ppo.md).

    The defaults are the setting measured to hold over a long run: a quarter of the worlds
    relabelled, the per-decision correction and the dual clip held DoorReach's evaluation success
    over 8 seeds for a long run, where the same without the correction ("none", the paper's
    reading) peaked and then fell back (the figures: docs/paper_comparison.md). With relabel_share = 0 and dual_clip = 0
    the learner is PPO exactly. (Said here, not after the attributes, where the command line's
    help would take it for the last field's.)

    Attributes:
      relabel_share: share of the worlds whose trajectories are also added with substitute
        goals (0: plain PPO, exactly).
      relabel_k: substitute goals per relabelled world and episode (copies of its trajectory).
      relabel_strategy: where substitute goals come from: "future" (an achieved goal later in the
        same episode; the copy ends there), "final" (the episode's last achieved goal in the
        unroll window) or "episode" (any achieved goal of the episode in the window).
      correction: off-policy correction of the relabelled samples: "none" (treated as collected
        under the substitute goal, the paper's apparent practice), "one_step_clip" (the same, but
        the ratio's denominator is the collected π_old(a|s,g), so PPO's clip bounds a one-step
        importance ratio: the other reading of no correction), "per_decision" (truncated
        per-decision importance weights) or "weighted" (the same, self-normalised per step).
      importance_clip: per-decision importance weights are truncated at this value.
      dual_clip: as PPO's, but on by default here: a relabelled sample's ratio can run away.
      pool: where substitute goals are drawn from: "batch" (the relabelled episode's own
        achieved goals in the unroll window, as `relabel_strategy` says) or "ring" (a ring
        buffer of achieved goals kept across iterations in the training state; each iteration
        every world writes one of its achieved goals, then every copy draws one goal per
        episode uniformly from the buffer's filled entries and is not cut; `relabel_strategy`
        is then unused). docs/improved_ppo.md, "A goal pool across iterations".
      pool_size: goals the "ring" pool keeps per seed (the same pool on every device); unused
        with pool "batch".
    """

    relabel_share: float = 0.25
    relabel_k: int = 4
    relabel_strategy: str = "future"
    correction: str = "per_decision"
    importance_clip: float = 1.0
    dual_clip: float = 3.0
    pool: str = "batch"
    # 8 iterations of the default 2048 worlds (one goal per world and iteration), 192 KiB of goals.
    pool_size: int = 16384

    ALGO = "improved_ppo"

    def __post_init__(self):
        super().__post_init__()
        n = self._name
        check_range(n("relabel_share"), self.relabel_share, 0.0, 1.0)
        check_int(n("relabel_k"), self.relabel_k, 1, 64)
        if self.relabel_strategy not in RELABEL_STRATEGIES:
            raise ValueError(f"{n('relabel_strategy')} must be one of {list(RELABEL_STRATEGIES)}, "
                             f"got {self.relabel_strategy!r}")
        if self.correction not in CORRECTIONS:
            raise ValueError(f"{n('correction')} must be one of {list(CORRECTIONS)}, got {self.correction!r}")
        check_range(n("importance_clip"), self.importance_clip, 1e-3, 1e3)
        if self.pool not in POOLS:
            raise ValueError(f"{n('pool')} must be one of {list(POOLS)}, got {self.pool!r}")
        check_int(n("pool_size"), self.pool_size, 1, 1 << 20)
        total = self.num_envs * self.unroll_length + self.relabelled_worlds * self.relabel_k * self.unroll_length
        if total % self.num_minibatches:
            raise ValueError(f"{n('num_minibatches')} ({self.num_minibatches}) must divide the batch with its "
                             f"relabelled copies ({total} samples: {self.num_envs} worlds + {self.relabelled_worlds} "
                             f"relabelled x {self.relabel_k}, x {self.unroll_length} steps)")

    @property
    def relabelled_worlds(self) -> int:
        """Worlds whose trajectories are relabelled each iteration (a fixed number: fixed shapes)."""
        return int(round(self.relabel_share * self.num_envs))


def _as_pairs(overrides) -> tuple:
    items = overrides.items() if isinstance(overrides, dict) else overrides
    pairs = []
    for item in items:
        name, value = item
        pairs.append((str(name), tuple(value) if isinstance(value, list) else value))
    return tuple(sorted(pairs))
