"""The paper's claims judged from sweep directories, by the criteria docs/paper_comparison.md
fixed before the runs (with the two readings changed since, claim 1's three-way rule and claim
2's within-run range, dated there).

    from door_rl.training import paper_claims as pc
    ppo, imp = pc.learning_curves(ppo_run_dir), pc.learning_curves(improved_run_dir)
    pc.match_verdict(pc.episodes_to_match(ppo, imp, at=800), about=400)   # claim 1
    pc.verdict_lower(pc.stable_fluctuation(ppo, imp))   # claim 2 (within-run range, the verdict)
    pc.verdict_lower(pc.stable_band(ppo, imp))          # claim 2 (between-seed band, secondary)
    pc.trpo_converged(pc.learning_curves(trpo_long_run_dir))   # claim 3
    pc.eval_difference(ppo_run_dir, improved_run_dir, "eval/action_change_sq_mean")   # claim 4

Every quantity is computed per seed from a run directory's metrics.csv (training rows: the mean
return of the episodes finished in a chunk, placed at the chunk's cumulative finished-episode
count, env steps or wall seconds; `sweep_plots.seed_series`) or eval.json, aggregated over seeds
with the interquartile mean, and given a 95 % interval from a bootstrap over seeds of the whole
procedure (seeds resampled with replacement within each learner; `reps` resamples, numpy's
generator seeded with `seed`). Between chunks a curve is interpolated linearly; before its first
chunk and after its last it is held flat (np.interp), which the windows below name where it
matters. Every claim that says "lower" (claims 1 to 4) is judged three ways by one rule,
`verdict_lower`: holds, the opposite holds, or not resolved.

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


def _stable_start(x: np.ndarray, last_share: float) -> float:
    """Where "once stable" begins on a seed's x axis: the last `last_share` of the range from 0
    to the seed's last chunk (claim 2's window, and claim 3's final return)."""
    return float(x[-1] - last_share * (x[-1] - 0.0))


def stable_means(curves: list[dict], last_share: float = 0.25, x_axis: str = "episodes", points: int = 200):
    """Per seed, the mean return over the last `last_share` of that seed's episodes (its curve
    read on `points` evenly spaced values of that window)."""
    out = []
    for c in curves:
        x = c[x_axis]
        window = np.linspace(_stable_start(x, last_share), x[-1], points)
        out.append(float(np.mean(_interp(c, x_axis, window))))
    return np.array(out)


def stable_rows(curves: list[dict], last_share: float = 0.25, x_axis: str = "episodes") -> list[np.ndarray]:
    """Per seed, the training returns of the chunks logged in the last `last_share` of that
    seed's episodes (the window `stable_means` averages over)."""
    return [c["return"][c[x_axis] >= _stable_start(c[x_axis], last_share)] for c in curves]


def stable_ranges(curves: list[dict], last_share: float = 0.25, x_axis: str = "episodes") -> np.ndarray:
    """Per seed, the range (max - min) of its training return over the chunks of `stable_rows`.

    The range because the paper speaks of the range of reward values; the logged chunks rather
    than the interpolated curve because the interpolation adds no value of its own inside the
    window except at its start, where it would mix in a chunk from before the window. A
    ValueError when a seed has fewer than two chunks there (no fluctuation to measure)."""
    out = []
    for i, rows in enumerate(stable_rows(curves, last_share, x_axis)):
        if rows.size < 2:
            raise ValueError(f"seed {i} logged {rows.size} chunk(s) in the last {last_share:.0%} of its {x_axis}: "
                             "too few for a within-run range")
        out.append(float(np.ptp(rows)))
    return np.array(out)


def _iqm_difference(a: np.ndarray, b: np.ndarray, reps: int, seed: int) -> dict:
    """IQM over seeds of per-seed values, b (candidate) minus a (reference), with the interval of
    the difference from resampling each learner's seeds."""
    rng = np.random.default_rng(seed)
    boot = [iqm(b[_resample(rng, len(b))]) - iqm(a[_resample(rng, len(a))]) for _ in range(reps)]
    return {"reference_iqm": iqm(a), "candidate_iqm": iqm(b), "difference": iqm(b) - iqm(a),
            "ci": _percentile_ci(boot), "reps": reps}


