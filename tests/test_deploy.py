"""The runner's numpy pieces against the training stack: its mirror frame equals
door_rl.envs.symmetry's, its kinematics equal door_rl.robot.kinematics', and its action decoder
moves the targets as the environment's step does."""

import jax.numpy as jnp
import numpy as np
import pytest

from door_rl.deploy import observation as deploy_obs
from door_rl.envs import observation, symmetry
from door_rl.robot.kinematics import ARM_DH, forward_kinematics, geometric_jacobian

DH = {"a_m": ARM_DH.a_m, "alpha_rad": ARM_DH.alpha_rad, "d_m": ARM_DH.d_m, "theta_offset_rad": ARM_DH.theta_offset_rad}


@pytest.mark.parametrize("fields", [observation.REACH_FIELDS, observation.OPEN_FIELDS], ids=["reach", "open"])
def test_the_runners_mirror_is_the_environments(fields):
    layout = observation.ObservationLayout(fields)
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (64, layout.size)).astype(np.float32)
    ref = np.asarray(symmetry.mirror_observation(jnp.asarray(obs), layout, ARM_DH.q_min_rad, ARM_DH.q_max_rad))
    got = deploy_obs.mirror_observation(obs, layout.describe(), ARM_DH.q_min_rad, ARM_DH.q_max_rad)
    np.testing.assert_allclose(got, ref, atol=1e-5)
    act = rng.uniform(-1, 1, (64, 10 if fields is observation.OPEN_FIELDS else 7))
    np.testing.assert_allclose(deploy_obs.mirror_action(act), np.asarray(symmetry.mirror_action(act)), atol=1e-7)


def test_the_runners_kinematics_are_the_robot_models():
    kin = deploy_obs.Kinematics(DH)
    rng = np.random.default_rng(1)
    for _ in range(32):
        q = rng.uniform(ARM_DH.q_min_rad, ARM_DH.q_max_rad)
        p, R = kin.pose(q)
        pj, Rj = forward_kinematics(q)
        np.testing.assert_allclose(p, np.asarray(pj), atol=1e-6)
        np.testing.assert_allclose(R, np.asarray(Rj), atol=1e-6)
        np.testing.assert_allclose(kin.jacobian_linear(q), np.asarray(geometric_jacobian(q))[:3], atol=1e-5)


def test_an_unknown_observation_entry_or_size_is_refused_before_any_motion():
    from door_rl.deploy import PolicyFileError

    layout = observation.ObservationLayout(observation.REACH_FIELDS).describe()
    spec = {"observation": {"layout": layout, "size": 39}, "env": {"observe_as_right_hinged": False},
            "robot": {"dh": DH, "q_min_rad": ARM_DH.q_min_rad, "q_max_rad": ARM_DH.q_max_rad}}
    deploy_obs.ObservationBuilder(spec)
    bad = [dict(e) for e in layout]
    bad[0]["name"] = "lidar_scan"
    with pytest.raises(PolicyFileError, match="'lidar_scan' is not one this runner builds"):
        deploy_obs.ObservationBuilder({**spec, "observation": {"layout": bad, "size": 39}})
    bad = [dict(e) for e in layout]
    bad[2]["size"] = 2
    with pytest.raises(PolicyFileError, match="'gripper_to_target' has size 2"):
        deploy_obs.ObservationBuilder({**spec, "observation": {"layout": bad, "size": 38}})


def test_the_action_decoder_moves_targets_as_the_environment_does():
    spec = {"robot": {"q_min_rad": ARM_DH.q_min_rad, "q_max_rad": ARM_DH.q_max_rad, "mobile_base": True},
            "env": {"joint_step_rad": [0.04, 0.04, 0.04, 0.08, 0.08, 0.08], "base_speed": [0.5, 0.5, 1.0],
                    "observe_as_right_hinged": True},
            "action": {"size": 10}}
    dec = deploy_obs.ActionDecoder(spec)
    prev = np.array([0.0, 0.0, 0.0, 0.0, 0.0, ARM_DH.q_max_rad[5] - 0.01])
    a = np.array([1.0, -0.5, 2.0, np.nan, 0.0, 1.0, -1.0, 0.5, 0.5, -1.0])
    target, opening, base = dec.decode(a, prev, right_hinged=True)
    # clipped to [-1, 1], NaN -> 0, scaled by the joint steps, clipped to the limits
    np.testing.assert_allclose(target, [0.04, -0.02, 0.04, 0.0, 0.0, ARM_DH.q_max_rad[5]], atol=1e-12)
    assert opening == 0.0
    np.testing.assert_allclose(base, [0.25, 0.25, -1.0])
    # a left-hinged door: the action is the twin's, mirrored back into the world
    target_l, _, base_l = dec.decode(a, np.zeros(6), right_hinged=False)
    np.testing.assert_allclose(target_l, np.clip(np.nan_to_num(a[:6]).clip(-1, 1) * symmetry.JOINT_SIGNS
                                                 * spec["env"]["joint_step_rad"], ARM_DH.q_min_rad, ARM_DH.q_max_rad))
    np.testing.assert_allclose(base_l, [0.25, -0.25, 1.0])


def test_door_rl_run_reaches_targets_on_the_stand_in_and_runs_a_small_protocol(tmp_path):
    import json
    from pathlib import Path

    from door_rl import cli

    root = Path(__file__).resolve().parent.parent
    exported = tmp_path / "reach"
    assert cli.main(["export", str(root / "trained" / "door_reach_ppo"), "--out", str(exported), "--no-onnx"]) == 0
    out = tmp_path / "run"
    assert cli.main(["run", "--policy", str(exported), "--episodes", "3", "--perturbations", "off",
                     "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())["summary"]
    assert summary["success_rate"] >= 2 / 3 and summary["final_distance_mean_m"] < 0.03
    assert len(list(out.glob("episode_*.jsonl"))) == 3
    proto = tmp_path / "proto"
    assert cli.main(["run", "--protocol", "paper", "--policies", f"ppo={exported}", "--targets", "2", "--trials", "3",
                     "--perturbations", "off", "--out", str(proto)]) == 0
    record = json.loads((proto / "protocol.json").read_text())
    ppo = record["policies"]["ppo"]
    assert len(ppo["per_target"]) == 2 and all(len(t["final_distances_m"]) == 3 for t in ppo["per_target"])
    assert ppo["final_distance_mean_m"] < 0.03 and ppo["success_rate"] >= 0.5
    assert (proto / "figure17_standin.png").stat().st_size > 1000
    # bad input: one clear error, no traceback
    assert cli.main(["run", "--protocol", "paper", "--policies", "ppo", "--out", str(proto)]) == 2
    assert cli.main(["run", "--policy", str(tmp_path / "missing"), "--out", str(out)]) == 2
