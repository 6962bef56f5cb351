"""A run's policy on its own (`load_policy`), and a small copy of a run to keep (`keep_policy`).

Layer: training.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp

from door_rl.algos import normalizer, ppo
from door_rl.training import checkpoint, env_spec
from door_rl.training.loop import CONFIG_FILE, load_configs, seed_keys
from door_rl.validation import read_json


POLICY_PREFIXES = ("params.", "obs_stats.")  # the checkpoint entries a policy needs


def load_policy(out_dir):
    """(config, run_config, params [seeds, ...], obs_stats [seeds, ...], meta, path) of a run.

    Reads only the policy's entries of the newest usable checkpoint, so it works on a full
    training checkpoint and on a policy-only one (`keep_policy`), without building the
    environment or the training state (the sizes come from config.json).
    """
    config, run_config = load_configs(out_dir)
    env_record = read_json(Path(out_dir) / CONFIG_FILE, "run config").get("env")
    if not isinstance(env_record, dict) or not {"observation_size", "action_size"} <= set(env_record):
        raise ValueError(f"{Path(out_dir) / CONFIG_FILE}: no 'env' section with the observation and action sizes")
    obs_size, act_size = env_record["observation_size"], env_record["action_size"]
    net = ppo.make_network(config, obs_size, act_size)
    keys = seed_keys(run_config)
    template = {
        "params": jax.eval_shape(jax.vmap(lambda k: net.init(k, obs_size)), keys),
        "obs_stats": jax.eval_shape(jax.vmap(lambda k: normalizer.init(obs_size)), keys),
    }
    arrays, meta, path = checkpoint.restore_latest(Path(out_dir) / "checkpoints")
    picked = {k: v for k, v in arrays.items() if k.startswith(POLICY_PREFIXES)}
    policy = jax.tree_util.tree_map(jnp.asarray, checkpoint.unflatten(template, picked))
    return config, run_config, policy["params"], policy["obs_stats"], meta, path


def keep_policy(out_dir, dest, deploy_env_overrides: dict | None = None) -> Path:
    """Copies a run's configuration, logs and summaries and a policy-only checkpoint to `dest`.

    The result is small enough to keep in a repository and is read by `load_policy` and
    `door-rl eval` like the run itself. `deploy_env_overrides`: EnvConfig fields the kept policy
    is to be run with that differ from its training (say, `observe_as_right_hinged`); they are
    written into the kept config and listed under "changed_after_training" in it.
    """
    import shutil

    src, dest = Path(out_dir), Path(dest)
    if (dest / CONFIG_FILE).exists():
        raise ValueError(f"{dest} already holds a run")
    if deploy_env_overrides:
        config, _ = load_configs(src)
        env_spec.check_env_fields(config.env_name, dict(config.env_overrides) | dict(deploy_env_overrides))
    dest.mkdir(parents=True, exist_ok=True)
    for name in [CONFIG_FILE, "metrics.csv", "summary.json", "eval.json"] + [p.name for p in src.glob("eval_*.json")]:
        if (src / name).is_file():
            shutil.copy2(src / name, dest / name)
    if deploy_env_overrides:
        cfg_path = dest / CONFIG_FILE
        record = json.loads(cfg_path.read_text())
        record["ppo"]["env_overrides"] = dict(record["ppo"].get("env_overrides", {})) | dict(deploy_env_overrides)
        record["env"]["config"] = dict(record["env"]["config"]) | dict(deploy_env_overrides)
        record["changed_after_training"] = {"env_overrides": dict(deploy_env_overrides)}
        tmp = cfg_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(record, indent=2))
        tmp.replace(cfg_path)
    _, _, params, stats, meta, path = load_policy(src)
    tree = {"params": jax.device_get(params), "obs_stats": jax.device_get(stats)}
    checkpoint.save(dest / "checkpoints", int(meta["iteration"]), tree,
                    meta={k: v for k, v in meta.items() if k not in ("step", "written_at", "num_leaves", "empty_leaves")}
                    | {"policy_only": True, "source": str(path)})
    return dest
