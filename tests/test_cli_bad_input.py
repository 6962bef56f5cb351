"""Bad input to every `door-rl` subcommand: one line on stderr naming the file, field or option
and what is allowed, exit code 2, no traceback, and nothing created by a rejected command.

The cases run in this process (`cli.main`), before any environment is built or compiled; the
one case whose damage only orbax notices runs in a subprocess, because the stray messages it
used to print came from background threads at interpreter exit.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from door_rl import cli
from door_rl.io import checkpoint

ROOT = Path(__file__).resolve().parent.parent
KEPT_REACH = ROOT / "trained" / "door_reach_ppo"
KEPT_DETECTOR = ROOT / "trained" / "handle_detector"
SMALL_TRAIN = ["--env", "PointReach", "--num-envs", "32", "--unroll-length", "8", "--num-minibatches", "4",
               "--total-steps", "2048", "--tensorboard", "false"]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict:
    """Broken inputs, written once: {placeholder: path}."""
    root = tmp_path_factory.mktemp("bad_input")
    (root / "invalid.json").write_text('{"ppo": {"gamma": 0.9,}')
    (root / "list.json").write_text("[1, 2]")
    (root / "unknown_run_field.json").write_text(json.dumps({"ppo": {"env_name": "PointReach"},
                                                             "run": {"seeds": 1, "bogus_field": 3}}))
    (root / "unknown_ppo_field.json").write_text(json.dumps({"ppo": {"env_name": "PointReach", "gama": 0.9}}))
    (root / "run_not_object.json").write_text(json.dumps({"ppo": {"env_name": "PointReach"}, "run": 5}))
    (root / "binary.json").write_bytes(b"\xff\xfe\x00garbage")
    (root / "a_file").write_text("in the way")
    (root / "empty_dir").mkdir()
    # A run whose config.json is corrupt.
    shutil.copytree(KEPT_REACH, root / "corrupt_config")
    (root / "corrupt_config" / "config.json").write_text('{"format_version": 1, "algo": "ppo", "ppo": {')
    # A run whose config.json lacks its sections.
    shutil.copytree(KEPT_REACH, root / "sectionless")
    (root / "sectionless" / "config.json").write_text(json.dumps({"format_version": 1, "algo": "ppo"}))
    # A run whose checkpoint fails its manifest (a truncated file).
    shutil.copytree(KEPT_REACH, root / "truncated_checkpoint")
    step = next((root / "truncated_checkpoint" / "checkpoints").glob("step_*"))
    victim = max((p for p in (step / "state").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    victim.write_bytes(victim.read_bytes()[:10])
    # A detector folder without a config.
    (root / "no_config_detector").mkdir()
    return {"{tmp}": root, **{"{" + p.name + "}": p for p in root.iterdir()}}


# (argv with placeholders, text the one stderr line must contain). `{new}` is a path that does not
# exist before the command and must not exist after it.
CASES = [
    # scripted
    (["scripted", "--handle-height", "2.0", "--no-render", "--out", "{new}"], "handle_height_m must be in [0.7, 1.3]"),
    (["scripted", "--distance", "5", "--no-render", "--out", "{new}"], "platform_distance_m must be in"),
    (["scripted", "--no-render", "--out", "{a_file}"], "a_file"),
    # train: the config file
    (["train", "--config", "{tmp}/missing.json", "--out", "{new}"], "missing.json: no such file"),
    (["train", "--config", "{invalid.json}", "--out", "{new}"], "invalid.json: invalid JSON at line 1"),
    (["train", "--config", "{binary.json}", "--out", "{new}"], "binary.json: not a text file"),
    (["train", "--config", "{list.json}", "--out", "{new}"], "list.json: expected a JSON object"),
    (["train", "--config", "{unknown_run_field.json}", "--out", "{new}"], "unknown RunConfig field(s) ['bogus_field']"),
    (["train", "--config", "{unknown_ppo_field.json}", "--out", "{new}"], "unknown PPOConfig field(s) ['gama']"),
    (["train", "--config", "{run_not_object.json}", "--out", "{new}"], "'run' must be an object of fields"),
    # train: fields and options
    (["train", *SMALL_TRAIN, "--gamma", "2", "--out", "{new}"], "PPOConfig.gamma must be in [0, 1]"),
    (["train", *SMALL_TRAIN, "--devices", "99", "--out", "{new}"], "devices must be 'all' or a number in [1,"),
    (["train", *SMALL_TRAIN, "--devices", "two", "--out", "{new}"], "devices must be 'all' or a number in [1,"),
    (["train", *SMALL_TRAIN, "--seeds", "0", "--out", "{new}"], "RunConfig.seeds must be an integer in [1, 4096]"),
    (["train", *SMALL_TRAIN, "--num-minibatches", "3", "--out", "{new}"], "PPOConfig.num_minibatches (3) must divide"),
    (["train", *SMALL_TRAIN, "--env", "NoSuchTask", "--out", "{new}"], "PPOConfig.env_name must be one of"),
    (["train", *SMALL_TRAIN, "--env-set", "no_such_field=1", "--out", "{new}"], "no_such_field"),
    (["train", *SMALL_TRAIN, "--env-set", "episode_length", "--out", "{new}"], "--env-set expects name=value"),
    (["train", *SMALL_TRAIN, "--env-set", "=100", "--out", "{new}"], "--env-set expects name=value, got '=100'"),
    (["train", *SMALL_TRAIN, "--reward-set", "no_such_weight=1", "--out", "{new}"],
     "'no_such_weight' is not a RewardScales field"),
    (["train", *SMALL_TRAIN, "--reward-set", "action_rate=fast", "--out", "{new}"],
     "reward_overrides.action_rate must be a finite number"),
    (["train", *SMALL_TRAIN, "--randomization-set", "grasp_friction=[0.01,2]", "--out", "{new}"],
     r"Randomization.grasp_friction must lie within [0.1, 3], got [0.01, 2]"),
    (["train", *SMALL_TRAIN, "--randomization-set", "no_such_range=[1,2]", "--out", "{new}"],
     "'no_such_range' is not a Randomization field"),
    (["train", *SMALL_TRAIN, "--out", "{corrupt_config}"], "already holds a run; pass --resume"),
    (["train", "--algo", "trpo", "--config", "{unknown_run_field.json}", "--out", "{new}"],
     "--algo trpo disagrees with the --config file's algo 'ppo'"),
    (["train", "--algo", "trpo", *SMALL_TRAIN[:2], "--max-kl", "5", "--out", "{new}"], "TRPOConfig.max_kl must be in"),
    (["train", *SMALL_TRAIN], "--out is required"),
    (["train", *SMALL_TRAIN, "--out", "{a_file}"], "exists and is not a directory"),
    (["train", "--resume", "{tmp}/nowhere"], "not a run directory (no config.json)"),
    (["train", "--resume", "{corrupt_config}"], "corrupt_config/config.json: invalid JSON"),
    (["train", "--resume", "{sectionless}"], "sectionless/config.json: no 'ppo' section"),
    (["train", "--resume", "{corrupt_config}", "--out", "{new}"], "--resume continues a run with its own config.json"),
    # eval
    (["eval", "{tmp}/nowhere"], "not a run directory (no config.json)"),
    (["eval", "{corrupt_config}"], "corrupt_config/config.json: invalid JSON"),
    (["eval", "{empty_dir}"], "not a run directory"),
    (["eval", "{truncated_checkpoint}", "--episodes", "2", "--out", "{new}"], "no usable checkpoint"),
    (["eval", str(KEPT_REACH), "--env-set", "no_such_field=1", "--out", "{new}"], "no_such_field"),
    (["eval", str(KEPT_REACH), "--randomization-set", "door_damping=[6,80]", "--out", "{new}"],
     r"Randomization.door_damping must lie within [0, 50], got [6, 80]"),
    (["eval", str(KEPT_REACH), "--randomization-set", "no_such_range=[1,2]", "--out", "{new}"],
     "'no_such_range' is not a Randomization field"),
    (["eval", str(KEPT_REACH), "--env-set", "episode_length:5", "--out", "{new}"],
     "--env-set expects name=value, got 'episode_length:5'"),
    # detect
    (["detect", "predict", "{tmp}/no_detector", str(KEPT_DETECTOR / "samples" / "seed1_0000_lever.png")],
     "no_detector: no such detector run directory"),
    (["detect", "predict", "{no_config_detector}", "{tmp}/x.png"], "no_config_detector/config.json: no such file"),
    (["detect", "predict", str(KEPT_DETECTOR), "{tmp}/missing.png"], "missing.png: no such image file"),
    (["detect", "predict", str(KEPT_DETECTOR), "{a_file}"], "a_file: not a readable image"),
    (["detect", "predict", str(KEPT_DETECTOR), "{a_file}", "--score-threshold", "2"], "score_threshold must be in [0, 1]"),
    (["detect", "eval", "{tmp}/no_detector", "--data", "{empty_dir}"], "empty_dir"),
    (["detect", "eval", str(KEPT_DETECTOR), "--data", "{tmp}/no_data"], "no_data"),
    (["detect", "train", "--data", "{empty_dir}", "--out", "{new}"], "not a dataset"),
    (["detect", "dataset", "--out", "{new}", "--distance-cm", "1,50"], "DatasetConfig.distance_cm[0] must be in [5, 300]"),
    (["detect", "protocol", "--resolution", "12", "--out", "{new}"], "12"),
    (["detect", "protocol", "--detector", "{tmp}/no_detector", "--out", "{new}"], "no_detector"),
]


def _fill(argv, files, new):
    out = []
    for a in argv:
        if a == "{new}":
            out.append(str(new))
            continue
        for key, path in files.items():
            a = a.replace(key, str(path))
        out.append(a)
    return out


def test_there_are_cases_for_every_subcommand():
    commands = {tuple(a for a in argv[:2] if not a.startswith("-") and "{" not in a) for argv, _ in CASES}
    firsts = {c[0] for c in commands}
    assert firsts == {"scripted", "train", "eval", "detect"}
    assert {c[1] for c in commands if c[0] == "detect"} == {"predict", "eval", "train", "dataset", "protocol"}
    assert len(CASES) >= 30


@pytest.mark.parametrize("argv, message", CASES, ids=[f"{i:02d}-{' '.join(a[:2])}" for i, (a, _) in enumerate(CASES)])
def test_bad_input_is_one_clear_line(argv, message, files, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # anything written to a default place would land here
    new = tmp_path / "created_by_a_rejected_command"
    rc = cli.main(_fill(argv, files, new))
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2, err
    assert "Traceback" not in err, err
    assert len(lines) == 1 and lines[0].startswith("door-rl: error:"), err
    assert message in lines[0], err
    assert not new.exists(), f"{new} was created by a rejected command"
    assert not (tmp_path / "runs").exists()


def test_options_argparse_rejects_exit_2_naming_the_option(capsys):
    for argv, option in ((["scripted", "--episodes", "0"], "--episodes"),
                         (["scripted", "--hinge-side", "middle"], "--hinge-side"),
                         (["train", "--tensorboard", "maybe"], "--tensorboard"),
                         (["train", "--algo", "sac"], "--algo"),
                         (["eval", "x", "--episodes", "0"], "--episodes"),
                         (["detect", "protocol", "--per-distance", "0"], "--per-distance"),
                         (["demo", "--approach-from", "9"], "--approach-from")):
        with pytest.raises(SystemExit) as exit_info:
            cli.main(argv)
        assert exit_info.value.code == 2
        err = capsys.readouterr().err
        assert option in err.splitlines()[-1] and "Traceback" not in err, err


def test_an_abbreviated_option_is_refused_not_guessed(capsys):
    # `--num-env 64` used to be taken for `--num-envs`; with `--total-steps` left out a user then
    # waited for a 20 M-step run. Every parser, the nested `detect` ones too, refuses prefixes.
    for argv, prefix in ((["train", "--num-env", "64"], "--num-env"),
                         (["eval", "trained/door_reach_ppo", "--episode", "2"], "--episode"),
                         (["detect", "dataset", "--out", "x", "--image", "5"], "--image")):
        with pytest.raises(SystemExit) as exit_info:
            cli.main(argv)
        assert exit_info.value.code == 2
        last = capsys.readouterr().err.splitlines()[-1]
        assert "unrecognized arguments" in last and prefix in last, last


def test_a_checkpoint_orbax_cannot_read_is_named_without_stray_tracebacks(tmp_path):
    # Damage the manifest does not see (the manifest rewritten to match): orbax itself fails. It
    # used to leave tensorstore reads in flight that printed "Event loop is closed" tracebacks.
    run = tmp_path / "run"
    shutil.copytree(KEPT_REACH, run)
    step = next((run / "checkpoints").glob("step_*"))
    for p in (step / "state").rglob("*"):
        if p.is_file() and p.name not in ("_CHECKPOINT_METADATA", "commit_success.txt"):
            p.write_bytes(b"garbage" * 3)
    (step / "MANIFEST.json").write_text(json.dumps({"files": checkpoint._manifest(step)}))
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-m", "door_rl.cli", "eval", str(run), "--episodes", "2",
                           "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr and "Event loop is closed" not in proc.stderr, proc.stderr[-3000:]
    lines = [line for line in proc.stderr.splitlines() if line.startswith("door-rl:")]
    assert lines == [lines[-1]] and "could not be read by orbax" in lines[-1] and "tensorstore_spec" not in lines[-1]
    assert not (tmp_path / "out").exists()
    assert "error" not in proc.stdout


def test_name_value_items_are_parsed_in_one_place():
    # door-rl train / eval and python -m door_rl.training.episode_stats share validation.parse_assignments.
    from door_rl.validation import parse_assignments

    got = parse_assignments(["episode_length=100", " observe_as_right_hinged = true", "name=lever",
                             "sizes=[1, 2]", "x=1", "x=2", "empty="])
    assert got == {"episode_length": 100, "observe_as_right_hinged": True, "name": "lever", "sizes": [1, 2], "x": 2,
                   "empty": ""}
    assert parse_assignments(None) == {} and parse_assignments([]) == {}
    for bad in ("episode_length", "=3", " =3"):
        with pytest.raises(ValueError, match=f"--option expects name=value, got {bad!r}"):
            parse_assignments([bad], option="--option")


def test_episode_stats_names_a_bad_env_set_item(capsys):
    from door_rl.training import episode_stats

    with pytest.raises(SystemExit) as exit_info:
        episode_stats.main(["--expert-only", "--env-set", "episode_length"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--env-set expects name=value, got 'episode_length'" in err.splitlines()[-1], err


@pytest.mark.parametrize("raised, named, preallocation", [
    ("UNKNOWN: FFI callback error: RuntimeError: Failed to allocate 528482304 bytes on device 'cuda:0' "
     "[executable_name='jit_rollout']", "Failed to allocate 528482304 bytes on device 'cuda:0'", True),
    ("RESOURCE_EXHAUSTED: Out of memory while trying to allocate 9.2GiB.", "Out of memory while trying", False),
])
def test_running_out_of_device_memory_is_one_line_naming_what_to_change(raised, named, preallocation, capsys,
                                                                          monkeypatch):
    """A batch too large for the card fails inside a jitted call (MuJoCo Warp's allocation is
    outside JAX's pool): the user reads the cause and the two ways out, not XLA's traceback."""
    import jax

    def out_of_memory(args):
        raise jax.errors.JaxRuntimeError(raised)

    monkeypatch.setattr(cli.train, "cmd_train", out_of_memory)
    rc = cli.main(["train", "--env", "DoorOpen", "--num-envs", "131072"])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2 and len(lines) == 1, err
    assert lines[0].startswith("door-rl: error: out of device memory") and named in lines[0], err
    assert "--num-envs, 131072 now" in lines[0], err
    # Preallocation matters only to MuJoCo Warp's allocations; JAX's own pool running out needs a smaller batch.
    assert ("XLA_PYTHON_CLIENT_PREALLOCATE=false" in lines[0]) == preallocation, err


def test_other_runtime_errors_keep_their_traceback(monkeypatch):
    import jax

    def broken(args):
        raise jax.errors.JaxRuntimeError("INTERNAL: something else")

    monkeypatch.setattr(cli.train, "cmd_train", broken)
    with pytest.raises(jax.errors.JaxRuntimeError, match="something else"):
        cli.main(["train", "--env", "DoorOpen"])
