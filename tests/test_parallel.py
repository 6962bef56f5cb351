"""Data parallelism on 4 virtual CPU devices: the same run on 4 devices and on 1 (same total
batch, same seed) gives the same metrics to float rounding, and a 4-device checkpoint continues
on 1 device. Runs in a subprocess, since the device count is fixed when jax starts. Both
4-device checks share one subprocess: python, jax, door_rl and MuJoCo Warp start once instead
of twice, and what both need is loaded once; on this workplace's 2-core CPU, 2026-12-25, the two
took 75 s in one process against 103 s in two."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import json, sys, math
    import jax, numpy as np
    assert len(jax.devices()) == 4, jax.devices()
    from door_rl import training
    from door_rl.io import checkpoint
    from door_rl.algos.config import PPOConfig
    from door_rl.training.config import RunConfig
    from door_rl.training.run_log import read_csv

    out = OUT
    config = PPOConfig(env_name="PointReach", num_envs=32, unroll_length=8, num_minibatches=4, update_epochs=2,
                       total_env_steps=32 * 8 * 6, learning_rate=1e-3, policy_hidden=(32, 32), value_hidden=(32, 32))
    run = RunConfig(seeds=2, chunk_iterations=2, checkpoint_every=1, eval_episodes=16, tensorboard=False)
    quiet = lambda msg: None
    four = training.Trainer(config, run, devices=4)
    assert len(four.devices) == 4
    training.run(config, run, out + "/four", log=quiet, trainer=four, stop_after_chunks=2)
    # A copy of the interrupted run resumes on the same four devices (the same compiled chunk).
    import shutil
    shutil.copytree(out + "/four", out + "/four_again")
    training.run(config, run, out + "/four_again", resume=True, log=quiet, trainer=four)
    one = training.Trainer(config, run, devices=1)
    training.run(config, run, out + "/one", log=quiet, trainer=one)
    # The 4-device run's checkpoint continues on one device (the same compiled functions).
    training.run(config, run, out + "/four", resume=True, log=quiet, trainer=one)
    rows = {name: [r for r in read_csv(out + "/" + name + "/metrics.csv")] for name in ("four", "one", "four_again")}
    keys = sorted(k for k in rows["one"][0] if k not in ("wall_s", "perf/sps"))
    diffs = []
    assert len(rows["four_again"]) == len(rows["one"])
    for a, b in [*zip(rows["four"], rows["one"]), *zip(rows["four_again"], rows["one"])]:
        for k in keys:
            x, y = a[k], b[k]
            if not (math.isnan(x) and math.isnan(y)):
                diffs.append((abs(x - y) / max(1e-3, abs(y)), k, x, y))
    b, _, _ = checkpoint.restore_latest(out + "/one/checkpoints")
    param_diff = 0.0
    for name in ("four", "four_again"):
        a, _, _ = checkpoint.restore_latest(out + "/" + name + "/checkpoints")
        param_diff = max(param_diff, *(float(np.max(np.abs(a[k] - b[k]))) for k in a if k.startswith("params.")))
    # TRPO on the same path: its Fisher-vector products, line search and value fit averaged over
    # the axis give the one-device step.
    from door_rl.algos.config import TRPOConfig

    trpo = TRPOConfig(env_name="PointReach", num_envs=32, unroll_length=8, total_env_steps=32 * 8 * 2,
                      policy_hidden=(32, 32), value_hidden=(32, 32), value_minibatches=4, value_epochs=2,
                      fvp_subsample=0.5)
    trpo_run = RunConfig(seeds=1, chunk_iterations=2, checkpoint_every=1, eval_episodes=8, tensorboard=False)
    for name, n in (("trpo4", 4), ("trpo1", 1)):
        training.run(trpo, trpo_run, out + "/" + name, log=quiet, trainer=training.Trainer(trpo, trpo_run, devices=n))
    a, _, _ = checkpoint.restore_latest(out + "/trpo4/checkpoints")
    b, _, _ = checkpoint.restore_latest(out + "/trpo1/checkpoints")
    trpo_diff = max(float(np.max(np.abs(a[k] - b[k]))) for k in a if k.startswith("params."))
    RESULT.update({"rows": [len(rows["four"]), len(rows["one"])], "worst": max(diffs)[:2] if diffs else None,
                   "worst_rel": max(diffs)[0] if diffs else 0.0, "param_diff": param_diff, "trpo_diff": trpo_diff})
""")


def test_four_devices_equal_one_device_and_checkpoints_move_between_them(four_devices):
    proc, results = four_devices
    assert "equal" in results, proc.stderr[-4000:]
    result = results["equal"]
    assert result["rows"][0] == result["rows"][1] > 0
    assert result["worst_rel"] < 1e-3, result
    assert result["param_diff"] < 1e-4, result
    assert result["trpo_diff"] < 1e-4, result


