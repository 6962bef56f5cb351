"""Plots of a sweep directory (`door_rl.training.sweep`), each PNG with the CSV of what it shows.

    from door_rl.training.sweep_plots import plot_sweep
    paths = plot_sweep("runs/pointreach_demo")       # PNGs under runs/pointreach_demo/plots/

Written into `SWEEP_DIR/plots/`:
  * `curves_return.png` / `.csv`: the training episode return of every grid point (the IQM over
    its seeds, with the 95 % stratified bootstrap interval as a band, `door_rl.training.stats`)
    against episodes finished (per seed), against environment steps (per seed) and against
    wall-clock time, one panel each.
  * `curves_success.png` / `.csv`: the same for the training success rate.
  * `final_distance_box.png` / `final_distance.csv`: a box plot per finished point of the final
    distance to the target of its seeds' evaluations (eval.json, `eval/final_distance_mean_m`:
    one value per seed), the seeds drawn as dots.

The curves come from each point's metrics.csv (a row per seed and chunk: `env_steps`, `wall_s`,
`train/episodes`, `train/episode_return`, `train/success_rate`). Episodes finished differ
between seeds, so on that axis (and wherever the seeds' x values differ) every seed's curve is
interpolated onto 50 common points over the range all seeds cover. A resumed run's `wall_s`
carries on from its earlier sessions; in runs written before it did, it restarts at 0 when a run
resumes, and those sessions are laid end to end (either way the time lost between a kill and the
last checkpoint is not counted). Chunks in which no episode finished have no return and are left out.

Layer: training (may import door_rl.algos, door_rl.envs, door_rl.expert, door_rl.robot,
door_rl.validation); matplotlib (Agg) is imported on first use.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from door_rl.io.checkpoint import CONFIG_FILE, EVAL_FILE, METRICS_FILE
from door_rl.training.run_log import read_csv
from door_rl.training.stats import curve_iqm_ci
from door_rl.validation import read_json

PLOTS_DIR = "plots"
X_AXES = (("episodes", "episodes finished per seed"), ("env_steps", "environment steps per seed"),
          ("wall_s", "wall-clock time (s)"))
METRICS = (("return", "train/episode_return", "training episode return"),
           ("success", "train/success_rate", "training success rate"))
_GRID_POINTS = 50


def sweep_points(sweep_dir) -> list[dict]:
    """[{name, algo, dir}] of a sweep directory's points (points.json, else points/*/config.json)."""
    from door_rl.training.sweep import POINTS_DIR, POINTS_FILE

    sweep_dir = Path(sweep_dir)
    if (sweep_dir / POINTS_FILE).is_file():
        record = read_json(sweep_dir / POINTS_FILE, "sweep points")
        return [{"name": p["name"], "algo": p["algo"], "dir": sweep_dir / p["dir"]} for p in record["points"]]
    if not (sweep_dir / POINTS_DIR).is_dir():
        raise ValueError(f"{sweep_dir} is not a sweep directory (no {POINTS_FILE} nor {POINTS_DIR}/) "
                         f"nor a run directory (no {CONFIG_FILE})")
    out = []
    for d in sorted((sweep_dir / POINTS_DIR).iterdir()):
        if (d / CONFIG_FILE).is_file():
            out.append({"name": d.name, "algo": read_json(d / CONFIG_FILE, "run config").get("algo", "?"), "dir": d})
    return out


def seed_series(run_dir) -> dict[int, dict[str, np.ndarray]]:
    """{seed: {"episodes", "env_steps", "wall_s", "train/episode_return", "train/success_rate"}}
    of a run's training rows (in iteration order; episodes and wall time cumulative)."""
    path = Path(run_dir) / METRICS_FILE
    if not path.is_file():
        return {}
    rows = [r for r in read_csv(path) if math.isfinite(r.get("train/episodes", math.nan))]
    out = {}
    for seed in sorted({int(r["seed"]) for r in rows}):
        mine = sorted((r for r in rows if int(r["seed"]) == seed), key=lambda r: r["iteration"])
        wall, offset, last = [], 0.0, 0.0
        for r in mine:
            if r["wall_s"] < last:  # a new session of a run written before wall_s was carried on: its clock restarted
                offset += last
            last = r["wall_s"]
            wall.append(offset + r["wall_s"])
        out[seed] = {"episodes": np.cumsum([r["train/episodes"] for r in mine]),
                     "env_steps": np.array([r["env_steps"] for r in mine]), "wall_s": np.array(wall),
                     **{m: np.array([r.get(m, math.nan) for r in mine]) for _, m, _ in METRICS}}
    return out


