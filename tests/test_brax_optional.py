"""door_rl needs nothing from `brax.training`: in a fresh interpreter where importing
`brax.training` or any module under it raises ImportError, every door_rl module imports and
`door-rl train --env PointReach` trains a tiny run to its end. Only `brax.envs.base` (the Env,
State and Wrapper our environments derive from) is needed; Brax's trainers are used only to
compare against (tests/test_adapters.py, benchmarks/train_throughput.py). Should brax.training stop
importing (brax unmaintained, a jax it does not support), the core keeps working."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# The settings of tests/test_sweep.py's points (and tests/test_learners_cli.py's PPO), so that the
# persistent compilation cache (tests/conftest.py, inherited by the child) usually has the program.
TRAIN = ["train", "--env", "PointReach", "--num-envs", "16", "--unroll-length", "8", "--total-steps", "256",
         "--num-minibatches", "2", "--update-epochs", "2", "--policy-hidden", "16", "--value-hidden", "16",
         "--seeds", "2", "--chunk-iterations", "1", "--checkpoint-every", "1", "--eval-episodes", "8",
         "--tensorboard", "false", "--env-set", "episode_length=8"]

CHILD = textwrap.dedent("""
    import importlib, importlib.abc, json, pkgutil, sys

    attempts = []  # every import of brax.training the block refused, caught by its importer or not

    class Refuse(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "brax.training" or name.startswith("brax.training."):
                attempts.append(name)
                raise ImportError(f"{name} is blocked: door_rl's core must not need it")
            return None

    def blocked(name):
        try:
            importlib.import_module(name)
        except ImportError:
            return True
        return False

    sys.meta_path.insert(0, Refuse())
    probe = ["brax.training", "brax.training.agents.ppo.train"]
    assert all(blocked(m) for m in probe), "the block lets brax.training through"
    attempts.clear()

    import door_rl, door_rl.envs, door_rl.algos, door_rl.training, door_rl.deploy, door_rl.cli
    failed = {}
    for m in pkgutil.walk_packages(door_rl.__path__, "door_rl."):
        try:
            importlib.import_module(m.name)
        except Exception as err:  # an optional extra missing is no failure here; the block is
            failed[m.name] = repr(err)

    rc = door_rl.cli.main(ARGV + ["--out", sys.argv[1]])
    result = {"rc": rc, "attempts": list(attempts), "failed": failed,
              "brax_training_loaded": sorted(m for m in sys.modules if m.startswith("brax.training")),
              "brax_envs_base_loaded": "brax.envs.base" in sys.modules}
    result["still_blocked"] = all(blocked(m) for m in probe)  # after the copy: these attempts are the probe's
    print(json.dumps(result))
""").replace("ARGV", repr(TRAIN))


def test_the_core_imports_and_trains_without_brax_training(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-c", CHILD, str(out)], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["rc"] == 0, proc.stdout[-4000:]
    # nothing asked for brax.training (not even an import that fell back quietly), and it stayed out
    assert result["attempts"] == [] and result["brax_training_loaded"] == [] and result["still_blocked"]
    assert not [m for m, err in result["failed"].items() if "blocked" in err], result["failed"]
    assert result["brax_envs_base_loaded"]  # the envs' base classes still come from brax
    summary = json.loads((out / "summary.json").read_text())
    assert summary["finished"] and summary["env"] == "PointReach" and summary["iterations"] == 2
    assert summary["env_steps_per_seed"] == 256 and len(summary["eval_per_seed"]) == 2
