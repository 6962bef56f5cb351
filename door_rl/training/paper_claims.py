"""The paper's claims judged from sweep directories, by the criteria docs/paper_comparison.md
fixed before the runs.

    from door_rl.training import paper_claims as pc
    ppo, imp = pc.learning_curves(ppo_run_dir), pc.learning_curves(improved_run_dir)
    pc.episodes_to_match(ppo, imp, at=800)          # claim 1
    pc.stable_band(ppo, imp)                        # claim 2
    pc.trpo_converged(pc.learning_curves(trpo_long_run_dir))   # claim 3
    pc.eval_difference(ppo_run_dir, improved_run_dir, "eval/action_change_sq_mean")   # claim 4

Every quantity is computed per seed from a run directory's metrics.csv (training rows: the mean
return of the episodes finished in a chunk, placed at the chunk's cumulative finished-episode
count, env steps or wall seconds; `sweep_plots.seed_series`) or eval.json, aggregated over seeds
with the interquartile mean, and given a 95 % interval from a bootstrap over seeds of the whole
procedure (seeds resampled with replacement within each learner; `reps` resamples, numpy's
generator seeded with `seed`). Between chunks a curve is interpolated linearly; before its first
chunk and after its last it is held flat (np.interp), which the windows below name where it
matters.

Layer: training (numpy only; reads run directories).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from door_rl.io.checkpoint import EVAL_FILE
from door_rl.training.stats import iqm, iqm_over_axis
from door_rl.training.sweep_plots import seed_series
from door_rl.validation import read_json

RETURN = "train/episode_return"
X_AXES = ("episodes", "env_steps", "wall_s")


def learning_curves(run_dir) -> list[dict[str, np.ndarray]]:
    """Per seed {x axis: [chunks], "return": [chunks]} of a run, chunks without a finished
    episode dropped; a ValueError when the run has no training row."""
    series = seed_series(run_dir)
    out = []
    for s in series.values():
        ok = np.isfinite(s[RETURN])
        if ok.any():
            out.append({**{k: s[k][ok].astype(float) for k in X_AXES}, "return": s[RETURN][ok].astype(float)})
    if not out:
        raise ValueError(f"{run_dir}: no training row with a finished episode (metrics.csv)")
    return out


def _interp(c: dict, x_axis: str, x) -> np.ndarray:
    return np.interp(x, c[x_axis], c["return"])


def _percentile_ci(samples: np.ndarray) -> tuple[float, float]:
    """(2.5 %, 97.5 %) of bootstrap samples, inf kept as inf ("never reached")."""
    s = np.sort(np.asarray(samples, dtype=float))
    lo = s[int(math.floor(0.025 * (len(s) - 1)))]
    hi = s[int(math.ceil(0.975 * (len(s) - 1)))]
    return float(lo), float(hi)


def _resample(rng, n: int) -> np.ndarray:
    return rng.integers(0, n, size=n)


def _first_reach(grid: np.ndarray, curve: np.ndarray, level: float) -> float:
    hit = np.nonzero(curve >= level)[0]
    return float(grid[hit[0]]) if hit.size else math.inf


def episodes_to_match(reference: list[dict], candidate: list[dict], at: float | None = None,
                      at_fraction: float | None = None, x_axis: str = "episodes", points: int = 400,
                      reps: int = 2000, seed: int = 0) -> dict:
    """Claim 1: where on `x_axis` the candidate's IQM return first reaches the reference's IQM
    return at x = `at` (or at `at_fraction` of the range all reference seeds cover).

    Both IQM curves are read on `points` evenly spaced x values over the range every seed of both
    covers. Returns {"reference_return", "at", "reached_at" (inf: never), "ci": (lo, hi),
    "reps"}; the interval comes from resampling both learners' seeds and redoing everything.
    """
    if (at is None) == (at_fraction is None):
        raise ValueError("give exactly one of at, at_fraction")
    lo_x = max(max(c[x_axis][0] for c in reference), max(c[x_axis][0] for c in candidate))
    hi_x = min(min(c[x_axis][-1] for c in reference), min(c[x_axis][-1] for c in candidate))
    if hi_x <= lo_x:
        raise ValueError(f"the runs' {x_axis} ranges do not overlap")
    at = float(at) if at is not None else lo_x + at_fraction * (hi_x - lo_x)
    if not lo_x <= at <= hi_x:
        raise ValueError(f"{x_axis} = {at:g} lies outside the range every seed covers ({lo_x:g} .. {hi_x:g}): "
                         "the reference return there is not measured")
    grid = np.linspace(lo_x, hi_x, points)
    ref_at = np.array([_interp(c, x_axis, at) for c in reference])  # [seeds]
    cand = np.stack([_interp(c, x_axis, grid) for c in candidate])  # [seeds, points]

    def once(ri, ci):
        level = float(iqm_over_axis(ref_at[ri]))
        return level, _first_reach(grid, iqm_over_axis(cand[ci]), level)

    level, reached = once(np.arange(len(reference)), np.arange(len(candidate)))
    rng = np.random.default_rng(seed)
    boot = [once(_resample(rng, len(reference)), _resample(rng, len(candidate)))[1] for _ in range(reps)]
    return {"x_axis": x_axis, "at": at, "reference_return": level, "reached_at": reached,
            "ci": _percentile_ci(boot), "reps": reps, "range": (float(lo_x), float(hi_x))}


def stable_means(curves: list[dict], last_share: float = 0.25, x_axis: str = "episodes", points: int = 200):
    """Per seed, the mean return over the last `last_share` of that seed's episodes (its curve
    read on `points` evenly spaced values of that window)."""
    out = []
    for c in curves:
        x = c[x_axis]
        window = np.linspace(x[-1] - last_share * (x[-1] - 0.0), x[-1], points)
        out.append(float(np.mean(_interp(c, x_axis, window))))
    return np.array(out)


def _iqr(v: np.ndarray) -> float:
    q1, q3 = np.percentile(v, [25, 75])
    return float(q3 - q1)


def stable_band(reference: list[dict], candidate: list[dict], last_share: float = 0.25, reps: int = 2000,
                seed: int = 0) -> dict:
    """Claim 2: the interquartile range over seeds of the per-seed mean return in the last
    `last_share` of each run's episodes, candidate minus reference, with its interval."""
    a, b = stable_means(reference, last_share), stable_means(candidate, last_share)
    rng = np.random.default_rng(seed)
    boot = [_iqr(b[_resample(rng, len(b))]) - _iqr(a[_resample(rng, len(a))]) for _ in range(reps)]
    return {"reference_band": _iqr(a), "candidate_band": _iqr(b), "difference": _iqr(b) - _iqr(a),
            "ci": _percentile_ci(boot), "reps": reps, "reference_means": a.tolist(), "candidate_means": b.tolist()}


