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
import logging
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from door_rl.algos import normalizer
from door_rl.deploy import policy_file
from door_rl.io import checkpoint
from door_rl.training.kept import load_policy, policy_actions
from door_rl.training.run_dir import config_hash, load_configs, read_record, run_env_fields
from door_rl.validation import check_int

ACTION_JOINT = "increment of the {} joint's position target: target += a · joint_step_rad[{}], clipped to the limits"


def best_seed(run_dir) -> int:
    """The seed index with the highest eval success: from the checkpoint's own scores where it
    holds each seed's best policy (`keep_policy(..., which="best")`: eval.json scores the last
    checkpoint, not those), else from the run's eval.json; 0 without either."""
    meta = checkpoint.latest_meta(Path(run_dir) / checkpoint.CHECKPOINTS_DIR) or {}
    rates = meta.get("best_score_per_seed")
    if rates is None:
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


def action_spec(action_size: int, env_fields: dict, joint_names, env_name: str = "DoorReach") -> dict:
    if env_name == "PointReach":  # the learners' test task: a point moved by displacement commands
        from door_rl.envs.point_reach import POINT_SPEED_M

        entries = [{"index": i, "name": f"point_step_{c}", "unit": "m", "scale": POINT_SPEED_M,
                    "meaning": f"the point's {c} displacement this step = a · {POINT_SPEED_M} m"}
                   for i, c in enumerate("xyz")]
        return {"size": action_size, "range": [-1.0, 1.0], "entries": entries,
                "non_finite": "an entry that is not finite counts as 0 (no motion), as in training"}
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


def _normalizes(config, stats) -> bool:
    """Whether the policy normalises its observations: as `normalizer.normalize`, only once the
    running statistics have seen data (before, the identity, which the exported files say)."""
    return bool(config.normalize_observations) and float(stats.count) > 0


def _policy_numbers(config, params, stats, obs_size: int):
    """(kernels, biases, obs_mean, obs_std, log_std) of one seed as float32 numpy arrays."""
    mean_net = params["policy"]["mean"]
    n_hidden = len(config.policy_hidden)
    layers = [mean_net[f"hidden_{i}"] for i in range(n_hidden)] + [mean_net["out"]]
    kernels = [np.asarray(layer["kernel"], np.float32) for layer in layers]
    biases = [np.asarray(layer["bias"], np.float32) for layer in layers]
    if _normalizes(config, stats):
        obs_mean = np.asarray(stats.mean, np.float32)
        obs_std = np.asarray(normalizer.std(stats), np.float32)
    else:
        obs_mean, obs_std = np.zeros(obs_size, np.float32), np.ones(obs_size, np.float32)
    return kernels, biases, obs_mean, obs_std, np.asarray(params["policy"]["log_std"], np.float32)


def export_policy(run_dir, out_dir, seed_index: int | None = None, onnx: bool = True) -> Path:
    """Writes the exported policy of `run_dir` (a run or kept policy) to `out_dir` and returns it."""
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    config, run_config = load_configs(run_dir)
    record, _ = read_record(run_dir)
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
                        "normalization": {"enabled": _normalizes(config, stats), "clip": normalizer.CLIP,
                                          "formula": "clip((obs - obs_mean) / obs_std, -clip, clip)"}},
        "action": action_spec(act_size, env_fields, robot["joint_names"], env_name),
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
        "training": {"algo": record["algo"], "learner": config.to_dict(), "config_hash": config_hash(config, run_config),
                     "seed_index": seed, "seeds_in_run": run_config.seeds, "iteration": int(meta["iteration"]),
                     "checkpoint": str(ckpt_path), "run_dir": str(run_dir)},
        "exported": {"at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "onnx": bool(onnx)},
    }
    spec = json.loads(json.dumps(spec, default=lambda o: list(o) if isinstance(o, tuple) else str(o)))
    policy_file.save_policy(out_dir, spec, kernels, biases, obs_mean, obs_std, log_std)
    if onnx:
        write_onnx(config, params, stats, obs_size, act_size, out_dir / policy_file.ONNX_NAME)
    else:  # a policy.onnx of an earlier export would not be this policy
        (out_dir / policy_file.ONNX_NAME).unlink(missing_ok=True)
    return out_dir


def jax_policy(config, params, stats, obs_size: int, act_size: int):
    """The deterministic JAX policy of one seed (what training evaluates)."""
    deterministic, _ = policy_actions(config, params, stats, obs_size, act_size)
    return deterministic


