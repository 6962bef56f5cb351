"""Sweeps (`door_rl.training.sweep`): a 2 x 2 grid of 2-seed PointReach points runs, stops after one
point, is interrupted inside the next, resumes without redoing the finished point and continues
the interrupted one from its checkpoint; its summary and plots are written; a bad sweep file is
one ValueError naming the key; the IQM and its stratified bootstrap interval
(`door_rl.training.stats`) against hand-computed cases; the Ray backend (if ray is installed) runs
a two-point sweep on a local Ray instance, each point in a worker process, to the same learning
results as the local backend.

The grid varies the algorithm and `total_env_steps`: a point of the same algorithm with another
run length compiles to the same chunk, so the second one (and the resumed one) come from the
persistent compilation cache (tests/conftest.py), as do the Ray test's points; the file took about 55 s on
the 2-core machine (2026-12-25), 25 s of it the Ray test."""

from __future__ import annotations

import csv
import json
import os
import sys

import numpy as np
import pytest

from door_rl.training import stats, sweep
from door_rl.io.checkpoint import list_steps

SWEEP = """
name = "sweep_test"
seeds = 2

[base]
env_name = "PointReach"
num_envs = 16
unroll_length = 8
num_minibatches = 2
update_epochs = 2
policy_hidden = [16]
value_hidden = [16]

[base.env_overrides]
episode_length = 8

[run]
chunk_iterations = 1
checkpoint_every = 1
keep_checkpoints = 1
eval_episodes = 8
tensorboard = false

[grid]
algo = ["ppo", "improved_ppo"]
total_env_steps = [256, 384]

[algo_fields.improved_ppo]
relabel_share = 0.5
relabel_k = 2
"""
NAMES = ["algo=ppo,total_env_steps=256", "algo=ppo,total_env_steps=384",
         "algo=improved_ppo,total_env_steps=256", "algo=improved_ppo,total_env_steps=384"]


class _Interrupt(Exception):
    pass


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    """The sweep run in three calls: stop after one point, interrupted in the second point's
    second chunk, then to the end; the logs and the first point's file times in between."""
    root = tmp_path_factory.mktemp("sweep")
    path = root / "grid.toml"
    path.write_text(SWEEP)
    s = sweep.load_sweep(path)
    out = root / "out"
    logs = {1: [], 2: [], 3: [], 4: []}

    rows1 = sweep.run_sweep(s, out, log=logs[1].append, stop_after_points=1)
    first = out / "points" / NAMES[0]
    times = {f: (first / f).stat().st_mtime_ns for f in ("summary.json", "metrics.csv", "eval.json")}

    progress_lines = []

    def interrupting_log(msg):  # raises in the second point's second chunk (its first is checkpointed)
        logs[2].append(msg)
        if f"| {NAMES[1]} " in msg and "return" in msg:
            progress_lines.append(msg)
            if len(progress_lines) == 2:
                raise _Interrupt

    with pytest.raises(_Interrupt):
        sweep.run_sweep(s, out, log=interrupting_log)
    partial_steps = list_steps(out / "points" / NAMES[1] / "checkpoints")
    partial_summary = (out / "points" / NAMES[1] / "summary.json").exists()

    rows3 = sweep.run_sweep(path, out, log=logs[3].append)
    rows4 = sweep.run_sweep(s, out, log=logs[4].append)
    return dict(sweep=s, out=out, logs=logs, rows1=rows1, rows3=rows3, rows4=rows4, times=times,
                partial_steps=partial_steps, partial_summary=partial_summary)


def test_points_have_stable_names_and_dirs(ran):
    s = ran["sweep"]
    assert [p.name for p in s.points] == NAMES
    assert [p.config.total_env_steps for p in s.points] == [256, 384, 256, 384]
    assert [type(p.config).__name__ for p in s.points] == ["PPOConfig"] * 2 + ["ImprovedPPOConfig"] * 2
    assert s.points[2].config.relabel_share == 0.5 and s.points[0].run_config.seeds == 2
    assert s.points[0].run_dir(ran["out"]) == ran["out"] / "points" / NAMES[0]


