"""Compute latency of the robot runner per control step: observation building + policy + safety
checks, median and p99, on one CPU core, for the numpy and the ONNX paths.

    python benchmarks/runner_latency.py [--policy trained/door_reach_ppo] [--steps 5000] [--out FILE.json]

The states are a stand-in episode's, replayed to the runner re-stamped with the real clock (so
the watchdog sees fresh states); `send` does nothing and the runner does not sleep, so every
step's latency is the runner's own work. Target: p99 < 1 ms for the default 2 x 256 network.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from door_rl.io import records

ROOT = Path(__file__).resolve().parent.parent


class LiveReplay:
    """Recorded states handed out in a loop, each stamped now (a robot answering at once)."""

    def __init__(self, states):
        self.states, self.i = states, 0

    def read(self):
        s = self.states[self.i % len(self.states)]
        self.i += 1
        return dataclasses.replace(s, time_s=time.perf_counter())

    def send(self, command):
        pass

    def hold(self):
        pass

    def stop(self):
        pass


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--policy", default=str(ROOT / "trained" / "door_reach_ppo"), help="a run or kept policy to export")
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--out", help="JSON result file")
    a = p.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    from door_rl.deploy import load_policy
    from door_rl.deploy.runner import Runner
    from door_rl.sim import standin_eval
    from door_rl.sim.standin import StandInDriver
    from door_rl.training import export

    exported = Path(tempfile.mkdtemp()) / "policy"
    export.export_policy(a.policy, exported, onnx=True)
    policy = load_policy(exported)
    driver = StandInDriver(standin_eval.standin_config(policy, perturbed=True), seed=0)
    states = []
    for k in range(5):  # a few episodes' states, so the policy sees varied inputs
        driver.reset(episode_seed=k)
        for _ in range(40):
            s = driver.read()
            states.append(s)
            driver.hold()
    rows = []
    for backend in ("numpy", "onnx"):
        runner = Runner(policy, LiveReplay(states), backend=backend, clock=time.perf_counter, sleep=lambda dt: None)
        runner.run_episode(max_steps=200)  # warm-up
        r = runner.run_episode(max_steps=a.steps)
        rows.append({"backend": backend, "steps": r.steps, "end_reason": r.end_reason,
                     "latency_median_us": r.latency_median_s * 1e6, "latency_p99_us": r.latency_p99_s * 1e6,
                     "overruns": r.overruns})
    # "one core", not records.machine()'s CPU count: the runner's latency is one core's.
    record = {"date": records.today(), "machine": f"{platform.processor() or platform.machine()}, one core",
              "cpu_count": os.cpu_count(), "policy": a.policy,
              "network": {"hidden": policy.spec["architecture"]["hidden"], "obs": policy.observation_size,
                          "act": policy.action_size},
              "command": "python benchmarks/runner_latency.py " + " ".join(argv or __import__("sys").argv[1:]),
              "rows": rows}
    print(json.dumps(record, indent=2))
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        records.write_json(a.out, record)


if __name__ == "__main__":
    main()
