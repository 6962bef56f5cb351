"""Each seed's policy at its best evaluation so far (`RunConfig.keep_best`).

Layer: training. The run loop feeds every evaluation it runs to `BestPolicies.update`; the
policies live on the host and in the run's `checkpoint.BEST_DIR`, one policy-only checkpoint
(the entries `load_policy` reads) whose seed k holds seed k's best. Its meta says, per seed,
the iteration, env steps and score each came from.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from door_rl.io import checkpoint

SCORE = "eval/success_rate"


class BestPolicies:
    """Tracks and writes the best policy of every seed.

    `template`: the host tree {"params", "obs_stats"} with the seed axis first (its shapes only);
    `meta`: entries every write carries besides the picks (the run's config hash); `write`:
    whether this process reads and writes the folder (the first of several processes does);
    a folder that already holds a best checkpoint (a resumed run) is read back, so the pick
    continues across a resume. A best from past the checkpoint a run resumes from is kept: the
    resumed run replays those iterations exactly.
    """

    def __init__(self, directory, template, meta: dict | None = None, write: bool = True):
        self.directory = Path(directory)
        self.meta = dict(meta or {})
        self.write = write
        self.tree = None
        self.score = self.iteration = self.env_steps = None
        # The folder's step numbers count writes, not iterations: a resumed run that replays an
        # iteration before the newest pick still writes the newest step (keep=1 keeps the newest).
        steps = checkpoint.list_steps(self.directory) if write else []
        self.writes = steps[-1] if steps else 0
        if steps:
            arrays, meta, _ = checkpoint.restore_latest(self.directory)
            self.tree = checkpoint.unflatten(template, arrays)
            self.score = np.asarray(meta["best_score_per_seed"], np.float64)
            self.iteration = np.asarray(meta["best_iteration_per_seed"], np.int64)
            self.env_steps = np.asarray(meta["best_env_steps_per_seed"], np.int64)

    def update(self, policy, evals: list[dict], iteration: int, env_steps: int) -> np.ndarray:
        """Takes `policy` (host tree like the template) for every seed whose `evals[k][SCORE]` is
        at least its best so far, writes the checkpoint if any did, and returns which did."""
        score = np.asarray([e[SCORE] for e in evals], np.float64)
        score = np.where(np.isfinite(score), score, -np.inf)
        if self.tree is None:
            better = np.ones(score.shape, bool)
            self.tree, self.score = policy, score
            self.iteration = np.full(score.shape, iteration, np.int64)
            self.env_steps = np.full(score.shape, env_steps, np.int64)
        else:
            better = score >= self.score

            def pick(new, old):
                mask = better.reshape((-1,) + (1,) * (np.ndim(new) - 1))
                return np.where(mask, np.asarray(new), np.asarray(old))

            self.tree = jax.tree_util.tree_map(pick, policy, self.tree)
            self.score = np.where(better, score, self.score)
            self.iteration = np.where(better, iteration, self.iteration)
            self.env_steps = np.where(better, env_steps, self.env_steps)
        if better.any() and self.write:
            meta = {**self.meta, "iteration": int(self.iteration.max()), "env_steps": int(self.env_steps.max()),
                    "score": SCORE, "best_score_per_seed": self.score.tolist(),
                    "best_iteration_per_seed": self.iteration.tolist(),
                    "best_env_steps_per_seed": self.env_steps.tolist()}
            self.writes += 1
            checkpoint.save(self.directory, self.writes, self.tree, meta=meta, keep=1)
        return better
