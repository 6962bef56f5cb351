"""A run's policy on its own (`load_policy`, `policy_functions`), and a small copy of a run to
keep (`keep_policy`).

Layer: training.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from door_rl.algos import networks, normalizer, ppo
from door_rl.io import checkpoint
from door_rl.training import env_spec
from door_rl.training.run_dir import change_env_fields, env_sizes, keep_one_seed, load_configs, seed_keys


POLICY_PREFIXES = ("params.", "obs_stats.")  # the checkpoint entries a policy needs
WHICH = ("latest", "best")


def _checkpoint_dir(out_dir, which: str) -> Path:
    if which not in WHICH:
        raise ValueError(f"which checkpoint must be one of {WHICH}, got {which!r}")
    if which == "latest":
        return Path(out_dir) / checkpoint.CHECKPOINTS_DIR
    directory = Path(out_dir) / checkpoint.BEST_DIR
    if not checkpoint.list_steps(directory):
        raise ValueError(f"{out_dir} holds no best policies ({checkpoint.BEST_DIR}/): the run was trained without "
                         f"RunConfig.keep_best, or has not evaluated yet")
    return directory


def load_policy(out_dir, which: str = "latest"):
    """(config, run_config, params [seeds, ...], obs_stats [seeds, ...], meta, path) of a run.

    Reads only the policy's entries of the newest usable checkpoint, so it works on a full
    training checkpoint and on a kept one (`keep_policy`), without building the environment or
    the training state (the sizes come from config.json). `which="best"`: each seed's policy at
    its best evaluation (`RunConfig.keep_best`) instead.
    """
    config, run_config = load_configs(out_dir)
    obs_size, act_size = env_sizes(out_dir)
    net = ppo.make_network(config, obs_size, act_size)
    keys = seed_keys(run_config)
    template = {
        "params": jax.eval_shape(jax.vmap(lambda k: net.init(k, obs_size)), keys),
        "obs_stats": jax.eval_shape(jax.vmap(lambda k: normalizer.init(obs_size)), keys),
    }
    arrays, meta, path = checkpoint.restore_latest(_checkpoint_dir(out_dir, which))
    picked = {k: v for k, v in arrays.items() if k.startswith(POLICY_PREFIXES)}
    policy = jax.tree_util.tree_map(jnp.asarray, checkpoint.unflatten(template, picked))
    return config, run_config, policy["params"], policy["obs_stats"], meta, path


def policy_actions(config, params, obs_stats, observation_size: int, action_size: int, log_prob: bool = False):
    """(deterministic(obs) -> action, stochastic(key, obs) -> action) of one seed's policy
    (`params`, `obs_stats` without the seed axis): the network `config` describes, fed observations
    normalised as in training where `config.normalize_observations`. Deterministic is
    `clip(mean)`, stochastic a Gaussian sample (unclipped, as in training); with `log_prob`,
    stochastic returns (action, log_prob), what `door_rl.algos.rollout.collect` wants."""
    net = ppo.make_network(config, observation_size, action_size)
    norm = (lambda o: normalizer.normalize(obs_stats, o)) if config.normalize_observations else (lambda o: o)

    def deterministic(obs):
        return networks.deterministic_action(net.distribution(params, norm(obs))[0])

    def stochastic(key, obs):
        mean, log_std = net.distribution(params, norm(obs))
        sample = networks.sample_action(key, mean, log_std)
        return sample if log_prob else sample[0]

    return deterministic, stochastic


def policy_functions(run_dir, env, seed: int = 0, which: str = "latest"):
    """(deterministic(obs) -> action, stochastic(key, obs) -> action, info) of seed `seed` of a
    run's newest checkpoint or best policies (`load_policy`'s `which`), for observations of `env`
    (see `policy_actions`).

    info: the checkpoint's path, iteration and env steps, and the policy's action std.
    """
    config, run_config, params, stats, meta, path = load_policy(run_dir, which=which)
    if not 0 <= seed < run_config.seeds:
        raise ValueError(f"{run_dir} has {run_config.seeds} seed(s); seed {seed} is not one of them")
    params, stats = jax.tree_util.tree_map(lambda x: x[seed], (params, stats))
    deterministic, stochastic = policy_actions(config, params, stats, env.observation_size, env.action_size)
    info = {"checkpoint": str(path), "iteration": int(meta["iteration"]), "env_steps": int(meta.get("env_steps", -1)),
            "action_std": [float(v) for v in np.exp(np.asarray(params["policy"]["log_std"]))]}
    return deterministic, stochastic, info


def keep_policy(out_dir, dest, deploy_env_overrides: dict | None = None, which: str = "latest",
                seed_index: int | None = None) -> Path:
    """Copies a run's configuration, logs and summaries and a policy-only checkpoint to `dest`
    (`checkpoint.keep_run`).

    The result is small enough to keep in a repository and is read by `load_policy` and
    `door-rl eval` like the run itself. `deploy_env_overrides`: EnvConfig fields the kept policy
    is to be run with that differ from its training (say, `observe_as_right_hinged`); they are
    written into the kept config and listed under "changed_after_training" in it. `which="best"`
    keeps each seed's best policy (`RunConfig.keep_best`); its meta names the iterations.
    `seed_index`: keep that seed only (a one-seed policy, `run.seeds` 1 in the kept config, the
    source seed named under "kept_seed"), e.g. the seed of a sweep that reached the target; the
    run's logs stay whole. Its evaluation draws seed 0's episodes, not the source seed's.
    """
    src, dest = Path(out_dir), Path(dest)
    config, run_config = load_configs(src)
    if deploy_env_overrides:
        env_spec.check_env_fields(config.env_name, dict(config.env_overrides) | dict(deploy_env_overrides))
    if seed_index is not None and not (isinstance(seed_index, int) and 0 <= seed_index < run_config.seeds):
        raise ValueError(f"seed_index must be an integer in [0, {run_config.seeds - 1}] ({src} has "
                         f"{run_config.seeds} seed(s)), got {seed_index!r}")
    _, _, params, stats, meta, path = load_policy(src, which=which)
    tree = {"params": jax.device_get(params), "obs_stats": jax.device_get(stats)}
    if seed_index is not None:
        tree = jax.tree_util.tree_map(lambda x: x[seed_index:seed_index + 1], tree)
        # Per-seed entries of a best checkpoint's meta follow the one seed kept.
        meta = {k: ([v[seed_index]] if isinstance(v, list) and len(v) == run_config.seeds and k.endswith("_per_seed")
                    else v) for k, v in meta.items()}
    checkpoint.keep_run(src, dest, tree, int(meta["iteration"]), path, meta=meta)
    if seed_index is not None:
        keep_one_seed(dest, seed_index, run_config.seeds)
    if deploy_env_overrides:
        change_env_fields(dest, deploy_env_overrides)
    return dest
