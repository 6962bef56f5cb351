"""Tools that load a kept model use the model's own configuration, and leave its folder as it is."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
KEPT_OPEN = ROOT / "trained" / "door_open_ppo_world_frame"


class _Built(Exception):
    pass


def test_episode_stats_rolls_a_kept_policy_out_in_its_own_frame(monkeypatch):
    # trained/door_open_ppo_world_frame runs in the mirror frame its config names; the tool used to build the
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


# The config.json of trained/door_open_ppo_strict_grasp (a CPU fine-tune trained with penalties
# switched on, archived: trained/README.md). The tool reads only a run's config.json before it
# builds the env, so the fixture holds just that file.
FINE_TUNE_CONFIG = ROOT / "tests" / "data" / "kept_formats" / "door_open_ppo_strict_grasp"


def test_episode_stats_weighs_the_returns_as_the_run_was_trained(monkeypatch):
    """A run trained with penalties switched on (reward_overrides) is scored with them; the tool
    used to weigh every run's returns with the default RewardScales. The run is the config.json
    of an archived fine-tune (tests/data/kept_formats/door_open_ppo_strict_grasp): nothing past
    the config is read before the env is built, which is where the test stops."""
    from door_rl import envs
    from door_rl.training import episode_stats

    built = {}

    def make(name, **fields):
        built.update(fields)
        raise _Built

    monkeypatch.setattr(envs, "make", make)
    with pytest.raises(_Built):
        episode_stats.main([str(FINE_TUNE_CONFIG), "--worlds", "2", "--no-expert"])
    scales = built["reward_scales"]
    assert float(scales.ungrasped_turn) == 1.0 and float(scales.door_overspeed) == 1.0
    assert float(scales.action_rate) == pytest.approx(0.02)
    with pytest.raises(_Built):  # a run without overrides keeps the defaults
        episode_stats.main([str(KEPT_OPEN), "--worlds", "2", "--no-expert"])
    assert built["reward_scales"] is None


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_the_kept_door_open_policy_is_run_as_it_was_trained():
    # trained/door_open_ppo is to be run on a robot: trained in the mirror frame it is deployed in
    # (no field switched after training, as trained/door_open_ppo_world_frame's was), under the
    # strict rule with every contact test the env has, and its README says where it came from.
    from door_rl import training

    kept = ROOT / "trained" / "door_open_ppo"
    record = json.loads((kept / "config.json").read_text())
    assert "changed_after_training" not in record
    name, fields = training.run_env_fields(kept)
    assert name == "DoorOpen"
    assert fields["observe_as_right_hinged"] is True and fields["success_rule"] == "strict"
    assert fields["collision_includes_base"] is True and fields["collision_palm_box"] is True
    limits = record["env"]["config"]
    assert limits["success_max_door_vel_rad_s"] <= 1.0 and limits["success_max_grasp_speed_m_s"] <= 1.0
    assert "changed_after_training" in json.loads((KEPT_OPEN / "config.json").read_text())
    evaluation = json.loads((kept / "eval_1000x_seed0.json").read_text())["mean_over_seeds"]
    assert evaluation["eval/episodes"] == 1000 and evaluation["eval/success_rate"] >= 0.95
    assert evaluation["eval/contact_episode_rate"] == 0.0 and evaluation["eval/saturated_action_share_mean"] <= 0.2
    assert "trained/door_open_ppo" in (kept / "README.md").read_text()


def test_results_dir_of_a_kept_model_is_outside_it(tmp_path, monkeypatch):
    from door_rl import cli

    monkeypatch.chdir(tmp_path)
    kept = tmp_path / "kept_copy"
    shutil.copytree(KEPT_OPEN, kept)
    assert cli.results_dir(kept, None) == Path("runs") / "eval" / "kept_copy"
    assert cli.results_dir(kept, tmp_path / "x") == tmp_path / "x"
    # A training run (full checkpoints) keeps its results with it.
    run = tmp_path / "run"
    (run / "checkpoints" / "step_000000001").mkdir(parents=True)
    (run / "checkpoints" / "step_000000001" / "meta.json").write_text('{"iteration": 1}')
    assert cli.results_dir(run, None) == run


KEPT_REACH = ROOT / "trained" / "door_reach_ppo"
KEPT_DETECTOR = ROOT / "trained" / "handle_detector"
# The detector kept on 2026-12-13 by an older keep() ("params_only"), archived (trained/README.md):
# only its checkpoint's meta.json is read here, so the fixture holds just that file.
KEPT_DETECTOR_2026_12_13 = ROOT / "tests" / "data" / "kept_formats" / "handle_detector_2026_12_13"


def test_kept_models_of_every_version_are_recognised(tmp_path):
    """The marker keep_run writes ("kept") and the ones the models in trained/ carry, and the
    "params_only" of the detector kept on 2026-12-13: that model is archived, and its checkpoint's
    meta.json (all this test reads of it) is kept as a fixture under tests/data/kept_formats/."""
    from door_rl import cli
    from door_rl.io import checkpoint

    assert checkpoint.latest_meta(KEPT_REACH / "checkpoints").get("policy_only")
    assert checkpoint.latest_meta(KEPT_DETECTOR_2026_12_13 / "checkpoints").get("params_only")
    assert checkpoint.latest_meta(KEPT_DETECTOR / "checkpoints").get("kept")
    for kept in (KEPT_OPEN, KEPT_REACH, KEPT_DETECTOR, KEPT_DETECTOR_2026_12_13):
        assert checkpoint.is_kept(checkpoint.latest_meta(kept / checkpoint.CHECKPOINTS_DIR)), kept
        assert cli.results_dir(kept, None) == Path("runs") / "eval" / kept.name
    for meta, kept in (({"kept": True}, True), ({"policy_only": True}, True), ({"params_only": True}, True),
                       ({"iteration": 3}, False), (None, False), ({}, False)):
        assert checkpoint.is_kept(meta) is kept, meta


def test_keep_policy_writes_one_marker_and_the_copy_loads_like_the_original(tmp_path, monkeypatch):
    import jax
    import numpy as np

    from door_rl import cli, training
    from door_rl.io import checkpoint

    kept = training.keep_policy(KEPT_REACH, tmp_path / "again")
    meta = checkpoint.latest_meta(kept / "checkpoints")
    assert meta["kept"] is True and "policy_only" not in meta and "params_only" not in meta
    assert meta["iteration"] == 228 and meta["source"].endswith("step_000000228")
    assert sorted(p.name for p in kept.iterdir()) == ["checkpoints", "config.json", "eval_1000x_seed0.json"]
    original, copy = training.load_policy(KEPT_REACH), training.load_policy(kept)
    for a, b in zip(jax.tree_util.tree_leaves(original[2:4]), jax.tree_util.tree_leaves(copy[2:4])):
        np.testing.assert_array_equal(a, b)
    monkeypatch.chdir(tmp_path)
    assert cli.results_dir(kept, None) == Path("runs") / "eval" / "again"
    with pytest.raises(ValueError, match="already holds a run"):
        training.keep_policy(KEPT_REACH, kept)


def four_seed_run(out):
    """A run folder of four seeds with distinct policies, made from the kept one-seed TRPO policy
    (each seed's parameters scaled by its own factor), so that keeping a seed of several is tested
    without tracking a four-seed checkpoint."""
    import json
    import shutil

    import jax
    import numpy as np

    from door_rl import training
    from door_rl.io import checkpoint

    src = KEPT_REACH.parent / "door_reach_trpo"
    out.mkdir()
    for name in ("config.json", "metrics.csv", "summary.json"):
        shutil.copy(src / name, out / name)
    record = json.loads((out / "config.json").read_text())
    record["run"]["seeds"] = 4
    record.pop("kept_seed", None)
    (out / "config.json").write_text(json.dumps(record, indent=2))
    _, _, params, stats, meta, _ = training.load_policy(src)
    tree = {"params": jax.device_get(params), "obs_stats": jax.device_get(stats)}
    tree = jax.tree_util.tree_map(lambda x: np.concatenate([x * (1.0 + 0.1 * k) for k in range(4)]), tree)
    checkpoint.save(out / "checkpoints", int(meta["iteration"]), tree,
                    meta={"iteration": int(meta["iteration"]), "kept": True, "source": str(src)})
    return out


def test_keep_policy_of_one_seed_keeps_that_seeds_policy_and_says_which(tmp_path):
    import json

    import jax
    import numpy as np

    from door_rl import training

    trpo = four_seed_run(tmp_path / "four")
    with pytest.raises(ValueError, match=r"seed_index must be an integer in \[0, 3\]"):
        training.keep_policy(trpo, tmp_path / "bad", seed_index=4)
    assert not (tmp_path / "bad").exists()  # refused before anything was written
    kept = training.keep_policy(trpo, tmp_path / "seed2", seed_index=2)
    record = json.loads((kept / "config.json").read_text())
    assert record["run"]["seeds"] == 1 and record["kept_seed"] == {"seed_index": 2, "of_seeds": 4}
    _, run_config, params, stats, _, _ = training.load_policy(kept)
    _, _, all_params, all_stats, _, _ = training.load_policy(trpo)
    assert run_config.seeds == 1
    for a, b in zip(jax.tree_util.tree_leaves((params, stats)), jax.tree_util.tree_leaves((all_params, all_stats))):
        assert a.shape == (1,) + b.shape[1:]
        np.testing.assert_array_equal(a[0], b[2])


def test_policy_functions_are_the_learners_policy(tmp_path):
    # One policy for every tool: deterministic = the learner's `policy`, stochastic = its sampling.
    import types

    import jax
    import numpy as np

    from door_rl.algos import networks, normalizer, ppo
    from door_rl.training import kept

    env = types.SimpleNamespace(observation_size=33, action_size=7)
    deterministic, stochastic, info = kept.policy_functions(KEPT_REACH, env)
    assert info["iteration"] == 228 and info["checkpoint"].endswith("step_000000228") and len(info["action_std"]) == 7
    config, _, params, stats, _, _ = kept.load_policy(KEPT_REACH)
    params, stats = jax.tree_util.tree_map(lambda x: x[0], (params, stats))
    net = ppo.make_network(config, 33, 7)
    obs = jax.random.normal(jax.random.PRNGKey(0), (5, 33))
    mean, log_std = net.distribution(params, normalizer.normalize(stats, obs))
    np.testing.assert_allclose(deterministic(obs), networks.deterministic_action(mean), rtol=1e-6)
    key = jax.random.PRNGKey(1)
    np.testing.assert_allclose(stochastic(key, obs), networks.sample_action(key, mean, log_std)[0], rtol=1e-6)
    _, with_log_prob = kept.policy_actions(config, params, stats, 33, 7, log_prob=True)
    action, log_prob = with_log_prob(key, obs)
    np.testing.assert_allclose(log_prob, networks.sample_action(key, mean, log_std)[1], rtol=1e-6)
    with pytest.raises(ValueError, match="1 seed"):
        kept.policy_functions(KEPT_REACH, env, seed=1)


def test_episode_stats_reads_the_hinge_side_under_either_name():
    import jax.numpy as jnp

    from door_rl.training import episode_stats

    bit = jnp.array([0.0, 1.0])
    assert episode_stats.right_hinged({"right_hinged": bit, "handle_height_m": bit}) is bit
    assert episode_stats.right_hinged({"mirror": bit, "handle_height_m": bit}) is bit


# `door-rl eval trained/door_reach_ppo --episodes 64` (seed 0) on this workplace's CPU on
# 2026-12-15, with the code as it was before the package moved into layers and gained the
# learner interface (commit 01885ba). The kept policy must still give the same evaluation.
KEPT_REACH_EVAL_64 = {"eval/success_rate": 1.0, "eval/final_distance_mean_m": 0.010060178119601915,
                      "eval/final_distance_std_m": 0.003571837865720194, "eval/episode_length_mean": 18.359375,
                      "eval/action_change_sq_mean": 0.42274169554002583}


@pytest.mark.fidelity
def test_the_kept_door_reach_policy_evaluates_as_it_did_before():
    from door_rl import training

    record = training.evaluate_run(ROOT / "trained" / "door_reach_ppo", episodes=64, seed=0, log=lambda line: None)
    assert record["iteration"] == 228
    got = record["mean_over_seeds"]
    for k, v in KEPT_REACH_EVAL_64.items():
        assert got[k] == pytest.approx(v, rel=1e-4, abs=1e-7), (k, got[k], v)


# `training.evaluate_run("trained/door_open_ppo", episodes=8, seed=0)` on this workplace's CPU on
# 2026-12-25 with the tested set (constraints.txt); mujoco / mujoco-mjx / mujoco-warp 4.2.0 gave
# the same to 1e-4 (docs/versions.md). With mujoco-mjx 4.2's step before door_rl followed it, the
# same policy opened none of 32 doors: the strict success is the check that matters, the motion
# figures beside it say the policy still moves as it did.
KEPT_OPEN_EVAL_8 = {"eval/success_rate": 1.0, "eval/contact_episode_rate": 0.0, "eval/episode_length_mean": 223.25,
                    "eval/final_distance_mean_m": 0.018003656179644167,
                    "eval/peak_door_vel_max_rad_s": 0.619248628616333,
                    "eval/peak_grasp_speed_max_m_s": 0.6989911794662476,
                    "eval/saturated_action_share_mean": 0.12191922403872013}


@pytest.mark.fidelity
def test_the_kept_door_open_policy_opens_a_small_batch_as_measured():
    from door_rl import training

    record = training.evaluate_run(ROOT / "trained" / "door_open_ppo", episodes=8, seed=0, log=lambda line: None)
    assert record["iteration"] == 610
    got = record["mean_over_seeds"]
    assert got["eval/episodes"] == 8 and got["eval/success_rate"] == 1.0 and got["eval/contact_episode_rate"] == 0.0
    assert got["eval/episode_length_mean"] == pytest.approx(KEPT_OPEN_EVAL_8["eval/episode_length_mean"], abs=2.0)
    for k in ("eval/final_distance_mean_m", "eval/peak_door_vel_max_rad_s", "eval/peak_grasp_speed_max_m_s",
              "eval/saturated_action_share_mean"):
        assert got[k] == pytest.approx(KEPT_OPEN_EVAL_8[k], rel=1e-3), (k, got[k], KEPT_OPEN_EVAL_8[k])
