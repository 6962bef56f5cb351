"""How a run is driven (`RunConfig`: seeds, chunking, checkpoints, evaluation).

Layer: training. Imports nothing but the standard library and door_rl.validation (no jax), so the
command line builds its options without loading jax.
"""

from __future__ import annotations

import dataclasses
import math

from door_rl.validation import check_int, check_known_fields


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """How a run is driven (seeds, chunking, checkpoints, evaluation); not part of the learning math.

    Attributes:
      seeds: independent seeds trained together in one compiled function (vmap).
      seed: the base random seed; seed k of the run uses fold_in(PRNGKey(seed), k).
      chunk_iterations: iterations per compiled chunk (0: about 20 chunks in the run).
      checkpoint_every: save a checkpoint every this many chunks (and always at the end).
      keep_checkpoints: how many checkpoints to keep (oldest removed first).
      eval_every: evaluate every this many chunks (0: only at the end).
      eval_episodes: episodes per seed in each evaluation.
      keep_best: also keep each seed's policy (parameters and normaliser) at its best
        evaluation so far, by eval/success_rate (a tie goes to the later), in the run's
        best_checkpoint/ folder: `load_policy(run, which="best")`, `keep_policy(..., which="best")`,
        `door-rl eval --checkpoint best`. Needs `eval_every` > 0. Why: a long fine-tune can pass
        its best policy and end below it, and the newest checkpoint is all a run keeps
        otherwise. The pick is by the run's own small evaluation; report the kept policy's
        figures from a fresh evaluation (another key, more episodes), not from the pick.
      tensorboard: also write TensorBoard event files.
      init_from: a run or kept policy (e.g. trained/door_reach_ppo) whose policy and value
        parameters and observation normaliser the run starts from instead of a fresh
        initialisation (fine-tuning; the optimiser starts fresh; seed k takes the source's seed
        k mod its seed count). "" (the default): a fresh start. Same env, observation layout
        and networks as the source, or an error before anything runs.
      init_from_fresh_std: with init_from, start the policy's action noise at the learner's
        init_log_std instead of the source's (a source whose noise grew in training, such as
        the kept DoorOpen PPO at a standard deviation of about 6, would otherwise explore with
        its actions mostly at their bounds).
    """

    seeds: int = 1
    seed: int = 0
    chunk_iterations: int = 0
    checkpoint_every: int = 5
    keep_checkpoints: int = 3
    eval_every: int = 0
    eval_episodes: int = 128
    keep_best: bool = False
    tensorboard: bool = True
    init_from: str = ""
    init_from_fresh_std: bool = False

    def __post_init__(self):
        for name, lo, hi in (("seeds", 1, 4096), ("seed", 0, 2**31 - 1), ("chunk_iterations", 0, 10**9),
                             ("checkpoint_every", 1, 10**9), ("keep_checkpoints", 1, 1000), ("eval_every", 0, 10**9),
                             ("eval_episodes", 1, 1 << 20)):
            check_int(f"RunConfig.{name}", getattr(self, name), lo, hi)
        for name in ("tensorboard", "keep_best"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"RunConfig.{name} must be true or false, got {getattr(self, name)!r}")
        if self.keep_best and not self.eval_every:
            raise ValueError("RunConfig.keep_best needs RunConfig.eval_every > 0 (evaluations during the run to "
                             "pick from), got eval_every 0")
        if not isinstance(self.init_from_fresh_std, bool):
            raise ValueError(f"RunConfig.init_from_fresh_std must be true or false, got {self.init_from_fresh_std!r}")
        if self.init_from_fresh_std and not self.init_from:
            raise ValueError("RunConfig.init_from_fresh_std needs RunConfig.init_from (a run to start from)")
        if not isinstance(self.init_from, str):
            raise ValueError(f"RunConfig.init_from must be a run directory's path (or \"\" for a fresh start), "
                             f"got {self.init_from!r}")

    @classmethod
    def from_dict(cls, d: dict) -> "RunConfig":
        check_known_fields("RunConfig", d, {f.name for f in dataclasses.fields(cls)})
        return cls(**d)

    def chunk_size(self, num_iterations: int) -> int:
        if self.chunk_iterations:
            return min(self.chunk_iterations, num_iterations)
        return max(1, math.ceil(num_iterations / 20))
