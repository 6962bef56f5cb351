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
