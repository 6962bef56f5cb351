"""A run whose iterations are not a multiple of its chunk compiles one chunk function (the last
chunk runs it with fewer iterations active) and ends exactly where the same run in one chunk ends;
a chunk compiled in the background from the state's shapes (the default on a GPU) runs as one
compiled on first use from the state itself."""

import numpy as np

from door_rl.algos.config import PPOConfig
from door_rl.io import checkpoint
from door_rl.training import loop
from door_rl.training.config import RunConfig

CONFIG = PPOConfig(env_name="PointReach", num_envs=16, unroll_length=8, num_minibatches=2, update_epochs=2,
                   policy_hidden=(16, 16), value_hidden=(16, 16), total_env_steps=16 * 8 * 5)


def _run(chunk: int, out):
    run_config = RunConfig(seeds=2, chunk_iterations=chunk, eval_episodes=8, tensorboard=False)
    trainer = loop.Trainer(CONFIG, run_config)
    loop.train(CONFIG, run_config, out, trainer=trainer, log=lambda m: None)
    state, meta, _ = checkpoint.restore_latest(out / "checkpoints")
    return trainer, state, meta


def test_a_shorter_last_chunk_reuses_the_compiled_chunk_and_changes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("DOOR_RL_OVERLAP_COMPILE", "1")  # (off by default on a CPU)
    whole, whole_state, _ = _run(5, tmp_path / "one_chunk")
    monkeypatch.setenv("DOOR_RL_OVERLAP_COMPILE", "0")
    split, split_state, meta = _run(2, tmp_path / "chunks_2_2_1")
    assert whole.compiled_in_background == [5] and split.compiled_in_background == []
    assert sorted(whole._chunks) == [5]
    assert sorted(split._chunks) == [2], "the 1-iteration last chunk compiled a second function"
    assert meta["iteration"] == 5
    assert whole_state.keys() == split_state.keys()
    for k in whole_state:
        np.testing.assert_array_equal(whole_state[k], split_state[k], err_msg=k)
    rows = [r for r in open(tmp_path / "chunks_2_2_1" / "metrics.csv").read().splitlines()[1:]]
    assert len(rows) == 3 * 2 + 2  # three chunks and the final evaluation, per seed