def test_batch_shared_warp_buffers_are_replicated_and_worlds_split():
    # MuJoCo Warp's contact pool (contacts_per_world x max_worlds slots) and its counters have no
    # worlds axis; splitting them as if they had one failed on a real GPU run.
    import jax
    from jax.sharding import PartitionSpec as P

    from door_rl import training
    from door_rl.training import parallel
    from door_rl.algos import ppo
    from door_rl.algos.config import PPOConfig

    config = PPOConfig(env_name="DoorReach", num_envs=8, unroll_length=4, num_minibatches=2, total_env_steps=64)
    learner = training.make_learner(config)
    ts = jax.eval_shape(jax.vmap(learner.init), jax.random.PRNGKey(0)[None])
    specs = parallel.state_specs(ts)
    leaves = jax.tree_util.tree_leaves_with_path(ts.env_state)
    spec_leaves = jax.tree_util.tree_leaves(specs.env_state, is_leaf=lambda x: isinstance(x, P))
    split = {jax.tree_util.keystr(k): s for (k, leaf), s in zip(leaves, spec_leaves)}
    shapes = {jax.tree_util.keystr(k): leaf.shape for k, leaf in leaves}
    assert split[".obs"] == P(None, parallel.AXIS)
    shared = [k for k, shape in shapes.items() if shape[:2] != (1, 8)]
    assert any("contact" in k for k in shared), "expected MuJoCo Warp's batch-shared contact pool in the state"
    for k in shared:
        assert split[k] == P(), k
    for k, shape in shapes.items():
        if shape[:2] == (1, 8):
            assert split[k] == P(None, parallel.AXIS), k


CLI_SCRIPT = textwrap.dedent("""
    import json, sys
    import jax
    assert len(jax.devices()) == 4, jax.devices()
    from door_rl import cli
    from door_rl.io import checkpoint
    from door_rl.training.run_log import read_csv

    out = OUT
    # DoorReach's MuJoCo state has zero-size leaves ([seeds, worlds, 0]) that a compiled chunk
    # returns replicated: the second chunk used to be refused for their sharding.
    args = ["train", "--env", "DoorReach", "--num-envs", "8", "--unroll-length", "4", "--num-minibatches", "2",
            "--update-epochs", "1", "--total-steps", str(8 * 4 * 3), "--policy-hidden", "16", "--value-hidden", "16",
            "--chunk-iterations", "1", "--checkpoint-every", "1", "--eval-episodes", "4", "--tensorboard", "false",
            "--env-set", "episode_length=6", "--devices", "all", "--out", out]
    assert cli.main(args) == 0
    rows = read_csv(out + "/metrics.csv")
    RESULT.update({"steps": checkpoint.list_steps(out + "/checkpoints"),
                   "iterations": [int(r["iteration"]) for r in rows],
                   "finished": json.load(open(out + "/summary.json"))["finished"]})
""")

# Runs both scripts above in one process, each in its own namespace and its own folder, so that one
# failing leaves the other's result (and its test) standing; the equality checks run first, before
# anything the command line sets. Prints one JSON line: {name: result} for the scripts that finished.
RUNNER = textwrap.dedent("""
    import json, sys, traceback
    results = {}
    for name, script, out in zip(("equal", "cli"), sys.argv[1::2], sys.argv[2::2]):
        result = {}
        try:
            exec(compile(script, name, "exec"), {"__name__": "__main__", "OUT": out, "RESULT": result})
        except BaseException:
            print(f"--- {name} failed:", file=sys.stderr)
            traceback.print_exc()
        else:
            results[name] = result
    sys.stdout.flush()
    print(json.dumps(results))
""")


@pytest.fixture(scope="module")
def four_devices(tmp_path_factory):
    """(the finished subprocess, {script name: its result}) from one python on 4 virtual devices."""
    root = tmp_path_factory.mktemp("four_devices")
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()}
    proc = subprocess.run([sys.executable, "-c", RUNNER, SCRIPT, str(root / "equal"), CLI_SCRIPT, str(root / "run")],
                          capture_output=True, text=True, env=env, timeout=1500)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return proc, json.loads(proc.stdout.strip().splitlines()[-1])


def test_the_command_line_trains_and_checkpoints_on_four_devices(four_devices):
    # Three chunks of DoorReach on four devices from the command line, each checkpointed. Resuming
    # on four devices is covered on PointReach above (the same restore path, without a second
    # DoorReach compile: in a new process a resumed run compiles its chunk again).
    proc, results = four_devices
    assert "cli" in results, proc.stderr[-4000:] + proc.stdout[-2000:]
    result = results["cli"]
    assert result["steps"] == [1, 2, 3] and result["finished"]
    assert result["iterations"] == [1, 2, 3, 3], result  # three chunks, then the final evaluation's row
    assert "DoorReach / ppo on 4 device(s)" in proc.stdout
