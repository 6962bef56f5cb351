"""Aggregate scores over seeds the way rliable does (Agarwal et al. 2021, "Deep RL at the edge
of the statistical precipice"): the interquartile mean (IQM) and its 95 % stratified bootstrap
confidence interval.

    iqm([1, 2, 3, 4, 5, 6, 7, 8])          -> 4.5 (the mean of 3..6)
    iqm_ci(scores)                          -> (iqm, lo, hi); scores [runs] or [runs, tasks]
    curve_iqm_ci(curves)                    -> (iqm, lo, hi), each [points]; curves [runs, points]

The method, as rliable's `get_interval_estimates` with `aggregate_iqm` runs it:
  * IQM: the mean of the middle 50 % of all scores pooled over runs and tasks, cutting
    floor(n / 4) scores from each end (`scipy.stats.trim_mean(x, 0.25)`, what rliable calls).
  * Stratified bootstrap: each task is a stratum; a replicate draws, for every task apart, as
    many runs as it has, with replacement, and takes the IQM of the pooled draw. For curves the
    runs drawn here are the same for every point of the curve (a run is a whole curve); rliable
    1.2 draws them for each point apart, which gives each point's interval the same distribution.
  * The interval is the percentile interval (2.5th and 97.5th percentiles of the replicates).

Why not rliable itself in door_rl: it brings arch, statsmodels, pandas (below 3: arch 7.2 does
not import under pandas 3), seaborn, patsy, formulaic, narwhals, interface_meta, wrapt and pytz
for the 30 lines of numpy below, and it draws from numpy's global random state whatever seed it
is given. It is a dev dependency instead: tests/test_cross_checks.py feeds rliable the very run
indices drawn here and checks that the point estimates and interval ends agree to 1e-12, and that
with each side's own draws the intervals agree in distribution. Replicates are drawn with numpy's
PCG64 from `seed`, so results are reproducible.

Layer: training (numpy only; may import door_rl.algos, door_rl.envs, door_rl.expert,
door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import numpy as np

_CUT = 0.25  # IQM: a quarter cut from each end


def _trimmed_mean_last_axis(x: np.ndarray) -> np.ndarray:
    """The 25 %-trimmed mean over the last axis (scipy.stats.trim_mean's cut: floor(n / 4))."""
    n = x.shape[-1]
    if n == 0:
        raise ValueError("iqm of an empty sample")
    cut = int(_CUT * n)
    return np.sort(x, axis=-1)[..., cut:n - cut].mean(axis=-1)


def _finite(scores, name: str) -> np.ndarray:
    x = np.asarray(scores, dtype=np.float64)
    if x.size == 0:
        raise ValueError(f"{name}: no scores")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: scores must be finite (got {int(np.sum(~np.isfinite(x)))} NaN or inf)")
    return x


def iqm_over_axis(x, axis: int = 0) -> np.ndarray:
    """The IQM along one axis (say, over seeds of [seeds, points]), the other axes kept."""
    return _trimmed_mean_last_axis(np.moveaxis(np.asarray(x, dtype=np.float64), axis, -1))


def iqm(x) -> float:
    """Interquartile mean of all values of `x` (any shape, pooled)."""
    return float(_trimmed_mean_last_axis(_finite(x, "iqm").reshape(-1)))


def iqm_ci(scores, reps: int = 2000, seed: int = 0, confidence: float = 0.95) -> tuple[float, float, float]:
    """(IQM, lower, upper): the IQM of `scores` ([runs] or [runs, tasks]) and its percentile
    confidence interval from `reps` stratified bootstrap replicates (runs resampled within each
    task)."""
    x = _finite(scores, "iqm_ci")
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"iqm_ci: scores must be [runs] or [runs, tasks], got shape {x.shape}")
    if reps < 1:
        raise ValueError(f"iqm_ci: reps must be at least 1, got {reps}")
    runs, tasks = x.shape
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, runs, size=(reps, runs, tasks))  # per task apart: the strata
    draws = x[idx, np.arange(tasks)[None, None, :]].reshape(reps, runs * tasks)
    stats = _trimmed_mean_last_axis(draws)
    lo, hi = _percentiles(stats, confidence, axis=0)
    return iqm(x), float(lo), float(hi)


def curve_iqm_ci(scores, reps: int = 2000, seed: int = 0, confidence: float = 0.95):
    """(iqm, lower, upper), each [points]: the IQM over runs of `scores` [runs, points] at every
    point and its bootstrap interval (whole runs resampled, the same draw for every point)."""
    x = _finite(scores, "curve_iqm_ci")
    if x.ndim != 2:
        raise ValueError(f"curve_iqm_ci: scores must be [runs, points], got shape {x.shape}")
    runs, _ = x.shape
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, runs, size=(reps, runs))
    draws = np.swapaxes(x[idx], 1, 2)  # [reps, points, runs]
    stats = _trimmed_mean_last_axis(draws)  # [reps, points]
    lo, hi = _percentiles(stats, confidence, axis=0)
    return _trimmed_mean_last_axis(x.T), lo, hi


def _percentiles(stats: np.ndarray, confidence: float, axis: int):
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    tail = 100.0 * (1.0 - confidence) / 2.0
    lo, hi = np.percentile(stats, [tail, 100.0 - tail], axis=axis)
    return lo, hi


__all__ = ["iqm", "iqm_over_axis", "iqm_ci", "curve_iqm_ci"]