def test_a_stopped_and_interrupted_sweep_resumes_without_redoing_finished_points(ran):
    out, logs = ran["out"], ran["logs"]
    assert [r["status"] for r in ran["rows1"]] == ["finished", "not started", "not started", "not started"]
    # the interrupted point kept its first chunk's checkpoint and no summary
    assert ran["partial_steps"] and not ran["partial_summary"]
    # the third call skipped the finished point, resumed the interrupted one, ran the rest
    text3 = "\n".join(logs[3])
    assert "1 finished already, 1 to resume, 2 new" in text3
    assert f"starting {NAMES[0]}" not in text3 and f"resuming {NAMES[1]}" in text3
    assert f"[{NAMES[1]}] resumed from" in text3
    assert all(f"starting {n}" in text3 for n in NAMES[2:])
    first = out / "points" / NAMES[0]
    assert {f: (first / f).stat().st_mtime_ns for f in ran["times"]} == ran["times"]
    # a fourth call has nothing to do
    assert "4 finished already, 0 to resume, 0 new" in "\n".join(logs[4])
    assert not any("starting" in m or "resuming" in m for m in logs[4])
    # the live line: points done / total, the point, its latest return, an ETA
    assert any(m.startswith("sweep 2/4 points done | algo=improved_ppo") and "return" in m and "ETA" in m
               for m in logs[3])
    # the resumed point's log has each chunk once per seed
    with open(out / "points" / NAMES[1] / "metrics.csv", newline="") as f:
        keys = [(r["seed"], r["iteration"]) for r in csv.DictReader(f) if r["train/episodes"]]
    assert sorted(keys) == sorted({(str(s), str(i)) for s in range(2) for i in range(1, 4)})


