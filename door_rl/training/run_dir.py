"""A run's folder: its config.json (format, sections, the config hash that ties checkpoints to
it, the env fields added since a run was saved), read and rewritten in one place.

Every tool that opens a run folder (training and resume, evaluation, kept policies, export, the
command line, the batched mission) reads it through here, so its format has one owner:
`read_record` checks a config.json, `load_configs` gives the learner and run configs with old
runs' env fields filled in (`old_env_fields`), `run_env_fields` the env a policy is to be run
with, and `config_hash` the hash a checkpoint carries. `seed_keys` derives each seed's key from
the run config, as the run did.

Layer: training (may import door_rl.algos, door_rl.envs, door_rl.expert, door_rl.robot,
door_rl.validation).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import platform
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from door_rl.algos import registry
from door_rl.io import records
from door_rl.training import env_spec
from door_rl.io.checkpoint import CONFIG_FILE
from door_rl.training.config import RunConfig
from door_rl.training.env_spec import ENV_FIELDS_ADDED_LATER
from door_rl.validation import read_json

__all__ = ["FIELDS_ADDED_LATER", "FORMAT_VERSION", "change_env_fields", "config_hash", "config_record", "env_sizes",
           "keep_one_seed", "learner_section", "load_configs", "old_env_fields", "read_record", "run_env_fields",
           "seed_keys"]

# Version 2 names the learner ("algo") and keeps its config under "learner"; version 1 files
# (PPO only, its config under "ppo": every run and kept policy before 2026-12-15) still load.
FORMAT_VERSION = 2
# Fields added to a learner's config after runs were saved with it: left out of the config hash
# while at their defaults, so those runs still resume (their checkpoints carry the old hash).
FIELDS_ADDED_LATER = {"value_clip": 0.0, "target_kl": 0.0, "dual_clip": 0.0, "reward_overrides": {},
                       "action_bound_coef": 0.0, "action_bound": 0.9, "randomization_overrides": {},
                       "pool": "batch", "pool_size": 16384}


# ----------------------------------------------------------------------------- run files
def config_record(config, run_config: RunConfig, env) -> dict:
    return {
        "format_version": FORMAT_VERSION,
        "algo": registry.name_of(config),
        "learner": config.to_dict(),
        "run": dataclasses.asdict(run_config),
        "env": {"name": config.env_name, "config": records.to_jsonable(dataclasses.asdict(env.config)),
                "observation_size": env.observation_size, "action_size": env.action_size,
                "observation_layout": env.obs_layout.describe()},
        "versions": {"python": platform.python_version(), "jax": jax.__version__, "numpy": np.__version__},
    }


def config_hash(config, run_config: RunConfig) -> str:
    fields = {k: v for k, v in config.to_dict().items() if FIELDS_ADDED_LATER.get(k, object()) != v}
    # Env fields an old run gets filled in when loaded (`old_env_fields`) hash as if absent.
    later = ENV_FIELDS_ADDED_LATER.get(config.env_name, {})
    if isinstance(fields.get("env_overrides"), dict) and later:
        fields["env_overrides"] = {k: v for k, v in fields["env_overrides"].items() if later.get(k, object()) != v}
    algo = registry.name_of(config)
    key = "ppo" if algo == "ppo" else f"learner:{algo}"  # PPO's as it always was
    record = {key: fields, "seeds": run_config.seeds, "seed": run_config.seed}
    if run_config.init_from:  # a fine-tuned run is another run (absent otherwise: old hashes unchanged)
        record["init_from"] = run_config.init_from
    if run_config.init_from_fresh_std:
        record["init_from_fresh_std"] = True
    blob = json.dumps(record, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def learner_section(record: dict) -> str:
    """The key of a config.json's learner config: "learner" (version 2) or "ppo" (version 1)."""
    return "ppo" if record.get("format_version", 1) == 1 else "learner"


