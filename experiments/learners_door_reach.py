"""The three learners on DoorReach, several seeds each, in one call: success on 1000 evaluation
episodes per seed, env steps and wall clock (compile included) to 95 % training success, and
training throughput, all on the same device.

    python experiments/learners_door_reach.py --out DIR [--configs ppo trpo improved_ppo ...] [--small]

Each named config, experiments/door_reach_learners/NAME.json (its "algo" says the learner), runs
through `door_rl.training.train` (what `door-rl train` runs) in DIR/runs/NAME;
DIR/learners_door_reach.json and .md hold the table, and DIR/runs.tar.gz every run's files but
its checkpoints (with `--keep`, DIR/kept.tar.gz the kept policies). `--small` is a CPU smoke
test of the same path (a few worlds and steps).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import time
from pathlib import Path

import numpy as np

from door_rl.io import records

HERE = Path(__file__).resolve().parent


def device_name() -> str:
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=30)
        if out.returncode == 0 and out.stdout.strip():
            return out.stdout.strip().splitlines()[0]
    except (OSError, subprocess.SubprocessError):
        pass
    import jax

    return jax.devices()[0].device_kind


def rows_by_chunk(rows: list[dict]) -> dict[int, list[dict]]:
    """The training rows (those with a training success rate) of each chunk, one per seed."""
    by_chunk: dict[int, list[dict]] = {}
    for r in rows:
        if not math.isnan(r.get("train/success_rate", math.nan)):
            by_chunk.setdefault(int(r["chunk"]), []).append(r)
    return dict(sorted(by_chunk.items()))


def time_to(by_chunk: dict[int, list[dict]], threshold: float, seeds: int):
    """(env steps per seed, wall s) at the first chunk whose mean training success over seeds >= threshold."""
    for chunk in by_chunk:
        rs = by_chunk[chunk]
        if len(rs) == seeds and np.mean([r["train/success_rate"] for r in rs]) >= threshold:
            return int(rs[0]["env_steps"]), float(rs[0]["wall_s"])
    return None, None


def run_one(name: str, out: Path, small: bool, log) -> dict:
    from door_rl import training
    from door_rl.algos import registry
    from door_rl.training.config import RunConfig
    from door_rl.training.run_log import read_csv

    spec = json.loads((HERE / "door_reach_learners" / f"{name}.json").read_text())
    algo = spec["algo"]
    fields, run_fields = dict(spec["learner"]), dict(spec["run"])
    if small:
        fields.update(num_envs=8, unroll_length=8, total_env_steps=8 * 8 * 3, policy_hidden=(16,), value_hidden=(16,))
        for k in ("num_minibatches", "value_minibatches"):
            if k in fields:
                fields[k] = 2
        fields["env_overrides"] = {"episode_length": 10}
        run_fields.update(seeds=2, chunk_iterations=1, eval_episodes=8)
    config = registry.config_class(algo).from_dict(fields)
    run_config = RunConfig.from_dict(run_fields)
    run_dir = out / "runs" / name
    t0 = time.perf_counter()
    summary = training.train(config, run_config, run_dir, log=log)
    wall = time.perf_counter() - t0
    rows = read_csv(run_dir / "metrics.csv")
    by_chunk = rows_by_chunk(rows)
    steps95, wall95 = time_to(by_chunk, 0.95, run_config.seeds)
    train_rows = [r for r in rows if not math.isnan(r.get("perf/sps", math.nan))]
    chunks = sorted({int(r["chunk"]) for r in train_rows})
    later = [r["perf/sps"] for r in train_rows if int(r["chunk"]) != chunks[0]] or [r["perf/sps"] for r in train_rows]
    evals = summary["eval_per_seed"]
    chunk_success = [float(np.mean([r["train/success_rate"] for r in rs])) for rs in by_chunk.values()] or [math.nan]
    return {
        "name": name, "algo": algo, "learner": config.to_dict(), "seeds": run_config.seeds, "num_envs": config.num_envs,
        "env_steps_per_seed": summary["env_steps_per_seed"], "wall_s": wall, "compile_s": summary["compile_s"],
        "sps_after_first_chunk": float(np.median(later)),
        "env_steps_to_95": steps95, "wall_s_to_95": wall95,
        "train_success_last": chunk_success[-1], "train_success_best": max(chunk_success),
        "eval_success_mean": float(np.mean([e["eval/success_rate"] for e in evals])),
        "eval_success_per_seed": [e["eval/success_rate"] for e in evals],
        "eval_final_distance_cm": float(np.mean([e["eval/final_distance_mean_m"] for e in evals]) * 100),
        "eval_action_change_sq": float(np.mean([e["eval/action_change_sq_mean"] for e in evals])),
        "eval_episodes_per_seed": run_config.eval_episodes,
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--configs", nargs="+", default=["ppo", "trpo", "improved_ppo"],
                   help="names of experiments/door_reach_learners/NAME.json, run in this order")
    p.add_argument("--small", action="store_true", help="a CPU smoke test of the same path")
    p.add_argument("--keep", metavar="DIR", help="also keep each run's policy here as DIR/door_reach_NAME")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    device = device_name()
    results = []
    for name in a.configs:
        log_path = out / f"{name}.log"
        with open(log_path, "w") as f:
            def log(line, f=f):
                print(line, file=f, flush=True)
                print(f"[{name}] {line}", flush=True)
            results.append(run_one(name, out, a.small, log))
        if a.keep:
            from door_rl import training

            training.keep_policy(out / "runs" / name, Path(a.keep) / f"door_reach_{name}")
        record = {"device": device, "date": records.today(), "results": results,
                  "command": "python experiments/learners_door_reach.py " + " ".join(argv or os.sys.argv[1:])}
        records.write_json(out / "learners_door_reach.json", record)
        write_table(out, device, results)
        # One archive each (the device tool brings back few files, none deeply nested); written
        # after every run so a call cut short still returns what finished.
        pack(out / "runs.tar.gz", out / "runs", skip="checkpoints")
        if a.keep:
            pack(out / "kept.tar.gz", Path(a.keep))
    print((out / "learners_door_reach.md").read_text())


def pack(archive: Path, folder: Path, skip: str | None = None):
    import tarfile

    tmp = archive.with_suffix(".tmp")
    with tarfile.open(tmp, "w:gz") as tar:
        tar.add(folder, arcname=folder.name, filter=lambda m: None if skip and f"/{skip}" in m.name else m)
    tmp.replace(archive)


def write_table(out: Path, device: str, results: list[dict]):
    table = []
    for r in results:
        s95 = f"{r['env_steps_to_95']:,}" if r["env_steps_to_95"] else "not reached"
        w95 = f"{r['wall_s_to_95']:.0f}" if r["wall_s_to_95"] else "—"
        table.append([f"{r['name']} ({r['algo']})", f"{r['seeds']} × {r['num_envs']}", f"{r['env_steps_per_seed']:,}",
                      f"{r['eval_success_mean']:.3f} ({', '.join(f'{v:.3f}' for v in r['eval_success_per_seed'])})",
                      f"{r['eval_final_distance_cm']:.2f}", s95, w95,
                      f"{r['train_success_last']:.2f} / {r['train_success_best']:.2f}",
                      f"{r['sps_after_first_chunk']:,.0f}", f"{r['compile_s']:.0f}"])
    lines = [f"{device}, {records.today()}", "",
             records.markdown_table(["learner", "seeds × worlds", "env steps / seed", "eval success (1000 ep. / seed)",
                                     "final dist. [cm]", "steps to 95 %", "wall s to 95 % (compile incl.)",
                                     "train success last / best chunk", "env steps/s", "compile s"], table)]
    (out / "learners_door_reach.md").write_text("\n".join(lines) + "\n")

if __name__ == "__main__":
    main()
