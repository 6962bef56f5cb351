"""Wall-clock of `door-rl eval` on kept policies: one process per row, compile included, with
XLA's persistent cache off (every row compiles from scratch, as a first evaluation does).

    python benchmarks/eval_time.py [--runs trained/door_reach_ppo=64 trained/door_open_ppo=16]
                                   [--out FILE.json]

Each row: the run, the episodes, seconds in all and the evaluation's mean episode length. Run it
at two commits to compare (the numbers in docs/benchmarks.md came from that, with
`trained/door_open_ppo_strict_hand_dr=16` as the DoorOpen row: that policy is archived, and
trained/README.md says how to restore it; the default's DoorOpen row is the kept policy).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from door_rl.io import records

ROOT = Path(__file__).resolve().parent.parent

ONE_ROW = """
import json, sys, time
t0 = time.perf_counter()
from door_rl import training
record = training.evaluate_run(sys.argv[1], episodes=int(sys.argv[2]), seed=0, log=lambda line: None)
m = record["mean_over_seeds"]
print(json.dumps({"seconds": time.perf_counter() - t0, "episode_length_mean": m["eval/episode_length_mean"],
                  "success_rate": m["eval/success_rate"]}))
"""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", nargs="+", default=["trained/door_reach_ppo=64", "trained/door_open_ppo=16"],
                   help="RUN=EPISODES pairs")
    p.add_argument("--out", default=None, help="also write the rows as JSON here")
    a = p.parse_args(argv)
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": ""}  # set (even empty): neither JAX nor door_rl turns the cache on
    rows = []
    for spec in a.runs:
        run, _, episodes = spec.partition("=")
        if not episodes.isdigit() or int(episodes) < 1:
            p.error(f"--runs: {spec!r} must be RUN=EPISODES with EPISODES >= 1")
        proc = subprocess.run([sys.executable, "-c", ONE_ROW, str(ROOT / run), episodes], capture_output=True,
                              text=True, env=env, cwd=ROOT)
        if proc.returncode != 0:
            print(proc.stderr[-3000:], file=sys.stderr)
            return 1
        rows.append({"run": run, "episodes": int(episodes), **json.loads(proc.stdout.strip().splitlines()[-1])})
        r = rows[-1]
        print(f"{r['run']:<42} {r['episodes']:>5} episodes  {r['seconds']:7.1f} s  "
              f"mean length {r['episode_length_mean']:6.1f}  success {r['success_rate']:.3f}", flush=True)
    if a.out:
        records.write_json(a.out, {"machine": records.machine(), "cpus": os.cpu_count(), "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
