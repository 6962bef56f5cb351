"""The table of a mechanism sweep (experiments/sweeps/mechanism_*.toml): per point, how fast and
how far it learned, every seed counted.

    python experiments/mechanism_table.py SWEEP_DIR --out DIR [--threshold 0.95]

Per point: evaluation success (IQM over seeds with its 95 % stratified bootstrap interval,
`door_rl.training.stats`, and each seed's), the env steps at which each seed's training success
first reached the threshold (IQM over the seeds that reached it, and how many did), the share of
relabelled steps that succeeded for their substitute goal over the run (`relabel/success_rate`,
improved PPO only) and the wall clock. Writes mechanism.md and mechanism.json under --out.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from door_rl.io import records
from door_rl.training import stats
from door_rl.training.run_log import read_csv


def steps_to_threshold(rows: list[dict], threshold: float) -> dict[int, int | None]:
    """{seed: env steps of its first training row with train/success_rate >= threshold, or None}."""
    first: dict[int, int | None] = {}
    for r in rows:
        rate = r.get("train/success_rate", math.nan)
        if math.isnan(rate):
            continue
        seed = int(r["seed"])
        first.setdefault(seed, None)
        if first[seed] is None and rate >= threshold:
            first[seed] = int(r["env_steps"])
    return first


def point_record(run_dir: Path, name: str, threshold: float) -> dict:
    summary = json.loads((run_dir / "summary.json").read_text())
    rows = read_csv(run_dir / "metrics.csv")
    success = [e["eval/success_rate"] for e in summary["eval_per_seed"]]
    iqm, lo, hi = stats.iqm_ci(np.asarray(success)[:, None])
    reached = steps_to_threshold(rows, threshold)
    steps = [s for s in reached.values() if s is not None]
    relabel = [r["relabel/success_rate"] for r in rows if not math.isnan(r.get("relabel/success_rate", math.nan))]
    return {"point": name, "algo": summary["algo"], "seeds": summary["seeds"],
            "env_steps_per_seed": summary["env_steps_per_seed"], "wall_s": summary["wall_s_total"],
            "eval_success_iqm": iqm, "eval_success_ci": [lo, hi], "eval_success_per_seed": success,
            "steps_to_threshold_per_seed": [reached.get(s) for s in sorted(reached)],
            "seeds_reaching_threshold": len(steps), "steps_to_threshold_iqm": stats.iqm(np.asarray(steps)) if steps else None,
            "relabel_success_rate_mean": float(np.mean(relabel)) if relabel else None}


def markdown(points: list[dict], threshold: float, meta: dict) -> str:
    header = ["point", "eval success IQM [95 % CI]", "seeds", f"seeds at {threshold:.0%} training success",
              f"env steps to {threshold:.0%} (IQM of those)", "relabelled steps succeeding", "wall [s]"]
    rows = []
    for p in points:
        lo, hi = p["eval_success_ci"]
        rows.append([f"`{p['point']}`", f"{p['eval_success_iqm']:.3f} [{lo:.3f}, {hi:.3f}]", p["seeds"],
                     p["seeds_reaching_threshold"],
                     "never" if p["steps_to_threshold_iqm"] is None else f"{p['steps_to_threshold_iqm']:,.0f}",
                     "—" if p["relabel_success_rate_mean"] is None else f"{p['relabel_success_rate_mean']:.3f}",
                     f"{p['wall_s']:.0f}"])
    return (f"`{meta['command']}` on {meta['machine']}, {meta['date']}: the sweep in `{meta['sweep']}`.\n\n"
            + records.markdown_table(header, rows) + "\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("sweep_dir")
    p.add_argument("--out", required=True)
    p.add_argument("--threshold", type=float, default=0.95)
    a = p.parse_args(argv)
    sweep_dir = Path(a.sweep_dir)
    listed = json.loads((sweep_dir / "points.json").read_text())["points"]
    points = [point_record(sweep_dir / "points" / q["name"], q["name"], a.threshold) for q in listed
              if (sweep_dir / "points" / q["name"] / "summary.json").is_file()]
    if not points:
        raise SystemExit(f"{sweep_dir}: no finished point")
    meta = {**records.provenance(), "sweep": str(sweep_dir), "threshold": a.threshold}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    records.write_json(out / "mechanism.json", {**meta, "points": points})
    text = markdown(points, a.threshold, meta)
    (out / "mechanism.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
