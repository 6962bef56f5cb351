"""What the commands print: only door-rl's own lines, progress while `eval` and `demo` work, a
video's lines once and after the results, and the records and docs that name where things are.

Two commands run in subprocesses, as a user runs them: `door-rl eval` of the kept DoorOpen policy on
two doors, and `door-rl run --video` of an exported DoorReach policy on the stand-in. The rest
calls the functions behind the output, with the slow parts (the mission, the rendering, a long
evaluation) stood in for.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tomllib
import types
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
KEPT_OPEN = ROOT / "trained" / "door_open_ppo"
KEPT_REACH = ROOT / "trained" / "door_reach_ppo"
DEMO_SWEEP = ROOT / "experiments" / "sweeps" / "pointreach_demo.toml"

# Lines MuJoCo Warp and Warp print by themselves: the banner ("Warp 1.20.1 initialized:", its
# devices and kernel cache), a line per kernel module loaded, and the native notice of a machine
# without the CUDA driver.
LIBRARY_MARKERS = ("Module ", "load on device", "Warp ", "CUDA", "Kernel cache", "initialized:", "Devices:")


def _door_rl(*args, timeout: int = 300) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "DOOR_RL_VERBOSE"}
    return subprocess.run([sys.executable, "-m", "door_rl.cli", *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


def _library_lines(proc: subprocess.CompletedProcess) -> list[str]:
    return [line for line in _lines(proc.stdout) + _lines(proc.stderr) if any(m in line for m in LIBRARY_MARKERS)]


# ----------------------------------------------------------------------------- door-rl eval
@pytest.fixture(scope="module")
def eval_run(tmp_path_factory):
    # Two doors, their episodes cut to 2 s (40 control steps): the compilation and the libraries'
    # output are those of a full evaluation, the stepping a sixth of its time.
    out = tmp_path_factory.mktemp("eval")
    return _door_rl("eval", KEPT_OPEN, "--episodes", "2", "--env-set", "episode_length=40", "--out", out), out


def test_a_default_eval_prints_no_line_of_the_libraries(eval_run):
    proc, out = eval_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert [p.name for p in out.glob("eval_2x_seed0*.json")]
    assert _library_lines(proc) == [], "\n".join(_library_lines(proc)[:10])


def test_eval_shows_its_progress_before_the_results(eval_run):
    proc, _ = eval_run
    lines = _lines(proc.stdout)
    starts = [i for i, line in enumerate(lines) if line.startswith("eval: 2 episodes x 1 seed(s)")]
    progress = [i for i, line in enumerate(lines) if line.startswith("eval [")]
    assert starts and progress, proc.stdout
    last = lines[progress[-1]]
    assert "seed 1/1" in last and "2/2 episodes over" in last and "#" * 24 in last, last
    header = next(i for i, line in enumerate(lines) if line.startswith("DoorOpen: 2 episodes"))
    assert starts[0] < progress[0] and progress[-1] < header


def _tick(step, ended=0, finished=False, horizon=100, episodes=8):
    from door_rl.training.evaluate import EvalTick

    return EvalTick(step, horizon, ended, episodes, finished)


def test_eval_progress_lines_are_spaced_in_time_and_bound_the_time_left():
    from door_rl.training.evaluate import EvalProgress

    now = [0.0]
    lines = []
    progress = EvalProgress(seeds=2, log=lines.append, every_s=5.0, clock=lambda: now[0])
    for t, tick in ((1.0, _tick(0)), (21.0, _tick(10)), (25.0, _tick(20)), (41.0, _tick(30, ended=2)),
                    (61.0, _tick(100, ended=8, finished=True)), (61.5, _tick(0)), (62.0, _tick(10))):
        now[0] = t
        progress(tick)
    assert lines[0] == "eval: 8 episodes x 2 seed(s), at most 100 steps each; compiling"
    # The first chunk's 10 steps include the compilation: no rate yet. From there 20 steps in 20 s,
    # and 70 + 100 steps left at most.
    assert lines[1].endswith("0m21s so far, at most -- left") and "step  10/100" in lines[1]
    assert "step  30/100, 2/8 episodes over" in lines[2] and lines[2].endswith("0m41s so far, at most 2m50s left")
    # 25 s: too soon after 21 s; the second seed's first steps too soon after the first seed's end.
    assert len(lines) == 4
    assert lines[3] == ("eval [############............] seed 1/2: step 100/100, 8/8 episodes over | "
                        "1m01s so far, at most 0m44s left")  # 100 steps at 40 s per 90 steps


def test_a_reported_evaluation_equals_the_one_call_evaluation():
    # The chunked steps (a tick after each) give what the single compiled loop gives.
    import jax

    from door_rl import envs
    from door_rl.training import evaluate

    env = envs.make("PointReach", episode_length=30)
    gain = 2.0

    def toward_target(params, obs_stats, obs):
        return params["gain"] * obs[:, 3:6]  # gripper_to_target, a policy that reaches

    run = evaluate.make_evaluator(env, toward_target, 16)
    params, key = {"gain": jax.numpy.float32(gain)}, jax.random.PRNGKey(3)
    alone = jax.device_get(run(params, {}, key))
    ticks = []
    with evaluate.reporting(ticks.append):
        reported = jax.device_get(run(params, {}, key))
    assert jax.device_get(run(params, {}, key))["success"].shape == (16,)  # outside the block: no ticks
    for k in alone:
        np.testing.assert_array_equal(reported[k], alone[k], err_msg=k)
    steps = [t.step for t in ticks]
    assert steps[0] == 0 and steps == sorted(steps) and len(ticks) > 2
    assert ticks[-1].finished and not any(t.finished for t in ticks[:-1]) and ticks[-1].ended == 16
    assert ticks[-1].step == int(np.max(alone["episode_length"]))


# ----------------------------------------------------------------------------- a video's lines
def _wrote(lines: list[str]) -> list[int]:
    return [i for i, line in enumerate(lines) if line.startswith("wrote ") or " wrote " in line]


def test_a_stand_in_runs_video_lines_come_once_after_its_table(tmp_path):
    from door_rl.training import export

    policy = export.export_policy(KEPT_REACH, tmp_path / "policy", onnx=False)
    proc = _door_rl("run", "--policy", policy, "--episodes", "2", "--video", "--out", tmp_path / "run")
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = _lines(proc.stdout)
    if any(line.startswith("rendering unavailable") for line in lines):
        pytest.skip(f"no OpenGL context here: {lines[0]}")
    table_end = max(i for i, line in enumerate(lines) if line.startswith(("episode ", "success ")))
    wrote = _wrote(lines)
    assert len(wrote) == 1 and wrote[0] > table_end, proc.stdout
    notice = [i for i, line in enumerate(lines) if "imageio" in line]
    assert len(notice) <= 1 and all(i > table_end for i in notice), proc.stdout
    assert "imageio" not in proc.stderr
    assert (tmp_path / "run" / Path(lines[wrote[0]].split()[1]).name).is_file()


def test_evals_video_lines_come_once_after_its_results(tmp_path, monkeypatch, capsys):
    # cmd_eval with the evaluation and the filming stood in for: the order of what it prints.
    from door_rl import training
    from door_rl.cli import app
    from door_rl.cli.train import cmd_eval
    from door_rl.training import video_eval

    record = json.loads((KEPT_OPEN / "eval_1000x_seed0.json").read_text())
    monkeypatch.setattr(training, "evaluate_run", lambda *a, **k: record)

    def films(run, out, **kwargs):
        warnings.warn("imageio / imageio-ffmpeg are not installed: videos are written as GIFs instead of MP4s")
        return [Path(out) / "episode_000.gif", Path(out) / "episode_001.gif"]

    monkeypatch.setattr(video_eval, "record_eval_videos", films)
    args = app.build_parser().parse_args(["eval", str(KEPT_OPEN), "--episodes", "2", "--out", str(tmp_path / "out"),
                                          "--video", str(tmp_path / "videos"), "--video-episodes", "2"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert cmd_eval(args) == 0
    lines = _lines(capsys.readouterr().out)
    results = max(i for i, line in enumerate(lines) if line.startswith(("success ", "failed:", "latch released")))
    wrote = _wrote(lines)
    assert [Path(lines[i].split()[1]).name for i in wrote] == ["episode_000.gif", "episode_001.gif"]
    assert min(wrote) > results, lines
    assert len([w for w in caught if "imageio" in str(w.message)]) == 1


# ----------------------------------------------------------------------------- door-rl demo
def test_the_demo_tells_each_phase_as_it_ends():
    from door_rl.mission import PhaseProgress

    now = [0.0]
    lines = []
    progress = PhaseProgress(lines.append, clock=lambda: now[0])
    for t, name in ((0.0, "align"), (1.5, "search"), (4.0, "measure"), (4.25, "park"), (4.5, "open (policy)")):
        now[0] = t
        progress.start(name)
    assert lines == ["demo: align done in 1.5 s", "demo: search done in 2.5 s", "demo: measure done in 0.2 s",
                     "demo: park done in 0.2 s"]
    now[0] = 9.0
    progress.end()
    progress.end()  # the mission over: said once
    assert lines[-1] == "demo: open (policy) done in 4.5 s" and len(lines) == 5


def _fake_policy(scale: float = 1.0, **training):
    rng = np.random.default_rng(0)
    return types.SimpleNamespace(
        spec={"training": {"run_dir": "trained/door_open_ppo", "checkpoint": "trained/door_open_ppo/checkpoints/step_1",
                           "iteration": 1, "seed_index": 0, "config_hash": "abc", **training}},
        kernels=(scale * rng.normal(size=(4, 3)),), biases=(np.zeros(3),), obs_mean=np.zeros(4), obs_std=np.ones(4),
        log_std=np.zeros(3))


def test_the_demos_summary_names_the_kept_policy_not_its_temporary_export():
    from door_rl.mission import demo_policy_record, policy_numbers_sha256

    tmp_export = "/tmp/door_rl_demo_x1y2/policy"
    record = demo_policy_record(_fake_policy(), tmp_export, source=Path("trained/door_open_ppo"))
    assert record["policy"] == "trained/door_open_ppo" and "door_rl_demo_" not in json.dumps(record)
    export = record["policy_export"]
    assert export["exported_for_the_demo"] is True and export["iteration"] == 1 and export["config_hash"] == "abc"
    assert re.fullmatch(r"[0-9a-f]{64}", export["numbers_sha256"])
    # The digest follows the numbers, not the folder or the time of the export.
    assert policy_numbers_sha256(_fake_policy()) == export["numbers_sha256"]
    assert policy_numbers_sha256(_fake_policy(scale=2.0)) != export["numbers_sha256"]
    kept = demo_policy_record(_fake_policy(), "exported/door_open", source=None)  # an export the user keeps
    assert kept["policy"] == "exported/door_open" and kept["policy_export"]["exported_for_the_demo"] is False


def test_the_demo_command_passes_the_kept_folder_and_removes_its_export(tmp_path, monkeypatch, capsys):
    from door_rl import mission
    from door_rl.cli import robot
    from door_rl.sim import video
    from door_rl.training import export

    def exports(run_dir, out_dir, onnx=True):
        Path(out_dir).mkdir(parents=True)
        (Path(out_dir) / "policy.json").write_text("{}")
        return Path(out_dir)

    seen = {}

    def demo(out, policy, **kwargs):
        seen.update(kwargs, policy=Path(policy), existed=(Path(policy) / "policy.json").is_file())

    monkeypatch.setattr(robot, "choose_gl_backend", lambda: None)
    monkeypatch.setattr(video, "gl_unavailable_reason", lambda: None)
    monkeypatch.setattr(export, "export_policy", exports)
    monkeypatch.setattr(mission, "demo", demo)
    args = argparse.Namespace(policy="trained/door_open_ppo", out=str(tmp_path / "demo"), detector="d", door=0, seed=0,
                              perturbations="on", open_with="policy", every=2, approach_from=None)
    assert robot.cmd_demo(args) == 0
    assert seen["policy_source"] == Path("trained/door_open_ppo") and seen["existed"]
    assert not seen["policy"].exists()  # the temporary export is gone with the demo
    assert "demo: exporting the policy of trained/door_open_ppo" in capsys.readouterr().out


# ----------------------------------------------------------------------------- logs and the demo sweep
def test_the_readme_shows_the_tensorboard_logs_where_runs_write_them(tmp_path):
    from door_rl.training.run_log import RunLog

    log = RunLog(tmp_path / "point_reach", num_seeds=2)
    log.close()
    assert sorted(p.name for p in (tmp_path / "point_reach" / "tb").iterdir()) == ["seed_0", "seed_1"]
    readme = (ROOT / "README.md").read_text()
    assert "runs/point_reach/tb/seed_*" in readme and "tensorboard --logdir runs/point_reach/tb" in readme
    assert "pip install tensorboard" in readme and "door-rl plot runs/point_reach" in readme


def test_the_demo_sweep_trains_long_enough_to_learn_and_names_one_folder():
    from door_rl.training import sweep

    plan = sweep.load_sweep(DEMO_SWEEP)
    assert len(plan.points) == 4 and plan.seeds == 2
    for point in plan.points:
        steps = point.config.num_iterations * point.config.batch_size  # per seed
        assert steps >= 40_000, (point.name, steps)
        assert point.config.env_name == "PointReach"
    folder = f"runs/sweeps/{tomllib.loads(DEMO_SWEEP.read_text())['name']}"  # door-rl sweep's default
    comment = DEMO_SWEEP.read_text().split("\nname =")[0]
    assert f"door-rl plot {folder}" in comment and "--out" not in comment
    for doc in ("README.md", "docs/usage.md"):
        text = (ROOT / doc).read_text()
        assert "pointreach_demo.toml" in text and folder in text, doc
        assert not re.search(r"runs/pointreach_demo\b", text), doc


def test_the_progress_helpers_format_time_as_the_sweeps_do():
    from door_rl.training.evaluate import eval_progress_line

    line = eval_progress_line(0, 1, _tick(50, ended=3), elapsed_s=75.0, left_s=math.nan)
    assert line == "eval [############............] seed 1/1: step  50/100, 3/8 episodes over | 1m15s so far, at most -- left"
