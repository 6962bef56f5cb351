"""Checkpoints: atomic saves, a killed save, corrupt files, mismatched states; a training run
resumed in a new process equals the uninterrupted run; `door-rl train` / `eval` end to end."""

import csv
import json
import os
import subprocess
import sys
import textwrap
import warnings

import jax
import numpy as np
import pytest

from door_rl.io import checkpoint

TREE = {"params": {"w": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.ones(3, np.float32)},
        "step": np.array(7, np.int32), "key": np.array([1, 2], np.uint32), "empty": np.zeros((4, 0), np.float32)}


def _bump(tree, d):
    return {**tree, "params": {k: v + d for k, v in tree["params"].items()}}


def test_round_trip_and_pruning(tmp_path):
    for step in (1, 2, 3, 4):
        checkpoint.save(tmp_path, step, _bump(TREE, step), meta={"iteration": step}, keep=2)
    assert checkpoint.list_steps(tmp_path) == [3, 4]
    state, meta, path = checkpoint.restore_latest(tmp_path, TREE)
    assert meta["iteration"] == 4 and path.name == "step_000000004"
    np.testing.assert_array_equal(state["params"]["w"], TREE["params"]["w"] + 4)
    assert state["empty"].shape == (4, 0) and state["key"].dtype == np.uint32