def test_the_summary_has_a_row_per_point(ran):
    out = ran["out"]
    assert (out / "sweep.toml").read_text() == SWEEP
    assert [p["name"] for p in json.loads((out / "points.json").read_text())["points"]] == NAMES
    with open(out / "summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["point"] for r in rows] == NAMES and {r["status"] for r in rows} == {"finished"}
    for r, steps in zip(rows, (256, 384, 256, 384)):
        assert int(r["env_steps_per_seed"]) == steps and int(r["seeds"]) == 2
        per_seed = [float(v) for v in r["eval_success_per_seed"].split(";")]
        assert len(per_seed) == 2 and float(r["eval_success_mean"]) == pytest.approx(np.mean(per_seed), abs=1e-3)
        assert float(r["eval_success_ci_lo"]) <= float(r["eval_success_iqm"]) <= float(r["eval_success_ci_hi"])
        assert 0 < float(r["final_distance_mean_m"]) < 2 and float(r["wall_s"]) > 0
        assert r["total_env_steps"] == str(steps) and r["algo"] in ("ppo", "improved_ppo")
    md = (out / "summary.md").read_text()
    assert all(n in md for n in NAMES)


def test_plot_sweep_writes_pngs_and_their_data(ran):
    from door_rl.training.sweep_plots import plot_sweep

    paths = plot_sweep(ran["out"], reps=200)
    assert {p.name for p in paths} == {"curves_return.png", "curves_success.png", "final_distance_box.png"}
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    with open(ran["out"] / "plots" / "curves_return.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert {r["x_axis"] for r in rows} == {"episodes", "env_steps", "wall_s"} and {r["point"] for r in rows} == set(NAMES)
    for r in rows:
        assert float(r["ci_lo"]) - 1e-9 <= float(r["iqm"]) <= float(r["ci_hi"]) + 1e-9
    long = [r for r in rows if r["point"] == NAMES[1] and r["x_axis"] == "env_steps"]
    assert [float(r["x"]) for r in long] == [128, 256, 384]
    with open(ran["out"] / "plots" / "final_distance.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == 4 * 2


def test_a_sweep_dir_holding_another_config_is_refused_before_anything_runs(ran, tmp_path):
    path = tmp_path / "changed.toml"
    path.write_text(SWEEP.replace("update_epochs = 2", "update_epochs = 3"))
    logs = []
    with pytest.raises(ValueError, match="another configuration"):
        sweep.run_sweep(path, ran["out"], log=logs.append)
    assert not logs


# ----------------------------------------------------------------------------- bad files
def _edit(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new)


BAD = {
    "unknown top-level key": (lambda t: 'grids = 1\n' + t, r"unknown top-level key.*'grids'"),
    "unknown algorithm": (lambda t: _edit(t, '["ppo", "improved_ppo"]', '["ppo", "sac"]'),
                          r"grid\.algo.*unknown algorithm 'sac'"),
    "empty grid": (lambda t: 'algo = "ppo"\n' + t.split("[grid]")[0] + "[grid]\n", r"`grid` is empty"),
    "empty value list": (lambda t: _edit(t, "total_env_steps = [256, 384]", "total_env_steps = []"),
                         r"grid\.total_env_steps` is an empty list"),
    "a scalar grid value": (lambda t: _edit(t, "total_env_steps = [256, 384]", "total_env_steps = 256"),
                            r"grid\.total_env_steps` must be a list"),
    "wrong type": (lambda t: _edit(t, "total_env_steps = [256, 384]", 'learning_rate = ["fast"]'),
                   r"grid point algo=ppo,learning_rate=fast: PPOConfig\.learning_rate must be a number"),
    "out of range": (lambda t: _edit(t, "num_envs = 16", "num_envs = 0"), r"grid point .*PPOConfig\.num_envs"),
    "seeds = 0": (lambda t: _edit(t, "seeds = 2", "seeds = 0"), r"seeds must be an integer in \[1, 4096\], got 0"),
    "unknown field": (lambda t: _edit(t, "num_envs = 16", "num_envs = 16\nrelabel_k = 2"),
                      r"`base\.relabel_k`: 'relabel_k' is not a field of PPOConfig \(algo 'ppo'\)"),
    "a run field in base": (lambda t: _edit(t, "num_envs = 16", "num_envs = 16\neval_episodes = 4"),
                            r"'eval_episodes' is not a field of PPOConfig.*put it under \[run\]"),
    "unknown run field": (lambda t: _edit(t, "eval_episodes = 8", "eval_episode = 8"),
                          r"\[run\]: unknown RunConfig field\(s\) \['eval_episode'\]"),
    "seeds under run": (lambda t: _edit(t, "eval_episodes = 8", "eval_episodes = 8\nseeds = 3"), r"run\.seeds"),
    "unknown algo_fields algorithm": (lambda t: _edit(t, "[algo_fields.improved_ppo]", "[algo_fields.hppo]"),
                                      r"algo_fields\.hppo.*unknown algorithm"),
    "unknown env field": (lambda t: _edit(t, "episode_length = 8", "episode_lenght = 8"), r"episode_lenght"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_sweep_file_names_the_key(case, tmp_path):
    edit, pattern = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(edit(SWEEP))
    with pytest.raises(ValueError, match=pattern):
        sweep.load_sweep(path)


def test_a_json_sweep_file_and_the_example_load(tmp_path):
    import tomllib
    from pathlib import Path

    path = tmp_path / "grid.json"
    path.write_text(json.dumps(tomllib.loads(SWEEP)))
    assert [p.name for p in sweep.load_sweep(path).points] == NAMES
    example = Path(__file__).resolve().parent.parent / "experiments" / "sweeps" / "pointreach_demo.toml"
    s = sweep.load_sweep(example)
    assert len(s.points) == 4 and s.algos == ["ppo", "improved_ppo"] and s.seeds == 2
    assert sweep.point_name({"algo": "ppo", "learning_rate": 1e-3, "policy_hidden": [64, 64]}) == \
        "algo=ppo,learning_rate=0.001,policy_hidden=64-64"
    assert sweep.point_name({"env_name": "a b/c"}) == "env_name=a_b_c"


# ----------------------------------------------------------------------------- statistics
def test_iqm_by_hand():
    assert stats.iqm(np.arange(1, 9)) == 4.5  # the mean of 3, 4, 5, 6
    assert stats.iqm([5.0]) == 5.0
    assert stats.iqm([1, 2, 3, 4, 5, 100]) == pytest.approx(3.5)  # floor(6/4) = 1 cut each end
    from scipy.stats import trim_mean

    x = np.random.default_rng(3).normal(size=(13, 3))
    assert stats.iqm(x) == pytest.approx(trim_mean(x.reshape(-1), 0.25))


def test_bootstrap_intervals_by_hand():
    assert stats.iqm_ci(np.full(7, 0.3)) == (pytest.approx(0.3), pytest.approx(0.3), pytest.approx(0.3))
    # two runs 0 and 1: a replicate's IQM (the mean of 2 draws) is 0, 1/2 or 1 with chances 1/4, 1/2, 1/4
    m, lo, hi = stats.iqm_ci([0.0, 1.0], reps=4000)
    assert (m, lo, hi) == (0.5, 0.0, 1.0)
    # stratified: within each task every run scores the same, so every replicate is the sample itself
    scores = np.array([[0.0, 10.0]] * 4)  # [runs, tasks]
    assert stats.iqm_ci(scores) == (5.0, 5.0, 5.0)
    m, lo, hi = stats.iqm_ci(np.arange(20.0), reps=1000, seed=1)
    assert lo < m == stats.iqm(np.arange(20.0)) < hi
    assert stats.iqm_ci(np.arange(20.0), reps=500, seed=4) == stats.iqm_ci(np.arange(20.0), reps=500, seed=4)
    # curves: per point, with the same runs drawn for every point
    curves = np.stack([np.arange(5.0), np.arange(5.0) + 1, np.full(5, 2.0)])  # [runs 3, points 5]
    mid, lo, hi = stats.curve_iqm_ci(curves, reps=500)
    assert mid.shape == lo.shape == hi.shape == (5,)
    np.testing.assert_allclose(mid, [stats.iqm(curves[:, j]) for j in range(5)])
    assert np.all(lo <= mid) and np.all(mid <= hi)
    mid, lo, hi = stats.curve_iqm_ci(np.ones((4, 3)))
    np.testing.assert_array_equal(lo, hi)
    with pytest.raises(ValueError, match="finite"):
        stats.iqm([1.0, np.nan])


# ----------------------------------------------------------------------------- ray
# Two points of one compiled shape (1 and 2 iterations of the same chunk): the second compile,
# and every compile in the Ray workers, comes from the persistent compilation cache.
RAY_SWEEP = _edit(_edit(SWEEP, '["ppo", "improved_ppo"]', '["ppo"]'), "[256, 384]", "[128, 256]")
RAY_NAMES = ["algo=ppo,total_env_steps=128", "algo=ppo,total_env_steps=256"]
# What differs between two runs of one config: clocks, and what was compiled where.
TIMING_KEYS = {"wall_s", "perf/sps", "compile_s", "wall_s_total", "compiled_in_background", "background_compile_from_s",
               "train_s_this_session", "to_state_s", "to_first_chunk_s", "first_chunk_s", "later_chunk_median_s",
               "warp_prebuild"}


def _learning_results(point_dir) -> dict:
    """A point's run directory less its clocks: config, per-seed training log, evaluation, summary
    (the CSV compared as text, so NaN rows compare equal and floats to the digit)."""
    with open(point_dir / "metrics.csv", newline="") as f:
        metrics = [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in csv.DictReader(f)]
    summary = json.loads((point_dir / "summary.json").read_text())
    return {"config": (point_dir / "config.json").read_text(), "metrics": metrics,
            "eval": (point_dir / "eval.json").read_text(),
            "summary": json.dumps({k: v for k, v in summary.items() if k not in TIMING_KEYS}, sort_keys=True),
            "checkpoints": list_steps(point_dir / "checkpoints")}


@pytest.fixture
def local_ray(tmp_path):
    ray = pytest.importorskip("ray", reason="ray not installed (the [ray] extra)")
    # Ray's workers keep the directory ray.init ran in as their cwd, as a cluster's keep the one
    # `ray start` ran in: started from a folder of its own, so a task that wrote to a relative path
    # would write there and not where the driver reads.
    workers_cwd = tmp_path / "workers_cwd"
    workers_cwd.mkdir()
    cwd = os.getcwd()
    os.chdir(workers_cwd)
    try:
        # address="local": a fresh instance even where RAY_ADDRESS or a `ray start` cluster exists;
        # two CPUs so both points run at once, each in its own worker process (a fresh interpreter,
        # as on a cluster); no dashboard (nothing here reads it); a small object store (the tasks
        # pass a few dicts), so that a small /dev/shm does not matter.
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
                 object_store_memory=100 * 2**20)
    finally:
        os.chdir(cwd)
    try:
        yield ray
    finally:
        ray.shutdown()


def test_the_ray_backend_without_ray_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, installed or not
    path = tmp_path / "two.toml"
    path.write_text(RAY_SWEEP)
    with pytest.raises(ValueError, match=r'pip install "door_rl\[ray\]"'):
        sweep.run_sweep(path, tmp_path / "out", backend="ray")
    assert not (tmp_path / "out").exists()


def test_the_ray_backend_learns_what_the_local_one_does(local_ray, tmp_path, monkeypatch):
    path = tmp_path / "two.toml"
    path.write_text(RAY_SWEEP)
    local_rows = sweep.run_sweep(path, tmp_path / "local", log=lambda m: None)
    # A relative sweep folder: the tasks must write where the driver reads, whatever their cwd.
    monkeypatch.chdir(tmp_path)
    logs = []
    ray_rows = sweep.run_sweep(path, "ray", log=logs.append, backend="ray")
    assert any("2 task(s), each asking for 1 CPU" in m for m in logs)
    assert [r["point"] for r in ray_rows] == RAY_NAMES and {r["status"] for r in ray_rows} == {"finished"}
    assert [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in ray_rows] == \
        [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in local_rows]
    results = {}
    for name in RAY_NAMES:
        local, remote = (_learning_results(tmp_path / d / "points" / name) for d in ("local", "ray"))
        assert remote == local, name
        results[name] = local
    # each task ran its own point: 1 and 2 iterations, 2 seeds each
    assert [len(results[n]["metrics"]) for n in RAY_NAMES] == [2 + 2, 4 + 2]
    assert results[RAY_NAMES[0]]["eval"] != results[RAY_NAMES[1]]["eval"]


def test_every_sweep_file_in_experiments_loads():
    # The GPU sweeps are checked here, on the CPU, so a typo never costs a lent machine.
    from pathlib import Path

    files = sorted((Path(__file__).resolve().parent.parent / "experiments" / "sweeps").glob("*.toml"))
    assert len(files) >= 5
    for f in files:
        assert sweep.load_sweep(f).points, f


def test_an_algorithms_own_grid_multiplies_only_its_points(tmp_path):
    # One PPO control beside improved PPO's variants, not one control per variant.
    text = """
seeds = 2
[base]
env_name = "PointReach"
num_envs = 8
unroll_length = 4
total_env_steps = 64
[grid]
algo = ["ppo", "improved_ppo"]
[algo_fields.ppo]
dual_clip = 3.0
[algo_grid.improved_ppo]
correction = ["none", "weighted"]
relabel_strategy = ["future", "final"]
"""
    path = tmp_path / "s.toml"
    path.write_text(text)
    s = sweep.load_sweep(path)
    assert [p.name for p in s.points] == [
        "algo=ppo", "algo=improved_ppo,correction=none,relabel_strategy=future",
        "algo=improved_ppo,correction=none,relabel_strategy=final",
        "algo=improved_ppo,correction=weighted,relabel_strategy=future",
        "algo=improved_ppo,correction=weighted,relabel_strategy=final"]
    assert s.points[0].config.dual_clip == 3.0 and s.points[-1].config.correction == "weighted"
    assert s.grid["correction"] == ["none", "weighted"]
    for bad, message in [("[algo_grid.trpo]\nmax_kl = [0.01]\n", "not one of this sweep's algorithms"),
                         ("[algo_grid.ppo]\nalgo = [\"ppo\"]\n", "also a \\[grid\\] key"),
                         ("[algo_grid.ppo]\nlearning_rate = []\n", "non-empty list")]:
        path.write_text(text.replace("[algo_fields.ppo]\ndual_clip = 3.0\n", bad))
        with pytest.raises(ValueError, match=message):
            sweep.load_sweep(path)
