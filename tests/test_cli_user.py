"""`door-rl` as a user meets it (issue 49): resuming a finished run changes nothing, the wall
clock carries across a resume, Ctrl-C ends with a message and exit code 130, a mistyped option
gets two lines and a suggestion, step counts may be written 1e5, export names a folder it cannot
make before loading anything, a long run on a CPU is announced, `plot` takes a run folder,
`--verbose` keeps the libraries' output, and the evaluation's labels say what they measure.

One tiny PointReach run (stopped after two of its four chunks, then resumed) is shared by the
tests that need a run. Tests about output and exit codes run `door-rl` in a subprocess.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from door_rl import cli
from door_rl.cli import options
from door_rl.cli import train as train_cli

ROOT = Path(__file__).resolve().parent.parent
KEPT_REACH = ROOT / "trained" / "door_reach_ppo"
# 16 worlds x 8 steps = 128 env steps an iteration, one iteration a chunk, a checkpoint each;
# episodes of 16 steps, so that the curves have returns from the second iteration on.
TINY = ["--env", "PointReach", "--num-envs", "16", "--unroll-length", "8", "--num-minibatches", "2",
        "--update-epochs", "1", "--policy-hidden", "16,16", "--value-hidden", "16,16", "--seeds", "2",
        "--chunk-iterations", "1", "--checkpoint-every", "1", "--eval-episodes", "8", "--tensorboard", "false",
        "--env-set", "episode_length=16"]


def _env() -> dict:
    # Line-buffered output, so that a test can act on a line as soon as it is printed. Every
    # compile goes to the session's persistent cache (tests/conftest.py), however short: the
    # processes here compile the same small functions, and the later ones load them.
    return {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONUNBUFFERED": "1", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}


def _cli(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "door_rl.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=_env())


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


def _hashes(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _wall_column(run: Path) -> list[float]:
    with open(run / "metrics.csv", newline="") as f:
        return [float(r["wall_s"]) for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """(run folder, the largest wall_s of its first session, the first and second processes)."""
    run = tmp_path_factory.mktemp("user") / "run"
    # 512 written as 5.12e2: a step count in scientific notation is taken as the integer it is.
    first = _cli("train", *TINY, "--total-steps", "5.12e2", "--stop-after-chunks", "2", "--out", run)
    assert first.returncode == 0, first.stderr[-3000:]
    first_wall = max(_wall_column(run))
    second = _cli("train", "--resume", run)
    assert second.returncode == 0, second.stderr[-3000:]
    return run, first_wall, first, second


# ----------------------------------------------------------------------------- 1. a finished run
def test_resuming_a_finished_run_changes_nothing(finished_run):
    run, _, _, _ = finished_run
    before = _hashes(run)
    proc = _cli("train", "--resume", run)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"{run} is finished (4 iterations); nothing to do" in proc.stdout, proc.stdout
    assert _hashes(run) == before


# ----------------------------------------------------------------------------- 2. wall clock
def test_wall_clock_carries_across_a_resume(finished_run):
    run, first_wall, first, second = finished_run
    assert "stopped after 2 chunk(s)" in first.stdout and "resumed from" in second.stdout
    wall = _wall_column(run)
    assert wall == sorted(wall), wall  # never backwards, the second session's rows included
    with open(run / "metrics.csv", newline="") as f:
        resumed = [float(r["wall_s"]) for r in csv.DictReader(f) if int(r["iteration"]) > 2]
    assert resumed and min(resumed) >= first_wall
    assert json.loads((run / "summary.json").read_text())["wall_s_total"] >= first_wall


def test_the_wall_clock_of_older_runs_is_laid_end_to_end():
    from door_rl.training.loop import carried_wall_s

    assert carried_wall_s([]) == 0.0
    assert carried_wall_s([1.0, 1.0, 2.5, 2.5, float("nan")]) == 2.5  # carried on: the last value
    assert carried_wall_s([1.0, 3.0, 0.5, 2.0]) == 5.0  # an older run's second session restarted at 0


# ----------------------------------------------------------------------------- 3. Ctrl-C
def test_ctrl_c_during_train_ends_with_the_resume_hint_and_exit_code_130(tmp_path):
    run = tmp_path / "interrupted"
    proc = subprocess.Popen([sys.executable, "-m", "door_rl.cli", "train", *TINY, "--total-steps", "1.28e6",
                             "--out", str(run)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    seen = []
    try:
        for line in proc.stdout:  # 10,000 chunks: it is still training when the signal comes
            seen.append(line)
            if line.startswith("["):  # the first progress line
                proc.send_signal(signal.SIGINT)
                break
        rest, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    out = "".join(seen) + rest
    assert proc.returncode == 130, err[-3000:]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-3000:]
    assert "interrupted: saved at iteration" in out and f"door-rl train --resume {run}" in out, out[-3000:]


# ----------------------------------------------------------------------------- 4. argparse errors
def test_a_mistyped_option_gets_a_suggestion_not_the_usage():
    proc = _cli("train", "--num-env", "64")
    lines = _lines(proc.stderr)
    assert proc.returncode == 2 and len(lines) < 5, proc.stderr
    assert "did you mean --num-envs?" in lines[-1] and "unrecognized arguments: --num-env 64" in lines[-1]
    assert "run `door-rl train --help` for the options" in proc.stderr and "usage:" not in proc.stderr


def test_a_bad_choice_names_the_allowed_ones():
    proc = _cli("train", "--algo", "sac")
    lines = _lines(proc.stderr)
    assert proc.returncode == 2 and len(lines) < 5, proc.stderr
    assert "--algo" in lines[-1] and all(name in lines[-1] for name in ("'ppo'", "'trpo'", "'improved_ppo'"))
    assert "usage:" not in proc.stderr


def test_suggestions_come_from_the_subcommand_and_its_choices():
    parser = cli.build_parser()
    train_parser = options.innermost_parser(parser, parser.parse_known_args(["train"])[0])
    assert train_parser.prog == "door-rl train"
    assert options.closest_guess("unrecognized arguments: --lerning-rate 3", options.option_strings(train_parser)) \
        == "--learning-rate"
    assert options.closest_guess("unrecognized arguments: --bogus", options.option_strings(train_parser)) is None
    assert options.closest_guess("argument command: invalid choice: 'trian' (choose from 'train', 'eval')", []) \
        == "'train'"


# ----------------------------------------------------------------------------- 5. step counts
def test_step_counts_may_be_written_in_scientific_notation(capsys):
    assert [options.whole_number(t) for t in ("100000", "1e5", "2E6", "20_000_000")] == [10**5, 10**5, 2 * 10**6,
                                                                                        2 * 10**7]
    parser = cli.build_parser()
    args = parser.parse_args(["train", "--total-steps", "2e6", "--num-envs", "1e3", "--stop-after-chunks", "1e1"])
    assert (args.total_env_steps, args.num_envs, args.stop_after_chunks) == (2_000_000, 1000, 10)
    assert parser.parse_args(["train", "--policy-hidden", "6.4e1,64"]).policy_hidden == (64, 64)
    for bad in ("1.5", "1e-3", "inf", "many"):
        with pytest.raises(SystemExit) as exit_info:
            parser.parse_args(["train", "--total-steps", bad])
        assert exit_info.value.code == 2
        last = _lines(capsys.readouterr().err)[-1]
        assert f"argument --total-steps: expected a whole number (like 100000 or 1e5), got {bad!r}" in last, last


# ----------------------------------------------------------------------------- 6. export's folder
def test_export_names_a_folder_it_cannot_create_before_loading(tmp_path):
    (tmp_path / "afile").write_text("in the way")
    target = tmp_path / "afile" / "sub"
    proc = _cli("export", KEPT_REACH, "--out", target, "--no-onnx")
    lines = _lines(proc.stderr)
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-3000:]
    assert lines[0].startswith(f"door-rl: error: cannot create the folder {target}: "), lines[0]


def test_checking_a_folder_leaves_nothing_behind(tmp_path):
    train_cli.check_folder_creatable(tmp_path / "a" / "b" / "c")
    assert list(tmp_path.iterdir()) == []
    train_cli.check_folder_creatable(tmp_path)  # one that exists
    with pytest.raises(ValueError, match="cannot create the folder"):
        train_cli.check_folder_creatable("/proc/door_rl_test")


# ----------------------------------------------------------------------------- 7. a long CPU run
def test_a_long_run_on_a_cpu_is_announced_with_how_to_shrink_it():
    default = train_cli.cpu_size_warning("PointReach", 20_000_000, 1, 2048, "cpu")
    assert default is not None and "minutes" in default, default
    assert "--total-steps" in default and "--num-envs" in default and "20,000,000" in default
    door = train_cli.cpu_size_warning("DoorReach", 20_000_000, 4, 2048, "cpu")
    assert door is not None and "hours" in door, door
    assert train_cli.cpu_size_warning("PointReach", 20_000_000, 1, 2048, "gpu") is None
    assert train_cli.cpu_size_warning("PointReach", 51_200, 1, 64, "cpu") is None
    assert train_cli.cpu_size_warning("NoSuchTask", 10**9, 1, 64, "cpu") is None
    assert train_cli.cpu_run_seconds("DoorOpen", 757, 2) == pytest.approx(2.0)


def test_train_announces_the_size_before_building_anything(tmp_path, capsys, monkeypatch):
    import jax

    from door_rl.training import loop

    if jax.devices()[0].platform != "cpu":
        pytest.skip("the announcement is for a machine without an accelerator")

    class Built(Exception):
        pass

    def build(*args, **kwargs):  # where the env would be built and compiled
        raise Built

    monkeypatch.setattr(loop, "train", build)
    with pytest.raises(Built):
        cli.main(["train", "--env", "PointReach", "--out", str(tmp_path / "big")])
    err = capsys.readouterr().err
    assert "door-rl: warning: no GPU" in err and "--total-steps" in err, err
    assert not (tmp_path / "big").exists()


def test_a_tiny_run_is_not_announced(finished_run):
    _, _, first, _ = finished_run
    assert "no GPU" not in first.stderr, first.stderr[-3000:]


# ----------------------------------------------------------------------------- 8. plot a run
def test_plot_of_a_run_folder_draws_its_learning_curves(finished_run, capsys):
    from door_rl.training import plotting

    run, _, _, _ = finished_run
    steps, returns = plotting.curves(run, "train/episode_return")
    assert returns.shape == (2, 4) and (~np.isnan(returns)).sum() >= 4  # both seeds' curves, from their rows
    assert cli.main(["plot", str(run)]) == 0
    png = run / "plots" / "learning_curves.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"wrote {png}" in capsys.readouterr().out


# ----------------------------------------------------------------------------- 9. --verbose
def test_verbose_is_a_global_option():
    proc = _cli("--verbose", "--help")
    assert proc.returncode == 0 and "--verbose" in proc.stdout, proc.stderr
    parser = cli.build_parser()
    assert parser.parse_args(["--verbose", "scripted"]).verbose is True
    assert parser.parse_args(["scripted", "--verbose"]).verbose is True
    assert parser.parse_args(["detect", "dataset", "--out", "x", "--verbose"]).verbose is True
    assert parser.parse_args(["--verbose", "eval", "run"]).verbose is True  # not undone by the subcommand's default
    assert parser.parse_args(["scripted"]).verbose is False


# ----------------------------------------------------------------------------- 10. eval's labels
METRICS = {"eval/success_rate": 0.5, "eval/final_distance_mean_m": 0.0173, "eval/final_distance_std_m": 0.004,
           "eval/action_change_sq_mean": 0.25, "eval/joint_accel_sq_mean": 12.0}


def test_eval_labels_say_what_is_measured():
    from door_rl.training.loop import eval_line, seed_eval_line

    assert eval_line("DoorOpen", METRICS) == "success 0.500, final gripper-to-handle distance 1.73 ± 0.40 cm"
    assert "final point-to-target distance 1.73" in eval_line("PointReach", METRICS)
    point = seed_eval_line("PointReach", METRICS)
    assert "point accel² [m²/s⁴] 12.0" in point and "joint" not in point, point
    assert "joint accel² [rad²/s⁴] 12.0" in seed_eval_line("DoorReach", METRICS)


def test_the_finished_runs_lines_use_the_labels(finished_run):
    _, _, _, second = finished_run
    assert "final point-to-target distance" in second.stdout, second.stdout[-3000:]