def test_relative_paths_work(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    checkpoint.save("ck", 5, TREE)
    state, meta, _ = checkpoint.restore_latest("ck", TREE)
    assert meta["step"] == 5


def test_a_killed_save_leaves_the_previous_checkpoint_restorable(tmp_path):
    script = textwrap.dedent(f"""
        import os, signal, numpy as np
        from door_rl.io import checkpoint
        tree = {{"w": np.arange(4, dtype=np.float32)}}
        checkpoint.save({str(tmp_path)!r}, 1, tree)
        # The second save is killed once its files are written, before it is committed.
        checkpoint.save({str(tmp_path)!r}, 2, {{"w": tree["w"] + 1}},
                        _before_commit=lambda p: os.kill(os.getpid(), signal.SIGKILL))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert proc.returncode == -9, proc.stderr[-2000:]
    assert any(p.name.startswith(".tmp-") for p in tmp_path.iterdir())  # the half-done save is there ...
    assert checkpoint.list_steps(tmp_path) == [1]  # ... but not counted
    state, meta, _ = checkpoint.restore_latest(tmp_path, {"w": np.zeros(4, np.float32)})
    np.testing.assert_array_equal(state["w"], np.arange(4))
    checkpoint.save(tmp_path, 3, {"w": np.zeros(4, np.float32)})  # the next save cleans the leftover
    assert not any(p.name.startswith(".tmp-") for p in tmp_path.iterdir())


def test_a_corrupt_or_partial_checkpoint_is_detected_and_skipped(tmp_path):
    checkpoint.save(tmp_path, 1, TREE, keep=5)
    checkpoint.save(tmp_path, 2, _bump(TREE, 1.0), keep=5)
    checkpoint.save(tmp_path, 3, _bump(TREE, 2.0), keep=5)
    # Step 3: flip bytes in one data file. Step 2: lose the manifest (an incomplete copy).
    data_files = [p for p in (tmp_path / "step_000000003").rglob("*") if p.is_file() and p.stat().st_size > 0
                  and p.name not in ("MANIFEST.json", "meta.json")]
    target = max(data_files, key=lambda p: p.stat().st_size)
    raw = bytearray(target.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    target.write_bytes(bytes(raw))
    (tmp_path / "step_000000002" / "MANIFEST.json").unlink()
    assert "checksum" in checkpoint.verify(tmp_path / "step_000000003")
    with pytest.warns(RuntimeWarning) as record:
        state, meta, path = checkpoint.restore_latest(tmp_path, TREE)
    messages = " ".join(str(w.message) for w in record)
    assert "step_000000003" in messages and "checksum" in messages
    assert "step_000000002" in messages and "MANIFEST" in messages
    assert path.name == "step_000000001"
    np.testing.assert_array_equal(state["params"]["w"], TREE["params"]["w"])
    # Nothing usable left: a clear error.
    (tmp_path / "step_000000001" / "MANIFEST.json").unlink()
    with pytest.warns(RuntimeWarning), pytest.raises(checkpoint.CheckpointError, match="no usable checkpoint"):
        checkpoint.restore_latest(tmp_path, TREE)


def test_restoring_into_another_structure_names_the_mismatch(tmp_path):
    checkpoint.save(tmp_path, 1, TREE)
    other = {**TREE, "params": {**TREE["params"], "w": np.zeros((3, 3), np.float32)}}
    # The only checkpoint: its problem is the error (no "trying the previous" warning before it).
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(checkpoint.CheckpointError, match=r"params\.w.*float32\[2, 3\].*float32\[3, 3\]"):
            checkpoint.restore_latest(tmp_path, other)
    checkpoint.save(tmp_path, 2, other)  # a newer one of the other structure: skipped with a warning
    with pytest.warns(RuntimeWarning, match=r"step_000000002.*params\.w.*trying the previous"):
        state, _, path = checkpoint.restore_latest(tmp_path, TREE)
    assert path.name == "step_000000001"
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint found"):
        checkpoint.restore_latest(tmp_path / "nothing", TREE)


# ----------------------------------------------------------------------------- training runs
TRAIN = ["--env", "PointReach", "--num-envs", "32", "--unroll-length", "8", "--num-minibatches", "4",
         "--update-epochs", "2", "--total-steps", "2048", "--policy-hidden", "32,32", "--value-hidden", "32,32",
         "--seeds", "2", "--chunk-iterations", "3", "--checkpoint-every", "1", "--eval-episodes", "16"]
TIMING = {"wall_s", "perf/sps"}


_COMPILE_CACHE = None


def _python(*args, timeout=600):
    # The processes compile the same functions: JAX's persistent compilation cache lets the later
    # ones reuse them (it changes no result, only the time spent compiling).
    global _COMPILE_CACHE
    if _COMPILE_CACHE is None:
        import tempfile

        _COMPILE_CACHE = tempfile.mkdtemp(prefix="door_rl_jax_cache_")
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": _COMPILE_CACHE,
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, env=env)


def _cli(*args, timeout=600):
    return _python("-m", "door_rl.cli", *args, timeout=timeout)


def _rows(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "full"
    proc = _cli("train", *TRAIN, "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc


def test_train_writes_config_logs_tensorboard_checkpoints(uninterrupted):
    out, proc = uninterrupted
    assert "steps/s" in proc.stdout and "done: eval success" in proc.stdout
    record = json.loads((out / "config.json").read_text())
    assert record["format_version"] == 2 and record["algo"] == "ppo"
    assert record["learner"]["env_name"] == "PointReach" and record["run"]["seeds"] == 2
    assert record["env"]["observation_layout"][0]["name"] == "point_pos"
    header = next(csv.reader(open(out / "metrics.csv")))
    for name in ("train/episode_return", "train/success_rate", "loss/approx_kl", "loss/clip_frac", "perf/sps",
                 "eval/success_rate"):
        assert name in header
    assert list((out / "tb" / "seed_1").glob("events.out.tfevents.*"))
    assert checkpoint.list_steps(out / "checkpoints")[-1] == 8
    summary = json.loads((out / "summary.json").read_text())
    assert summary["finished"] and summary["env_steps_per_seed"] == 2048
    # The time to the first chunk (compile included) and that chunk against the later ones.
    assert summary["compile_s"] < summary["to_first_chunk_s"] <= summary["wall_s_total"]
    assert summary["first_chunk_s"] > 0 and summary["later_chunk_median_s"] > 0


INTERRUPTED_IN_SECOND_CHUNK = textwrap.dedent("""
    import os, signal, sys
    from door_rl import cli, training

    chunk_fn, calls = training.Trainer.chunk_fn, []

    def interrupted(self, ts, n):  # Ctrl-C arrives while the second chunk is being computed
        fn = chunk_fn(self, ts, n)
        calls.append(n)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGINT)
        return fn

    training.Trainer.chunk_fn = interrupted
    sys.exit(cli.main(["train", *sys.argv[2:], "--out", sys.argv[1]]))
""")


def test_resume_in_a_new_process_equals_the_uninterrupted_run(uninterrupted, tmp_path):
    full, _ = uninterrupted
    out = tmp_path / "split"
    # Ctrl-C during a chunk: that chunk ends, is saved, and the run stops with exit code 130 and no traceback.
    first = _python("-c", INTERRUPTED_IN_SECOND_CHUNK, str(out), *TRAIN)
    assert first.returncode == 130 and "Traceback" not in first.stderr, first.stderr[-3000:]
    assert "continue with resume" in first.stdout, first.stdout[-3000:]
    assert checkpoint.list_steps(out / "checkpoints")[-1] == 6 < checkpoint.list_steps(full / "checkpoints")[-1]
    second = _cli("train", "--resume", str(out))
    assert second.returncode == 0 and "resumed from" in second.stdout, second.stderr[-3000:]
    assert _rows(out / "metrics.csv") == _rows(full / "metrics.csv")
    a, _, _ = checkpoint.restore_latest(full / "checkpoints")
    b, _, _ = checkpoint.restore_latest(out / "checkpoints")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


KILLED_AT_FIRST_SAVE = textwrap.dedent("""
    import os, signal, sys
    from door_rl import cli, training

    def killed(self, *args, **kwargs):  # the process dies before its first checkpoint commits
        os.kill(os.getpid(), signal.SIGKILL)

    training.Trainer.save = killed
    cli.main(["train", *sys.argv[2:], "--out", sys.argv[1]])
""")


def test_a_run_killed_before_its_first_checkpoint_resumes_without_duplicate_rows(uninterrupted, tmp_path):
    full, _ = uninterrupted
    out = tmp_path / "killed"
    proc = _python("-c", KILLED_AT_FIRST_SAVE, str(out), *TRAIN)
    assert proc.returncode == -9, proc.stderr[-3000:]
    # Nothing past the state a resume can start from (here: nothing at all) is in the log.
    assert not (out / "metrics.csv").exists() or _rows(out / "metrics.csv") == []
    second = _cli("train", "--resume", str(out))
    assert second.returncode == 0, second.stderr[-3000:]
    assert _rows(out / "metrics.csv") == _rows(full / "metrics.csv")


def test_eval_command(uninterrupted):
    from door_rl import training

    out, _ = uninterrupted
    proc = _cli("eval", str(out), "--episodes", "20")
    assert proc.returncode == 0, proc.stderr[-3000:]
    record = json.loads((out / "eval_20x_seed0.json").read_text())
    # The newest checkpoint was evaluated: its path and iteration, 20 episodes for each of the run's seeds.
    _, meta, latest = checkpoint.restore_latest(out / "checkpoints")
    assert record["checkpoint"] == str(latest) and latest.name == "step_000000008"
    assert record["iteration"] == meta["iteration"] == 8
    seeds = json.loads((out / "config.json").read_text())["run"]["seeds"]
    assert seeds == 2 and len(record["per_seed"]) == seeds and record["seed"] == 0
    assert record["episodes_per_seed"] == 20 and [r["eval/episodes"] for r in record["per_seed"]] == [20] * seeds
    assert record["per_seed"][0] != record["per_seed"][1]  # each seed's own policy
    for k, v in record["mean_over_seeds"].items():
        assert v == pytest.approx(np.mean([r[k] for r in record["per_seed"]]), rel=1e-12), k
    # The command's numbers are those of the same evaluation done in this process.
    here = training.evaluate_run(out, episodes=20, log=lambda line: None)
    assert (here["checkpoint"], here["iteration"], here["episodes_per_seed"]) == (str(latest), 8, 20)
    assert len(here["per_seed"]) == seeds
    for mine, theirs in zip(here["per_seed"], record["per_seed"]):
        assert mine.keys() == theirs.keys()
        for k in mine:
            assert mine[k] == pytest.approx(theirs[k], rel=1e-6, abs=1e-9), k
    # Another --seed: other episodes, so other final distances for every seed's policy.
    from door_rl import cli

    assert cli.main(["eval", str(out), "--episodes", "20", "--seed", "1"]) == 0
    other = json.loads((out / "eval_20x_seed1.json").read_text())
    assert other["seed"] == 1 and other["iteration"] == 8 and len(other["per_seed"]) == seeds
    for a, b in zip(record["per_seed"], other["per_seed"]):
        assert abs(a["eval/final_distance_mean_m"] - b["eval/final_distance_mean_m"]) > 1e-6
        assert a["eval/final_distance_std_m"] != b["eval/final_distance_std_m"]


def test_keep_policy_copies_the_policy_and_records_what_changed_after_training(uninterrupted, tmp_path, monkeypatch):
    from door_rl import training

    out, _ = uninterrupted
    with pytest.raises(ValueError, match="no_such_field"):
        training.keep_policy(out, tmp_path / "bad", deploy_env_overrides={"no_such_field": 1})
    assert not (tmp_path / "bad").exists()
    kept = training.keep_policy(out, tmp_path / "kept", deploy_env_overrides={"episode_length": 30})
    record = json.loads((kept / "config.json").read_text())
    assert record["changed_after_training"] == {"env_overrides": {"episode_length": 30}}
    assert record["env"]["config"]["episode_length"] == 30
    config, _ = training.load_configs(kept)
    assert dict(config.env_overrides)["episode_length"] == 30
    original, copy = training.load_policy(out), training.load_policy(kept)
    for a, b in zip(jax.tree_util.tree_leaves(original[2:4]), jax.tree_util.tree_leaves(copy[2:4])):
        np.testing.assert_array_equal(a, b)
    assert copy[4]["kept"]
    # Evaluating the kept policy leaves its folder as it is: the result goes under runs/eval/.
    from door_rl import cli

    before = {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(kept.rglob("*")) if p.is_file()}
    monkeypatch.chdir(tmp_path)
    assert cli.main(["eval", str(kept), "--episodes", "4"]) == 0
    after = {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(kept.rglob("*")) if p.is_file()}
    assert after == before
    record = json.loads((tmp_path / "runs" / "eval" / "kept" / "eval_4x_seed0.json").read_text())
    assert record["episodes_per_seed"] == 4


def test_bad_cli_input_is_one_clear_line(uninterrupted, tmp_path, capsys):
    from door_rl import cli

    out, _ = uninterrupted
    assert cli.main(["train", *TRAIN, "--gamma", "2", "--out", str(tmp_path / "bad")]) == 2
    assert "PPOConfig.gamma must be in [0, 1]" in capsys.readouterr().err
    assert cli.main(["train", *TRAIN, "--out", str(out)]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert cli.main(["eval", str(tmp_path / "nowhere")]) == 2
    assert "not a run directory" in capsys.readouterr().err
    assert cli.main(["train", *TRAIN, "--devices", "99", "--out", str(tmp_path / "bad2")]) == 2
    assert "devices must be 'all' or a number in [1," in capsys.readouterr().err
