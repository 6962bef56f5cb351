"""The `door-rl` command line."""

import json

from door_rl import cli


def test_scripted_command_writes_a_summary(tmp_path, capsys):
    out = tmp_path / "scripted"
    rc = cli.main(["scripted", "--episodes", "1", "--no-render", "--out", str(out)])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    ep = summary["episodes"][0]
    for key in ("final_door_angle_deg", "max_handle_angle_deg", "sim_time_s", "collision_contact_steps", "success"):
        assert key in ep
    assert summary["success_rate"] == 1.0
    assert "success 1/1" in capsys.readouterr().out


def test_scripted_command_rejects_bad_input(tmp_path, capsys):
    rc = cli.main(["scripted", "--handle-height", "2.0", "--no-render", "--out", str(tmp_path)])
    assert rc == 2
    assert "handle_height_m must be in [0.7, 1.3]" in capsys.readouterr().err


def test_building_the_command_line_loads_no_simulator():
    # MuJoCo picks its OpenGL backend on import; `door-rl scripted` chooses it first.
    import subprocess
    import sys

    code = "import sys; from door_rl import cli; cli.build_parser(); print('mujoco' in sys.modules, 'brax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["False", "False"]


def test_detect_commands_reject_bad_input(tmp_path, capsys):
    assert cli.main(["detect", "train", "--data", str(tmp_path), "--out", str(tmp_path / "run")]) == 2
    assert "not a dataset" in capsys.readouterr().err
    assert cli.main(["detect", "dataset", "--out", str(tmp_path / "d"), "--distance-cm", "1,50"]) == 2
    assert "DatasetConfig.distance_cm[0] must be in [5, 300]" in capsys.readouterr().err
