"""A run's metric logs: one CSV in long format (a row per chunk and seed) and TensorBoard.

The CSV (`metrics.csv`) is the source for plots with seed bands; TensorBoard gets one event
directory per seed (`tb/seed_0`, ...) so its curves overlay. Metric names are namespaced
(`train/…`, `eval/…`, `loss/…`, `perf/…`).

Layer: training (may import door_rl.algos, door_rl.envs, door_rl.expert, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import csv
import math
import warnings
from pathlib import Path

from door_rl.io.checkpoint import METRICS_FILE


class RunLog:
    """Appends rows to `metrics.csv` (resuming keeps the rows written so far) and TensorBoard."""

    def __init__(self, out_dir, num_seeds: int, tensorboard: bool = True, enabled: bool = True):
        self.out_dir = Path(out_dir)
        self.path = self.out_dir / METRICS_FILE
        self.num_seeds = num_seeds
        self.enabled = enabled  # a log that writes nothing (the non-leading processes of a multi-host run)
        self._writers = None
        if tensorboard and enabled:
            try:
                from tensorboardX import SummaryWriter  # a small pure-Python writer (brax depends on it)

                self._writers = [SummaryWriter(str(self.out_dir / "tb" / f"seed_{s}")) for s in range(num_seeds)]
            except ImportError:
                warnings.warn("tensorboardX is not installed: metrics go to metrics.csv only", RuntimeWarning)

    def truncate_after(self, iteration: int) -> None:
        """Drops CSV rows past `iteration` (written after the checkpoint a resume starts from)."""
        if not self.enabled or not self.path.exists():
            return
        with open(self.path, newline="") as f:
            rows = list(csv.DictReader(f))
        kept = [r for r in rows if int(float(r["iteration"])) <= iteration]
        if len(kept) != len(rows):
            self._write_all(kept)

    def _write_all(self, rows: list[dict]) -> None:
        fields = _fields(rows)
        tmp = self.path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            w.writerows(rows)
        tmp.replace(self.path)

    def write(self, rows: list[dict]) -> None:
        """Rows with `seed`, `iteration`, `env_steps` and metric columns."""
        if not self.enabled:
            return
        header = []
        if self.path.exists():  # only the header: appending is the common case
            with open(self.path, newline="") as f:
                header = next(csv.reader(f), [])
        if header and set(_fields(rows)) <= set(header):
            with open(self.path, "a", newline="") as f:
                csv.DictWriter(f, fieldnames=header, extrasaction="ignore").writerows(rows)
        else:  # a new file, or new columns (e.g. the first evaluation): rewrite with the wider header
            existing = []
            if header:
                with open(self.path, newline="") as f:
                    existing = list(csv.DictReader(f))
            self._write_all(existing + rows)
        if self._writers:
            for r in rows:
                writer = self._writers[int(r["seed"])]
                for k, v in r.items():
                    if "/" in k and isinstance(v, (int, float)) and math.isfinite(v):
                        writer.add_scalar(k, v, int(r["env_steps"]))
                writer.flush()

    def close(self) -> None:
        for w in self._writers or []:
            w.close()


def _fields(rows: list[dict]) -> list[str]:
    head = ["seed", "chunk", "iteration", "env_steps", "wall_s"]
    rest = sorted({k for r in rows for k in r} - set(head))
    return head + rest


def read_csv(path) -> list[dict]:
    """Rows of a metrics.csv with numbers parsed."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        out.append({k: (float(v) if v not in ("", None) else math.nan) for k, v in r.items()})
    return out


def carried_wall_s(wall_values) -> float:
    """Wall-clock seconds a run's earlier sessions took, from its metrics.csv `wall_s` column (in
    file order): its last value, since each session continues the clock of the one before; runs
    written before the clock was carried restart at 0 after each resume, and their sessions are
    laid end to end. The time between a session's last checkpoint and its end is not counted
    (its rows were never written)."""
    offset, last = 0.0, 0.0
    for wall in wall_values:
        if not math.isfinite(wall):
            continue
        if wall < last:  # a session of an older run: its clock started again at 0
            offset += last
        last = wall
    return offset + last