def jax_actions(config, params, stats, obs_size: int, act_size: int, obs) -> np.ndarray:
    """The JAX policy's deterministic actions [n, act] for observations [n, obs] (float32), as
    training's jitted evaluation computes them: the parameters and statistics are arguments.
    (Closed over as constants, XLA folds them and rounds otherwise, e.g. the normaliser's
    division becomes a multiplication by a folded reciprocal; door_open_ppo_world_frame, a policy of large
    gain, then moves by 1.4e-5, beyond the parity tolerance.)"""
    def act(params, stats, obs):
        return jax_policy(config, params, stats, obs_size, act_size)(obs)

    return np.asarray(jax.jit(act)(params, stats, jnp.asarray(obs, jnp.float32)))


ONNX_OPSET = 21  # ONNX 1.16's opset: what onnxruntime >= 1.20 (the deploy extra's bound) runs
ONNX_ATOL = 1e-5  # policy.onnx must equal the JAX policy to this, checked on writing
ONNX_CHECK_OBS = 256  # observations that check


def check_observations(obs_mean, obs_std, n: int, spread: float = 2.0, seed: int = 0) -> np.ndarray:
    """[n, obs] float32 observations obs_mean + obs_std · N(0, spread²), for parity checks. With
    spread 2 the normaliser's clip (±CLIP std) is almost never reached; a spread of 20 reaches it
    in about 6 entries of 10."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, spread, (n, len(obs_mean))).astype(np.float32)
    return np.asarray(obs_mean, np.float32) + np.asarray(obs_std, np.float32) * noise


def write_onnx(config, params, stats, obs_size: int, act_size: int, path: Path) -> Path:
    """Writes policy.onnx: the deterministic JAX policy of one seed (`jax_policy`: the observation
    normaliser, the mean network, the clip to [-1, 1]) converted by jax2onnx, input "obs"
    [batch, obs_size] float32 with a symbolic batch dimension, output "action" [batch, act_size].

    Before it replaces `path` (it is written to a temporary file first) it is run with
    onnxruntime on ONNX_CHECK_OBS observations and on a batch of one, and must give the JAX
    policy's actions to ONNX_ATOL; otherwise a RuntimeError says by how much it differs.
    """
    try:
        from jax2onnx import to_onnx
        import onnxruntime as ort
    except ImportError as err:
        raise ImportError("the ONNX export needs jax2onnx and onnxruntime: pip install 'door_rl[export]'") from err
    path = Path(path)
    policy = jax_policy(config, params, stats, obs_size, act_size)
    # jax2onnx loads all its plugins on first use and logs a traceback for each that fails to
    # import with this jax (dm_pix's, which an MLP never uses); only errors are let through.
    plugin_log = logging.getLogger("jax2onnx.plugins.plugin_system")
    level = plugin_log.level
    plugin_log.setLevel(max(level, logging.ERROR))
    try:
        model = to_onnx(policy, [("batch", obs_size)], model_name="door_rl_policy", opset=ONNX_OPSET,
                        input_names=["obs"], output_names=["action"])
    finally:
        plugin_log.setLevel(level)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(model.SerializeToString())
    try:
        _check_onnx(tmp, config, params, stats, obs_size, act_size, ort)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    tmp.replace(path)
    return path


def _check_onnx(path: Path, config, params, stats, obs_size: int, act_size: int, ort) -> None:
    options = ort.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = 1, 1
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    (inp,), (out,) = session.get_inputs(), session.get_outputs()
    if (inp.name, out.name) != ("obs", "action") or inp.shape[1:] != [obs_size] or out.shape[1:] != [act_size] \
            or isinstance(inp.shape[0], int):
        raise RuntimeError(f"policy.onnx: input {inp.name} {inp.shape}, output {out.name} {out.shape}; expected "
                           f"obs ['batch', {obs_size}] -> action ['batch', {act_size}]")
    _, _, obs_mean, obs_std, _ = _policy_numbers(config, params, stats, obs_size)
    half = ONNX_CHECK_OBS // 2  # half within the normaliser's clip, half often beyond it
    obs = np.concatenate([check_observations(obs_mean, obs_std, half),
                          check_observations(obs_mean, obs_std, ONNX_CHECK_OBS - half, spread=20.0, seed=1)])
    want = jax_actions(config, params, stats, obs_size, act_size, obs)
    for batch in (obs, obs[:1]):
        got = session.run(["action"], {"obs": batch})[0]
        err = float(np.max(np.abs(got - want[: len(batch)]))) if got.shape == (len(batch), act_size) else np.inf
        if not err <= ONNX_ATOL:
            raise RuntimeError(f"policy.onnx does not match the JAX policy: max |difference| {err:.3g} > "
                               f"{ONNX_ATOL:g} on {len(batch)} observation(s) (output shape {got.shape})")