def trpo_converged(curves: list[dict], window: tuple[float, float] = (1800.0, 2000.0), start_episodes: float = 100.0,
                   final_share: float = 0.10, threshold: float = 0.95, points: int = 100, reps: int = 2000,
                   seed: int = 0) -> dict:
    """Claim 3: the fraction F of the way from the start return (IQM over seeds of the mean over
    episodes 0..`start_episodes`; a curve is held flat before its first chunk) to the final return
    (IQM of the mean over the last `final_share` of each seed's episodes) that the return over
    `window` episodes (IQM of the per-seed means) has covered. Converged if F >= `threshold`."""
    for c in curves:
        if c["episodes"][-1] < window[1]:
            raise ValueError(f"a seed finished only {c['episodes'][-1]:.0f} episodes, fewer than the window's end "
                             f"({window[1]:.0f})")
    start = np.array([np.mean(_interp(c, "episodes", np.linspace(0.0, start_episodes, points))) for c in curves])
    mid = np.array([np.mean(_interp(c, "episodes", np.linspace(*window, points))) for c in curves])
    final = stable_means(curves, final_share)

    def fraction(idx):
        s, m, f = iqm_over_axis(start[idx]), iqm_over_axis(mid[idx]), iqm_over_axis(final[idx])
        return float((m - s) / (f - s)) if f != s else math.nan

    idx = np.arange(len(curves))
    f = fraction(idx)
    rng = np.random.default_rng(seed)
    boot = [fraction(_resample(rng, len(curves))) for _ in range(reps)]
    lo, hi = _percentile_ci(np.nan_to_num(boot, nan=-math.inf))
    return {"fraction": f, "ci": (lo, hi), "threshold": threshold, "converged": bool(f >= threshold),
            "start_return": float(iqm_over_axis(start)), "window_return": float(iqm_over_axis(mid)),
            "final_return": float(iqm_over_axis(final)), "reps": reps}


