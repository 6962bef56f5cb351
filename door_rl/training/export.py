"""`door-rl export`: a run's (or kept policy's) deterministic policy written in the exported
format of door_rl.deploy.policy_file (policy.npz, policy.json) and, with onnx, policy.onnx built
from the JAX policy by jax2onnx with the normaliser inside the graph.

One seed is exported: by default the one with the highest success in the run's eval.json (the
lowest index among equals), else seed 0.

Layer: training (runs, checkpoints, evaluation; may import door_rl.algos, door_rl.envs,
door_rl.robot, door_rl.deploy, door_rl.validation).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from door_rl.algos import normalizer
from door_rl.deploy import policy_file
from door_rl.training import checkpoint
from door_rl.training.kept import load_policy, policy_actions
from door_rl.training.loop import _config_hash, _read_record, load_configs, run_env_fields
from door_rl.validation import check_int

ACTION_JOINT = "increment of the {} joint's position target: target += a · joint_step_rad[{}], clipped to the limits"


def best_seed(run_dir) -> int:
    """The seed index with the highest eval success in the run's eval.json (0 without one)."""
    path = Path(run_dir) / checkpoint.EVAL_FILE
    if not path.is_file():
        return 0
    record = json.loads(path.read_text())
    rates = [s.get("eval/success_rate", -1.0) for s in record.get("seeds", [])]
    return int(np.argmax(rates)) if rates else 0


def robot_spec(mobile_base: bool) -> dict:
    """The arm's D-H table, limits, gripper travel and where frame 0 sits on the base."""
    from door_rl.robot import assets
    from door_rl.robot.kinematics import ARM_DH
    from door_rl.robot.scene_model import SceneIds

    m = assets.load_model()
    ids = SceneIds.from_model(m)
    return {
        "dh": {"convention": "standard (distal): Rz(theta + theta_offset) Tz(d) Tx(a) Rx(alpha)",
               "a_m": list(ARM_DH.a_m), "alpha_rad": list(ARM_DH.alpha_rad), "d_m": list(ARM_DH.d_m),
               "theta_offset_rad": list(ARM_DH.theta_offset_rad)},
        "joint_names": list(ARM_DH.joint_names),
        "q_min_rad": list(ARM_DH.q_min_rad),
        "q_max_rad": list(ARM_DH.q_max_rad),
        "finger_travel_m": float(m.actuator_ctrlrange[ids.gripper_act, 1]),
        "frame0_in_base_m": [float(v) for v in m.body_pos[ids.arm_mount_body]],
        "mobile_base": bool(mobile_base),
    }


def action_spec(action_size: int, env_fields: dict, joint_names) -> dict:
    entries = [{"index": i, "name": f"joint_target_step_{n}", "unit": "rad", "scale": env_fields["joint_step_rad"][i],
                "meaning": ACTION_JOINT.format(n, i)} for i, n in enumerate(joint_names)]
    entries.append({"index": 6, "name": "gripper_opening", "unit": "1", "scale": 1.0,
                    "meaning": "target finger opening = (a + 1) / 2 of the finger travel (-1 closed, +1 open)"})
    if action_size == 10:
        for j, (n, unit) in enumerate((("base_vx", "m/s"), ("base_vy", "m/s"), ("base_yaw_rate", "rad/s"))):
            entries.append({"index": 7 + j, "name": n, "unit": unit, "scale": env_fields["base_speed"][j],
                            "meaning": f"base velocity in its own frame = a · base_speed[{j}]"})
    return {"size": action_size, "range": [-1.0, 1.0], "entries": entries,
            "non_finite": "an entry that is not finite counts as 0 (no motion), as in training"}


def _policy_numbers(config, params, stats, obs_size: int):
    """(kernels, biases, obs_mean, obs_std, log_std) of one seed as float32 numpy arrays."""
    mean_net = params["policy"]["mean"]
    n_hidden = len(config.policy_hidden)
    layers = [mean_net[f"hidden_{i}"] for i in range(n_hidden)] + [mean_net["out"]]
    kernels = [np.asarray(layer["kernel"], np.float32) for layer in layers]
    biases = [np.asarray(layer["bias"], np.float32) for layer in layers]
    if config.normalize_observations and float(stats.count) > 0:
        obs_mean = np.asarray(stats.mean, np.float32)
        obs_std = np.asarray(normalizer.std(stats), np.float32)
    else:
        obs_mean, obs_std = np.zeros(obs_size, np.float32), np.ones(obs_size, np.float32)
    return kernels, biases, obs_mean, obs_std, np.asarray(params["policy"]["log_std"], np.float32)


