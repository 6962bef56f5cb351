"""The robot runner installs with numpy alone: in a fresh interpreter where importing jax,
jaxlib, flax, optax, brax, orbax or mujoco (mujoco.mjx with it) raises ImportError,
`door_rl.deploy` imports, loads an exported policy and runs a control step on a fake driver.
(tests/test_architecture.py reads the imports from the code; this runs them.)"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BLOCKED = ("jax", "jaxlib", "flax", "optax", "brax", "orbax", "mujoco")

CHILD = textwrap.dedent("""
    import importlib.abc, json, sys

    BLOCKED = {blocked!r}

    class Refuse(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if any(name == b or name.startswith(b + ".") for b in BLOCKED):
                raise ImportError(f"{{name}} is blocked: the runner must not need it")
            return None

    sys.meta_path.insert(0, Refuse())
    for b in BLOCKED:  # the finder really refuses
        try:
            __import__(b)
        except ImportError:
            pass
        else:
            raise SystemExit(f"{{b}} imported despite the block")

    import numpy as np
    import door_rl.deploy
    from door_rl.deploy import load_policy
    from door_rl.deploy.robot import RobotState
    from door_rl.deploy.runner import Runner
    from door_rl.deploy.safety import SafetyConfig

    class TinyArm:
        def __init__(self):
            self.t, self.q, self.sent, self.calls = 10.0, np.array([0.0, -0.35, -1.1, 0.0, -0.4, 1.5708]), [], []
        def read(self):
            self.calls.append("read")
            return RobotState(time_s=self.t, joint_pos_rad=self.q.copy(), joint_vel_rad_s=np.zeros(6),
                              gripper_opening=1.0, target_in_frame0_m=np.array([0.6, 0.0, 0.6]),
                              base_pose_in_door=(0.65, 0.6, -3.14))
        def send(self, cmd):
            self.calls.append("send")
            self.sent.append(cmd)
        def hold(self):
            self.calls.append("hold")
        def stop(self):
            self.calls.append("stop")

    arm = TinyArm()
    def sleep(dt):
        arm.t += dt
    policy = load_policy(sys.argv[1])
    result = Runner(policy, arm, SafetyConfig(), clock=lambda: arm.t, sleep=sleep).run_episode(max_steps=1)
    loaded = sorted(m for m in sys.modules if any(m == b or m.startswith(b + ".") for b in BLOCKED))
    print(json.dumps({{"end_reason": result.end_reason, "steps": result.steps, "sent": len(arm.sent),
                      "calls": arm.calls, "target": arm.sent[0].joint_target_rad.tolist(), "loaded": loaded}}))
""").format(blocked=BLOCKED)


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    from door_rl.training import export  # jax, in this (the parent) process only

    return export.export_policy(ROOT / "trained" / "door_reach_ppo", tmp_path_factory.mktemp("reach"), onnx=False)


def test_the_runner_imports_and_runs_a_step_without_jax_or_mujoco(policy_dir, tmp_path):
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    proc = subprocess.run([sys.executable, str(script), str(policy_dir)], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["loaded"] == []
    assert out["end_reason"] == "max_steps" and out["steps"] == 1 and out["sent"] == 1
    assert out["calls"] == ["read", "send", "hold"]
    assert len(out["target"]) == 6
