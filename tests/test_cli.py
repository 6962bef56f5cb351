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


HELP_WITHOUT_JAX = """
import sys

class Refuse:  # jax, the learners' libraries and the simulator cannot be imported at all
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("jax", "jaxlib", "flax", "optax", "orbax", "mujoco", "brax", "warp", "mujoco_warp"):
            raise ImportError("refused in this test: " + name)

sys.meta_path.insert(0, Refuse())
from door_rl import cli

for argv in ([], ["scripted"], ["train"], ["eval"], ["detect"], ["detect", "dataset"], ["detect", "train"],
             ["detect", "eval"], ["detect", "predict"], ["detect", "protocol"]):
    try:
        cli.main(argv + ["--help"])
    except SystemExit as exit_:
        assert exit_.code == 0, (argv, exit_.code)
print("ok", sorted(m for m in sys.modules if m.split(".")[0] in ("jax", "flax", "optax", "mujoco", "brax")))
"""


def test_help_of_every_command_imports_no_jax_and_no_simulator():
    # `door-rl --help` and `door-rl CMD --help` build every option from the config dataclasses,
    # which import no jax; MuJoCo also picks its OpenGL backend on import (`scripted` chooses it).
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", HELP_WITHOUT_JAX], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] == "ok []"
    assert "--learning-rate" in out.stdout and "--eval-episodes" in out.stdout and "--distance-cm" in out.stdout


def test_detect_commands_reject_bad_input(tmp_path, capsys):
    assert cli.main(["detect", "train", "--data", str(tmp_path), "--out", str(tmp_path / "run")]) == 2
    assert "not a dataset" in capsys.readouterr().err
    assert cli.main(["detect", "dataset", "--out", str(tmp_path / "d"), "--distance-cm", "1,50"]) == 2
    assert "DatasetConfig.distance_cm[0] must be in [5, 300]" in capsys.readouterr().err