def read_record(out_dir) -> tuple[dict, Path]:
    """(record, path) of a run's config.json (`config_record`), checked for its algo and sections."""
    path = Path(out_dir) / CONFIG_FILE
    if not path.is_file():
        raise ValueError(f"{out_dir} is not a run directory (no {CONFIG_FILE})")
    record = read_json(path, "run config")
    if not isinstance(record, dict) or record.get("algo") not in registry.names():
        algo = record.get("algo") if isinstance(record, dict) else None
        raise ValueError(f"{path}: algo {algo!r} is not one of {registry.names()}")
    if record.get("format_version", 1) not in (1, 2):
        raise ValueError(f"{path}: format_version {record.get('format_version')!r} is not 1 or 2 (a newer door_rl?)")
    if record.get("format_version", 1) == 1 and record["algo"] != "ppo":
        raise ValueError(f"{path}: a version 1 config.json holds PPO runs only, not {record['algo']!r}")
    for key in (learner_section(record), "run"):
        if not isinstance(record.get(key), dict):
            raise ValueError(f"{path}: no {key!r} section (not a run's {CONFIG_FILE}?)")
    return record, path


def env_sizes(out_dir) -> tuple[int, int]:
    """(observation size, action size) of a run's environment, as its config.json recorded them."""
    record, path = read_record(out_dir)
    env = record.get("env")
    if not isinstance(env, dict) or not {"observation_size", "action_size"} <= set(env):
        raise ValueError(f"{path}: no 'env' section with the observation and action sizes")
    return env["observation_size"], env["action_size"]


def change_env_fields(out_dir, fields: dict) -> None:
    """Rewrites a run's config.json with EnvConfig `fields` changed after training (in the
    config's env overrides and the env section), listed under "changed_after_training"."""
    record, path = read_record(out_dir)
    section = record[learner_section(record)]
    section["env_overrides"] = dict(section.get("env_overrides", {})) | dict(fields)
    record["env"]["config"] = dict(record["env"]["config"]) | dict(fields)
    record["changed_after_training"] = {"env_overrides": dict(fields)}
    records.write_json(path, record)


def keep_one_seed(out_dir, seed_index: int, of_seeds: int) -> None:
    """Rewrites a kept run's config.json for a checkpoint that holds one of its `of_seeds` seeds
    (`keep_policy(seed_index=...)`): `run.seeds` 1, the source seed under "kept_seed"."""
    record, path = read_record(out_dir)
    record["run"] = dict(record["run"]) | {"seeds": 1}
    record["kept_seed"] = {"seed_index": int(seed_index), "of_seeds": int(of_seeds)}
    records.write_json(path, record)


def old_env_fields(record: dict, section: dict) -> dict:
    """The learner section with the env fields added since the run was saved (config.env's
    ENV_FIELDS_ADDED_LATER) set to the values that keep its old meaning, where its config.json
    has neither them in its env config nor in its env overrides."""
    later = ENV_FIELDS_ADDED_LATER.get(section.get("env_name"), {})
    env = record.get("env")
    saved = env.get("config") if isinstance(env, dict) and isinstance(env.get("config"), dict) else {}
    overrides = section.get("env_overrides")
    overrides = dict(overrides) if isinstance(overrides, dict) else overrides
    if not isinstance(overrides, dict):
        return section  # malformed: left to the config's own checks
    missing = {k: v for k, v in later.items() if k not in saved and k not in overrides}
    return {**section, "env_overrides": {**overrides, **missing}} if missing else section


def load_configs(out_dir) -> tuple:
    """(learner config, run config) saved in a run directory (config.json version 1 or 2).

    EnvConfig fields added since the run was saved get the value of their old meaning
    (`old_env_fields`: a DoorOpen run without `success_rule` is "door_angle", a run without
    `reset_refresh` is "step")."""
    record, path = read_record(out_dir)
    try:
        cls = registry.config_class(record["algo"])
        config = cls.from_dict(old_env_fields(record, record[learner_section(record)]))
        run_config = RunConfig.from_dict(record["run"])
        env_spec.check_config(config)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None
    return config, run_config


def run_env_fields(out_dir, overrides: dict | None = None) -> tuple[str, dict]:
    """(env name, EnvConfig overrides) a run's policy is to be run with: the run's own env fields
    (config.json, including what `keep_policy` changed after training) with `overrides` on top.
    Every tool that loads a run builds its environment from these, so a kept policy is never
    rolled out in another frame or task variant than its config names."""
    config, _ = load_configs(out_dir)
    fields = dict(config.env_overrides) | dict(overrides or {})
    env_spec.check_env_fields(config.env_name, fields)
    return config.env_name, fields


def seed_keys(run_config: RunConfig) -> jax.Array:
    base = jax.random.PRNGKey(run_config.seed)
    return jnp.stack([jax.random.fold_in(base, s) for s in range(run_config.seeds)])