def curve(series: dict, x_key: str, y_key: str):
    """(x [points], y [seeds, points]) over seeds, interpolated onto common x where they differ;
    None when no seed has a finite value."""
    pairs = []
    for s in series.values():
        ok = np.isfinite(s[y_key])
        if ok.any():
            pairs.append((s[x_key][ok].astype(float), s[y_key][ok]))
    if not pairs:
        return None
    if all(len(x) == len(pairs[0][0]) and np.array_equal(x, pairs[0][0]) for x, _ in pairs):
        return pairs[0][0], np.stack([y for _, y in pairs])
    lo, hi = max(x[0] for x, _ in pairs), min(x[-1] for x, _ in pairs)
    if hi < lo:  # the seeds' ranges do not overlap: nothing common to aggregate
        return None
    grid = np.linspace(lo, hi, _GRID_POINTS) if hi > lo else np.array([lo])
    return grid, np.stack([np.interp(grid, x, y) for x, y in pairs])


def _write_csv(path: Path, fields: list[str], rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colors(n: int):
    plt = _pyplot()
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def plot_sweep(sweep_dir, reps: int = 2000, seed: int = 0) -> list[Path]:
    """Writes the sweep's PNGs and their CSVs into `SWEEP_DIR/plots/` and returns the PNGs' paths."""
    sweep_dir = Path(sweep_dir)
    points = sweep_points(sweep_dir)
    if not points:
        raise ValueError(f"{sweep_dir}: no grid point has been run yet")
    plt = _pyplot()
    out_dir = sweep_dir / PLOTS_DIR
    out_dir.mkdir(parents=True, exist_ok=True)
    colors = dict(zip((p["name"] for p in points), _colors(len(points))))
    series = {p["name"]: seed_series(p["dir"]) for p in points}
    written = []

    for tag, y_key, y_label in METRICS:
        fig, axes = plt.subplots(1, len(X_AXES), figsize=(5.0 * len(X_AXES), 3.8), squeeze=False)
        rows = []
        for ax, (x_key, x_label) in zip(axes[0], X_AXES):
            for p in points:
                c = curve(series[p["name"]], x_key, y_key)
                if c is None:
                    continue
                x, y = c
                mid, lo, hi = curve_iqm_ci(y, reps=reps, seed=seed)
                n = y.shape[0]
                ax.plot(x, mid, color=colors[p["name"]], label=f"{p['name']} ({n} seed{'s' * (n > 1)})")
                ax.fill_between(x, lo, hi, color=colors[p["name"]], alpha=0.2, linewidth=0)
                rows += [{"point": p["name"], "algo": p["algo"], "x_axis": x_key, "x": float(xi), "iqm": float(m),
                          "ci_lo": float(a), "ci_hi": float(b), "seeds": n} for xi, m, a, b in zip(x, mid, lo, hi)]
            ax.set_xlabel(x_label)
            ax.set_ylabel(f"{y_label} (IQM)")
            ax.grid(alpha=0.3)
        handles, labels = axes[0][0].get_legend_handles_labels()
        if handles:
            fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 3), fontsize=8,
                       bbox_to_anchor=(0.5, 0.0))
        fig.suptitle(f"{sweep_dir.name}: {y_label}, IQM over seeds with 95 % stratified bootstrap CI", fontsize=10)
        n_rows = math.ceil(max(len(labels), 1) / 3)
        fig.tight_layout(rect=(0, 0.06 * n_rows + 0.02, 1, 1))
        png = out_dir / f"curves_{tag}.png"
        fig.savefig(png, dpi=110)
        plt.close(fig)
        _write_csv(out_dir / f"curves_{tag}.csv", ["point", "algo", "x_axis", "x", "iqm", "ci_lo", "ci_hi", "seeds"],
                   rows)
        written.append(png)

    # final distance of the evaluations, per seed
    rows, boxes = [], []
    for p in points:
        path = Path(p["dir"]) / EVAL_FILE
        if not path.is_file():
            continue
        per_seed = read_json(path, "evaluation")["seeds"]
        values = [e["eval/final_distance_mean_m"] for e in per_seed]
        boxes.append((p, values))
        rows += [{"point": p["name"], "algo": p["algo"], "seed": e["seed"],
                  "final_distance_mean_m": e["eval/final_distance_mean_m"], "success_rate": e["eval/success_rate"]}
                 for e in per_seed]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.4 * len(boxes) + 2), 4.2))
    if boxes:
        ax.boxplot([v for _, v in boxes], positions=range(len(boxes)), widths=0.5)
        for i, (p, values) in enumerate(boxes):
            jitter = np.linspace(-0.08, 0.08, len(values)) if len(values) > 1 else [0.0]
            ax.scatter(i + np.asarray(jitter), values, color=colors[p["name"]], s=14, zorder=3)
        ax.set_xticks(range(len(boxes)))
        ax.set_xticklabels([p["name"] for p, _ in boxes], rotation=20, ha="right", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no finished point yet", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylabel("final distance to target (m), per seed")
    ax.set_title(f"{sweep_dir.name}: evaluation final distance", fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    png = out_dir / "final_distance_box.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    _write_csv(out_dir / "final_distance.csv", ["point", "algo", "seed", "final_distance_mean_m", "success_rate"], rows)
    written.append(png)
    return written


__all__ = ["plot_sweep", "sweep_points", "seed_series", "curve", "PLOTS_DIR"]
