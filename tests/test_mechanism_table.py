"""experiments/mechanism_table.py: each seed's env steps to the training-success threshold, and a
point's record from a run folder's files."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "experiments" / "mechanism_table.py"


def _load():
    spec = importlib.util.spec_from_file_location("mechanism_table", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_steps_to_threshold_is_each_seeds_first_row_at_it():
    table = _load()
    rows = [{"seed": s, "env_steps": 100 * c, "train/success_rate": rate}
            for c, rates in enumerate([(0.1, 0.0), (0.96, 0.5), (0.2, 0.94), (1.0, 0.95)], start=1)
            for s, rate in enumerate(rates)]
    rows.append({"seed": 0, "env_steps": 500, "train/success_rate": math.nan})  # an eval-only row
    assert table.steps_to_threshold(rows, 0.95) == {0: 200, 1: 400}
    assert table.steps_to_threshold(rows, 0.99) == {0: 400, 1: None}


def test_a_points_record_counts_every_seed(tmp_path):
    table = _load()
    run = tmp_path / "p"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps({
        "algo": "ppo", "seeds": 3, "env_steps_per_seed": 300, "wall_s_total": 12.0,
        "eval_per_seed": [{"eval/success_rate": v} for v in (1.0, 0.5, 0.0)]}))
    lines = ["seed,chunk,iteration,env_steps,wall_s,train/success_rate"]
    lines += [f"{s},{c},{c},{100 * c},{c},{rate}" for c, rates in enumerate([(0.5, 0.1, 0.0), (1.0, 0.2, 0.0)], 1)
              for s, rate in enumerate(rates)]
    (run / "metrics.csv").write_text("\n".join(lines) + "\n")
    record = table.point_record(run, "p", 0.95)
    assert record["steps_to_threshold_per_seed"] == [200, None, None] and record["seeds_reaching_threshold"] == 1
    assert record["eval_success_per_seed"] == [1.0, 0.5, 0.0] and record["relabel_success_rate_mean"] is None
    assert "never" not in table.markdown([record], 0.95, {"command": "c", "machine": "m", "date": "d", "sweep": "s"})
