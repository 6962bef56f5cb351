"""Training success against the run's clock, from `time_to_success.py` JSON files: one line per
row of each file, a point per chunk, the threshold drawn across. The wall clock is the run's own
(compile and start-up included), so the curves show where a first run's time goes: the flat
start before the first chunk, then learning.

    python benchmarks/plot_time_to_success.py --out curve.png LABEL=RESULT.json [LABEL=RESULT.json ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def load(items: list[str]) -> list[tuple[str, dict]]:
    """[(label, row)] for every row of every LABEL=PATH item (a file's rows labelled by its run)."""
    lines = []
    for item in items:
        label, sep, path = item.partition("=")
        if not sep or not label or not path:
            raise SystemExit(f"each result must be LABEL=PATH, got {item!r}")
        record = json.loads(Path(path).read_text())
        rows = record.get("rows") or []
        if not rows or not all(r.get("curve") for r in rows):
            raise SystemExit(f"{path}: no learning curve in its rows (written by time_to_success.py since 2026-12-24)")
        for r in rows:
            lines.append((label if len(rows) == 1 else f"{label}, {r['run']}", r))
    return lines


def plot(lines: list[tuple[str, dict]], out: str, threshold: float = 0.95, title: str | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    for label, row in lines:
        # The run's clock starts at 0 before the first chunk: the flat piece is the start-up.
        wall = [0.0] + [p["wall_s"] for p in row["curve"]]
        success = [0.0] + [p["train_success"] for p in row["curve"]]
        (line,) = ax.plot(wall, success, marker=".", label=label)
        if row.get("wall_s_to_threshold") is not None:
            ax.axvline(row["wall_s_to_threshold"], color=line.get_color(), lw=0.8, ls=":")
    ax.axhline(threshold, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("run's clock, s (compile and start-up included)")
    ax.set_ylabel("training success (mean over seeds)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="the PNG to write")
    p.add_argument("--threshold", type=float, default=0.95)
    p.add_argument("--title")
    p.add_argument("results", nargs="+", metavar="LABEL=RESULT.json")
    a = p.parse_args(argv)
    plot(load(a.results), a.out, a.threshold, a.title)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
