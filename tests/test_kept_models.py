"""Tools that load a kept model use the model's own configuration, and leave its folder as it is."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
KEPT_OPEN = ROOT / "trained" / "door_open_ppo"


class _Built(Exception):
    pass


def test_episode_stats_rolls_a_kept_policy_out_in_its_own_frame(monkeypatch):
    # trained/door_open_ppo runs in the mirror frame its config names; the tool used to build the
    # env from its command-line flags only, i.e. in the world frame.
    from door_rl import envs, training
    from door_rl.training import episode_stats

    built = {}

    def make(name, **fields):
        built.update(fields, name=name)
        raise _Built  # stop before anything compiles: the env's fields are what is under test

    monkeypatch.setattr(envs, "make", make)
    with pytest.raises(_Built):
        episode_stats.main([str(KEPT_OPEN), "--worlds", "2", "--no-expert"])
    name, fields = training.run_env_fields(KEPT_OPEN)
    assert fields["observe_as_right_hinged"] is True
    assert built["name"] == name == "DoorOpen" and built["observe_as_right_hinged"] is True
    assert {k: built[k] for k in fields} == fields
    # --env-set still wins over the run's own fields.
    with pytest.raises(_Built):
        episode_stats.main([str(KEPT_OPEN), "--worlds", "2", "--env-set", "observe_as_right_hinged=false"])
    assert built["observe_as_right_hinged"] is False


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_results_dir_of_a_kept_model_is_outside_it(tmp_path, monkeypatch):
    from door_rl import cli

    monkeypatch.chdir(tmp_path)
    kept = tmp_path / "kept_copy"
    shutil.copytree(KEPT_OPEN, kept)
    assert cli._results_dir(kept, None) == Path("runs") / "eval" / "kept_copy"
    assert cli._results_dir(kept, tmp_path / "x") == tmp_path / "x"
    # A training run (full checkpoints) keeps its results with it.
    run = tmp_path / "run"
    (run / "checkpoints" / "step_000000001").mkdir(parents=True)
    (run / "checkpoints" / "step_000000001" / "meta.json").write_text('{"iteration": 1}')
    assert cli._results_dir(run, None) == run
