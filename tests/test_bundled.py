"""Kept models found wherever the user stands (door_rl/io/bundled.py): a `trained/...` path that
commands take or default to resolves outside the repository root, in the installed package or
the source tree, and a folder of the user's own by that name still wins."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from door_rl import cli
from door_rl.io import bundled

ROOT = Path(__file__).resolve().parents[1]


def test_the_defaults_resolve_from_another_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name in bundled.BUNDLED:
        found = bundled.resolve(f"trained/{name}")
        assert found.is_absolute() and (found / "config.json").is_file(), name
    # The demo's defaults, as the command line resolves them before any work.
    args = argparse.Namespace(policy="trained/door_open_ppo", detector="trained/handle_detector", run=None)
    cli.find_kept_models(args)
    assert (Path(args.policy) / "config.json").is_file() and (Path(args.detector) / "config.json").is_file()
    # Anything else is left as given, for its command to report.
    assert bundled.resolve("trained/no_such_model") == Path("trained/no_such_model")
    assert bundled.resolve("elsewhere/door_open_ppo") == Path("elsewhere/door_open_ppo")


def test_a_users_own_trained_folder_wins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "trained" / "door_open_ppo").mkdir(parents=True)
    assert bundled.resolve("trained/door_open_ppo") == Path("trained/door_open_ppo")


def test_every_bundled_model_is_shipped_in_the_wheel():
    import tomllib

    shipped = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["hatch"]["build"]["targets"]["wheel"]
    include = shipped["force-include"]
    assert {f"trained/{n}": f"door_rl/trained/{n}" for n in bundled.BUNDLED}.items() <= include.items()


def test_a_command_on_a_kept_model_runs_from_another_folder(tmp_path):
    # `door-rl export trained/door_reach_ppo` from a folder that has no trained/ of its own.
    out = tmp_path / "exported"
    proc = subprocess.run([sys.executable, "-m", "door_rl.cli", "export", "trained/door_reach_ppo", "--no-onnx",
                           "--out", str(out)], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads((out / "policy.json").read_text())["env"]["name"] == "DoorReach"