def stable_fluctuation(reference: list[dict], candidate: list[dict], last_share: float = 0.25,
                       x_axis: str = "episodes", reps: int = 2000, seed: int = 0) -> dict:
    """Claim 2, the verdict's reading: how much each run's return moves once stable. Per seed the
    within-run range (`stable_ranges`: max - min over the chunks in the last `last_share` of its
    episodes), then the IQM over seeds, candidate minus reference, with its interval."""
    a, b = stable_ranges(reference, last_share, x_axis), stable_ranges(candidate, last_share, x_axis)
    rows = {"reference": [int(r.size) for r in stable_rows(reference, last_share, x_axis)],
            "candidate": [int(r.size) for r in stable_rows(candidate, last_share, x_axis)]}
    return {**_iqm_difference(a, b, reps, seed), "quantity": "within-run range (max - min)", "last_share": last_share,
            "x_axis": x_axis, "reference_ranges": a.tolist(), "candidate_ranges": b.tolist(), "rows_per_seed": rows}


def _iqr(v: np.ndarray) -> float:
    q1, q3 = np.percentile(v, [25, 75])
    return float(q3 - q1)


def stable_band(reference: list[dict], candidate: list[dict], last_share: float = 0.25, reps: int = 2000,
                seed: int = 0) -> dict:
    """Claim 2, the secondary reading: how far the seeds end apart. The interquartile range over
    seeds of the per-seed mean return in the last `last_share` of each run's episodes, candidate
    minus reference, with its interval."""
    a, b = stable_means(reference, last_share), stable_means(candidate, last_share)
    rng = np.random.default_rng(seed)
    boot = [_iqr(b[_resample(rng, len(b))]) - _iqr(a[_resample(rng, len(a))]) for _ in range(reps)]
    return {"reference_band": _iqr(a), "candidate_band": _iqr(b), "difference": _iqr(b) - _iqr(a),
            "ci": _percentile_ci(boot), "reps": reps, "reference_means": a.tolist(), "candidate_means": b.tolist(),
            "quantity": "between-seed band (IQR of per-seed means)", "last_share": last_share}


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
    return {"key": key, **_iqm_difference(a, b, reps, seed)}


def _mark_text(mark: float) -> str:
    return f"{mark:,.0f}" if abs(mark) >= 1000 else f"{mark:.4g}"


def verdict_lower(result: dict, value_key: str = "difference", mark: float = 0.0) -> str:
    """The one rule for every claim that says "lower" (claims 1 to 4), three ways: "holds" when
    the value is below `mark` and its whole interval lies below it, "does not hold (the opposite
    holds)" when the whole interval lies above it, else "not resolved (the interval spans MARK)".
    An interval end of inf ("never reached") counts as above any finite mark."""
    lo, hi = result["ci"]
    if result[value_key] < mark and hi < mark:
        return "holds"
    if lo > mark:
        return "does not hold (the opposite holds)"
    return f"not resolved (the interval spans {_mark_text(mark)})"


def match_verdict(result: dict, about: float | None = None) -> str:
    """Claim 1's verdict on an `episodes_to_match` result: `verdict_lower` of where the candidate
    reaches the reference return, against the mark `at` itself (reaching it before the mark is
    the claim, after it or never the opposite). A "holds" says whether its interval also holds
    `about` (the paper's "about 400") when that is given."""
    verdict = verdict_lower(result, "reached_at", mark=result["at"])
    if verdict == "holds" and about is not None:
        lo, hi = result["ci"]
        verdict += f" (about {about:g})" if lo <= about <= hi else f" (but not about {about:g})"
    return verdict


__all__ = ["learning_curves", "episodes_to_match", "stable_means", "stable_rows", "stable_ranges", "stable_fluctuation",
           "stable_band", "trpo_converged", "eval_values", "eval_difference", "verdict_lower", "match_verdict"]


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
