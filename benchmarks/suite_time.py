"""Where the test suite's time goes: per file and per test, wall time and XLA's work (how many
programs were compiled, their seconds, and the seconds of tracing and lowering before them).

    python benchmarks/suite_time.py --out docs/data/suite_time            # runs the README's test command
    python benchmarks/suite_time.py --from-profile /tmp/profile --out DIR  # a profile already written

The suite is run as the README runs it (`pytest -q -n 2 --dist loadfile`) with
DOOR_RL_TEST_PROFILE set, so that tests/conftest.py writes one JSON line per test phase and
worker; the table sums them per file. A file's wall time is its tests' setup, call and teardown
summed on the worker that ran it (its module fixtures included); XLA's figures are this process's
only: a test that starts a subprocess (the command line, a notebook's kernel) shows its time
there as wall time without compilations. Writes suite_time.md and suite_time.json under --out.
"""

from __future__ import annotations

import argparse
import collections
import glob
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from door_rl.io import records

ROOT = Path(__file__).resolve().parent.parent
TEST_COMMAND = ["-m", "pytest", "-q", "-n", "2", "--dist", "loadfile"]


def read_profile(prefix: str) -> list[dict]:
    """The JSON lines of every worker's profile file (`prefix.gw0`, `prefix.gw1`, ...); the
    controller's own file (`prefix.main`) only when no worker wrote one (a serial run)."""
    paths = sorted(glob.glob(prefix + ".gw*")) or sorted(glob.glob(prefix + ".main"))
    rows = []
    for path in paths:
        worker = path.rsplit(".", 1)[1]
        with open(path) as f:
            rows += [dict(json.loads(line), worker=worker) for line in f if line.strip()]
    return rows


def per_test(rows: list[dict]) -> dict[str, dict]:
    tests: dict[str, dict] = {}
    for r in rows:
        t = tests.setdefault(r["test"], {"wall_s": 0.0, "compiles": 0, "compile_s": 0.0, "trace_s": 0.0,
                                         "lower_s": 0.0, "worker": r["worker"], "outcome": "passed"})
        t["wall_s"] += r["wall_s"]
        for k in ("compiles", "compile_s", "trace_s", "lower_s"):
            t[k] += r.get(k, 0)
        if r["outcome"] == "failed" or (r["outcome"] == "skipped" and t["outcome"] == "passed"):
            t["outcome"] = r["outcome"]
    return tests


def per_file(tests: dict[str, dict]) -> dict[str, dict]:
    files: dict[str, dict] = collections.defaultdict(lambda: {"tests": 0, "wall_s": 0.0, "compiles": 0,
                                                               "compile_s": 0.0, "trace_lower_s": 0.0})
    for name, t in tests.items():
        f = files[name.split("::")[0]]
        f["tests"] += 1
        f["wall_s"] += t["wall_s"]
        f["compiles"] += t["compiles"]
        f["compile_s"] += t["compile_s"]
        f["trace_lower_s"] += t["trace_s"] + t["lower_s"]
        f["worker"] = t["worker"]
    return dict(files)


def markdown(files: dict[str, dict], tests: dict[str, dict], meta: dict, top: int = 15) -> str:
    lines = [f"# The test suite's time ({meta['date']})", "",
             f"`{meta['command']}` on {meta['machine']}, commit {meta['commit']}: {meta['passed']} passed, "
             f"{meta['skipped']} skipped, {meta['wall_s']:.0f} s wall; XLA compiled {meta['compiles']} programs in "
             f"this suite's own processes, {meta['compile_s']:.0f} s, and traced and lowered for "
             f"{meta['trace_lower_s']:.0f} s (both workers' seconds summed).", "",
             "| file | tests | wall [s] | compilations | compile [s] | trace + lower [s] | worker |",
             "|---|---|---|---|---|---|---|"]
    for name, f in sorted(files.items(), key=lambda kv: -kv[1]["wall_s"]):
        lines.append(f"| `{name}` | {f['tests']} | {f['wall_s']:.1f} | {f['compiles']} | {f['compile_s']:.1f} | "
                     f"{f['trace_lower_s']:.1f} | {f['worker']} |")
    lines += ["", f"The {top} slowest tests:", "", "| test | wall [s] | compilations | compile [s] |", "|---|---|---|---|"]
    for name, t in sorted(tests.items(), key=lambda kv: -kv[1]["wall_s"])[:top]:
        lines.append(f"| `{name}` | {t['wall_s']:.1f} | {t['compiles']} | {t['compile_s']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="folder for suite_time.md and suite_time.json")
    p.add_argument("--from-profile", default=None, help="read this profile prefix instead of running the suite")
    p.add_argument("pytest_args", nargs="*", help="extra arguments for pytest (e.g. a test file)")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    command = "pytest -q -n 2 --dist loadfile" + "".join(f" {x}" for x in a.pytest_args)
    wall = None
    if a.from_profile is None:
        prefix = os.path.join(tempfile.mkdtemp(prefix="door_rl_suite_"), "profile")
        t0 = time.perf_counter()
        run = subprocess.run([sys.executable, *TEST_COMMAND, *a.pytest_args], cwd=ROOT,
                             env=dict(os.environ, DOOR_RL_TEST_PROFILE=prefix))
        wall = time.perf_counter() - t0
        if run.returncode not in (0, 1):
            print(f"pytest exited {run.returncode}", file=sys.stderr)
    else:
        prefix = a.from_profile
    tests = per_test(read_profile(prefix))
    if not tests:
        raise SystemExit(f"no profile lines under {prefix}.*: was DOOR_RL_TEST_PROFILE reaching the tests?")
    files = per_file(tests)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    outcomes = collections.Counter(t["outcome"] for t in tests.values())
    meta = {**records.provenance(command), "commit": commit or "?", "passed": outcomes.get("passed", 0), "skipped": outcomes.get("skipped", 0),
            "failed": outcomes.get("failed", 0),
            "wall_s": wall if wall is not None else max(sum(t["wall_s"] for t in tests.values() if t["worker"] == w)
                                                        for w in {t["worker"] for t in tests.values()}),
            "compiles": sum(f["compiles"] for f in files.values()),
            "compile_s": sum(f["compile_s"] for f in files.values()),
            "trace_lower_s": sum(f["trace_lower_s"] for f in files.values())}
    records.write_json(out / "suite_time.json", {"meta": meta, "files": files, "tests": tests})
    (out / "suite_time.md").write_text(markdown(files, tests, meta))
    print(markdown(files, tests, meta))
    return 0


if __name__ == "__main__":
    sys.exit(main())