def export_policy(run_dir, out_dir, seed_index: int | None = None, onnx: bool = True) -> Path:
    """Writes the exported policy of `run_dir` (a run or kept policy) to `out_dir` and returns it."""
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    config, run_config = load_configs(run_dir)
    record, _ = _read_record(run_dir)
    env_name, overrides = run_env_fields(run_dir)
    env_fields = {**record["env"]["config"], **overrides}
    _, _, params, stats, meta, ckpt_path = load_policy(run_dir)
    seed = best_seed(run_dir) if seed_index is None else seed_index
    check_int("seed_index", seed, 0, run_config.seeds - 1)
    params, stats = jax.tree_util.tree_map(lambda x: x[seed], (params, stats))
    obs_size, act_size = int(record["env"]["observation_size"]), int(record["env"]["action_size"])
    kernels, biases, obs_mean, obs_std, log_std = _policy_numbers(config, params, stats, obs_size)
    robot = robot_spec(mobile_base=act_size == 10)
    spec = {
        "format": policy_file.FORMAT,
        "format_version": policy_file.FORMAT_VERSION,
        "architecture": {"type": "mlp", "activation": config.activation, "hidden": list(config.policy_hidden),
                         "output": "clip(mean, -1, 1): the Gaussian policy's mean, deterministic"},
        "observation": {"size": obs_size, "layout": record["env"]["observation_layout"],
                        "frame": "positions and directions in the arm's D-H frame 0 (the waist, on the base)",
                        "normalization": {"enabled": bool(config.normalize_observations), "clip": normalizer.CLIP,
                                          "formula": "clip((obs - obs_mean) / obs_std, -clip, clip)"}},
        "action": action_spec(act_size, env_fields, robot["joint_names"]),
        "robot": robot,
        "control": {"period_s": float(env_fields["control_dt_s"]), "rate_hz": 1.0 / float(env_fields["control_dt_s"])},
        "env": {"name": env_name, **{k: env_fields[k] for k in ("joint_step_rad", "base_speed", "control_dt_s",
                                                                  "episode_length", "success_distance_m",
                                                                  "door_target_rad")},
                "observe_as_right_hinged": bool(env_fields.get("observe_as_right_hinged", False)),
                "mirror": ("observe_as_right_hinged: for a left-hinged door (right_hinged false) the runner gives "
                           "the policy the mirror-image twin's observation and reads its action as the twin's "
                           "(door_rl.deploy.observation.mirror_observation / mirror_action); false: the raw "
                           "observation, hinge_sign telling the sides apart"),
                "all_fields": env_fields},
        "training": {"algo": record["algo"], "learner": config.to_dict(), "config_hash": _config_hash(config, run_config),
                     "seed_index": seed, "seeds_in_run": run_config.seeds, "iteration": int(meta["iteration"]),
                     "checkpoint": str(ckpt_path), "run_dir": str(run_dir)},
        "exported": {"at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "onnx": bool(onnx)},
    }
    spec = json.loads(json.dumps(spec, default=lambda o: list(o) if isinstance(o, tuple) else str(o)))
    policy_file.save_policy(out_dir, spec, kernels, biases, obs_mean, obs_std, log_std)
    if onnx:
        write_onnx(config, params, stats, obs_size, act_size, out_dir / policy_file.ONNX_NAME)
    return out_dir


def jax_policy(config, params, stats, obs_size: int, act_size: int):
    """The deterministic JAX policy of one seed (what training evaluates)."""
    deterministic, _ = policy_actions(config, params, stats, obs_size, act_size)
    return deterministic


def write_onnx(config, params, stats, obs_size: int, act_size: int, path: Path) -> Path:
    """policy.onnx (filled in by the ONNX export)."""
    raise NotImplementedError("ONNX export")