def eval_values(run_dir, key: str) -> np.ndarray:
    """Per seed value of an evaluation metric (eval.json)."""
    per_seed = read_json(Path(run_dir) / EVAL_FILE, "evaluation")["seeds"]
    return np.array([float(e[key]) for e in per_seed])


def eval_difference(reference_dir, candidate_dir, key: str, reps: int = 2000, seed: int = 0) -> dict:
    """Claim 4: IQM over seeds of an evaluation metric, candidate minus reference, with the
    interval of the difference."""
    a, b = eval_values(reference_dir, key), eval_values(candidate_dir, key)
    rng = np.random.default_rng(seed)
    boot = [iqm(b[_resample(rng, len(b))]) - iqm(a[_resample(rng, len(a))]) for _ in range(reps)]
    return {"key": key, "reference_iqm": iqm(a), "candidate_iqm": iqm(b), "difference": iqm(b) - iqm(a),
            "ci": _percentile_ci(boot), "reps": reps}


def verdict_lower(result: dict, value_key: str = "difference") -> str:
    """"holds" when the value is below 0 and its interval lies below 0, "does not hold" when the
    interval lies above 0, else "not resolved (interval spans 0)"."""
    lo, hi = result["ci"]
    if result[value_key] < 0 and hi < 0:
        return "holds"
    if lo > 0:
        return "does not hold (the opposite holds)"
    return "not resolved (the interval spans 0)"


__all__ = ["learning_curves", "episodes_to_match", "stable_means", "stable_band", "trpo_converged", "eval_values",
           "eval_difference", "verdict_lower"]


def protocol_difference(record: dict, candidate: str, reference: str, reps: int = 2000, seed: int = 0) -> dict:
    """Claim 5 (Figure 17): mean final distance over all trials of a `paper_protocol` record,
    candidate minus reference, with an interval from resampling trials within each target; and
    both policies' 10–90 % bands."""
    def per_target(name):
        try:
            return [np.asarray(t["final_distances_m"], float) for t in record["policies"][name]["per_target"]]
        except KeyError:
            raise ValueError(f"the protocol record has no policy {name!r} (it has {sorted(record['policies'])})") from None

    a, b = per_target(reference), per_target(candidate)
    if len(a) != len(b):
        raise ValueError("the two policies were run on different numbers of targets")
    rng = np.random.default_rng(seed)

    def mean_of(groups, resample):
        return float(np.mean(np.concatenate([g[_resample(rng, len(g))] if resample else g for g in groups])))

    boot = [mean_of(b, True) - mean_of(a, True) for _ in range(reps)]
    band = {n: float(np.subtract(*np.percentile(np.concatenate(g), [90, 10]))) for n, g in ((reference, a), (candidate, b))}
    return {"reference": reference, "candidate": candidate, "reference_mean_m": mean_of(a, False),
            "candidate_mean_m": mean_of(b, False), "difference": mean_of(b, False) - mean_of(a, False),
            "ci": _percentile_ci(boot), "band_10_90_m": band, "reps": reps}


__all__ += ["protocol_difference"]
