"""Learning curves from a run's metrics.csv, with a band over seeds (matplotlib, imported lazily).

Layer: training (may import door_rl.algos, door_rl.envs, door_rl.expert, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from door_rl.io.checkpoint import CONFIG_FILE, METRICS_FILE
from door_rl.training.run_log import read_csv
from door_rl.validation import read_json

PLOT_FILE = "plots/learning_curves.png"  # where `plot_run` writes, inside the run's folder


def curves(run_dir, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """(env_steps [n], values [seeds, n]) of a metric logged once per chunk (NaN where missing)."""
    rows = [r for r in read_csv(Path(run_dir) / METRICS_FILE) if metric in r]
    steps = np.array(sorted({r["env_steps"] for r in rows}))
    seeds = sorted({int(r["seed"]) for r in rows})
    values = np.full((len(seeds), len(steps)), np.nan)
    index = {s: i for i, s in enumerate(steps)}
    for r in rows:
        if not math.isnan(r[metric]):
            values[seeds.index(int(r["seed"])), index[r["env_steps"]]] = r[metric]
    return steps, values


def plot_learning_curves(runs: dict, metrics=("train/success_rate", "train/episode_return"), out=None, title=None):
    """One panel per metric; each run (label -> run dir) is its seeds' mean with a min-max band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(metrics), figsize=(5.2 * len(metrics), 3.6), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        for label, run_dir in runs.items():
            steps, values = curves(run_dir, metric)
            keep = ~np.all(np.isnan(values), axis=0)
            steps, values = steps[keep], values[:, keep]
            if not steps.size:
                continue
            mean = np.nanmean(values, axis=0)
            line, = ax.plot(steps / 1e6, mean, label=f"{label} ({values.shape[0]} seed{'s' * (values.shape[0] > 1)})")
            if values.shape[0] > 1:
                ax.fill_between(steps / 1e6, np.nanmin(values, 0), np.nanmax(values, 0), color=line.get_color(), alpha=0.25)
        ax.set_xlabel("environment steps per seed (millions)")
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    if out is not None:
        fig.savefig(out, dpi=110)
        plt.close(fig)
    return fig


def plot_run(run_dir) -> Path:
    """One run's learning curves (`plot_learning_curves`: its seeds' mean and range) written to
    RUN/plots/learning_curves.png, labelled with its env and learner; returns the PNG's path."""
    run_dir = Path(run_dir)
    if not (run_dir / METRICS_FILE).is_file():
        raise ValueError(f"{run_dir} has no {METRICS_FILE} yet (no chunk of it has been saved)")
    record = read_json(run_dir / CONFIG_FILE, "run config")
    env = record.get("env", {}).get("name", "?") if isinstance(record.get("env"), dict) else "?"
    label = f"{env} / {record.get('algo', '?')}"
    out = run_dir / PLOT_FILE
    out.parent.mkdir(exist_ok=True)
    plot_learning_curves({label: run_dir}, out=out, title=str(run_dir))
    return out
