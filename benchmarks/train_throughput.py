"""Training throughput: our PPO (learner included) vs rollout-only at the same batch vs Brax's PPO.

Three numbers at one setting (env, worlds, unroll length, minibatches, epochs, network widths):
- ours: env steps/s of `Learner.iterate` over `--iterations` iterations (compile timed apart), and
  the same through the data-parallel path of `door-rl train` (`--sharded-devices`);
- rollout-only: env steps/s of the same collection (`algos.rollout.collect` with the same policy
  sampling, `training.kept.policy_actions`) without the update, so `ours / rollout` is the learner's overhead;
- brax: `brax.training.agents.ppo.train` on the same raw env with matching num_envs, unroll
  length, minibatches, epochs and network widths; its own `training/sps` (evaluation excluded),
  and its wall time including compilation.

brax 0.14.2's trainer calls `jax.device_put_replicated`, which jax >= 0.10 no longer has;
`door_rl.compat.ensure_brax_compat()` installs a stand-in with the old semantics before it runs.

    python benchmarks/train_throughput.py --env DoorReach --num-envs 4096 --out train_throughput.json
"""

from __future__ import annotations

import argparse
import functools
import platform
import time

import jax
import jax.numpy as jnp

from door_rl import compat, training
from door_rl.algos import rollout
from door_rl.algos.config import PPOConfig
from door_rl.io import records


BRAX_EPOCHS = 4


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    jax.block_until_ready(out)
    return out, time.perf_counter() - t0


def measure_ours(config: PPOConfig, iterations: int) -> dict:
    learner = training.make_learner(config)
    ts = jax.jit(learner.init)(jax.random.PRNGKey(0))
    t0 = time.perf_counter()
    run = jax.jit(lambda s: learner.iterate(s, iterations)).lower(ts).compile()
    compile_s = time.perf_counter() - t0
    (ts, _), first_s = _timed(run, ts)
    (ts, _), run_s = _timed(run, ts)
    steps = iterations * config.batch_size
    return {"compile_s": compile_s, "run_s": run_s, "first_run_s": first_s, "env_steps_per_s": steps / run_s,
            "learner": learner, "state": ts}


def measure_sharded(config: PPOConfig, iterations: int, num_devices: int) -> dict:
    """Our training through the data-parallel path (`door_rl.training.parallel`, as `door-rl train` runs it)."""
    from door_rl.training import parallel

    devices = parallel.select_devices(num_devices)
    mesh = parallel.make_mesh(devices)
    learner = training.make_learner(config, axis_name=parallel.AXIS, num_shards=len(devices))
    ts = jax.jit(jax.vmap(learner.init))(jax.random.PRNGKey(0)[None])
    ts = parallel.shard_state(ts, mesh)
    t0 = time.perf_counter()
    run = parallel.sharded_run(learner, mesh, iterations, ts).lower(ts).compile()
    compile_s = time.perf_counter() - t0
    (ts, _), _ = _timed(run, ts)
    (ts, _), run_s = _timed(run, ts)
    return {"devices": len(devices), "compile_s": compile_s, "run_s": run_s,
            "env_steps_per_s": iterations * config.batch_size / run_s}


def measure_rollout_only(config: PPOConfig, learner, ts, iterations: int) -> dict:
    from door_rl.envs.wrappers import make_batched
    from door_rl.training import kept

    batched = make_batched(learner.vec_env.env, config.num_envs)
    step, refresh = batched.step, batched.refresh

    def collect_many(params, stats, env_state, key):
        vec = learner.vec_env
        _, act = kept.policy_actions(config, params, stats, vec.observation_size, vec.action_size, log_prob=True)

        def one(carry, k):
            s, tr = rollout.collect(step, act, refresh(carry), k, config.unroll_length)  # refreshed as in training
            return s, jnp.mean(tr.reward)

        return jax.lax.scan(one, env_state, jax.random.split(key, iterations))

    fn = jax.jit(collect_many)
    args = (ts.params, ts.obs_stats, ts.env_state, jax.random.PRNGKey(1))
    t0 = time.perf_counter()
    fn = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    _timed(fn, *args)
    _, run_s = _timed(fn, *args)
    return {"compile_s": compile_s, "run_s": run_s, "env_steps_per_s": iterations * config.batch_size / run_s}


def measure_brax(config: PPOConfig, iterations: int) -> dict:
    compat.ensure_brax_compat()
    from brax.training.agents.ppo import networks as brax_networks
    from brax.training.agents.ppo import train as brax_ppo

    env = training.make_env(config)
    activation = {"tanh": jax.nn.tanh, "relu": jax.nn.relu, "silu": jax.nn.silu, "elu": jax.nn.elu}[config.activation]
    factory = functools.partial(brax_networks.make_ppo_networks, policy_hidden_layer_sizes=config.policy_hidden,
                                value_hidden_layer_sizes=config.value_hidden, activation=activation)
    progress = []
    t0 = time.perf_counter()
    brax_ppo.train(
        # BRAX_EPOCHS training epochs of `iterations` steps each, with an eval before and after each;
        # brax times an epoch including any compilation in it, and on the CPU its first two epochs
        # were both slow by a factor of ~300 (compiling), so the last epoch's sps is the
        # steady-state number.
        environment=env, num_timesteps=BRAX_EPOCHS * iterations * config.batch_size, episode_length=env.config.episode_length,
        num_envs=config.num_envs, batch_size=config.num_envs // config.num_minibatches,
        num_minibatches=config.num_minibatches, unroll_length=config.unroll_length,
        num_updates_per_batch=config.update_epochs, learning_rate=config.learning_rate, discounting=config.gamma,
        gae_lambda=config.gae_lambda, clipping_epsilon=config.clip_eps, entropy_cost=config.entropy_coef,
        normalize_observations=config.normalize_observations, max_grad_norm=config.max_grad_norm, num_evals=BRAX_EPOCHS + 1,
        num_eval_envs=128, network_factory=factory, seed=0,
        progress_fn=lambda step, m: progress.append((step, time.perf_counter(), dict(m))),
    )
    wall = time.perf_counter() - t0
    sps = [float(m["training/sps"]) for _, _, m in progress if "training/sps" in m]
    return {"wall_s_incl_compile": wall, "env_steps_per_s": sps[-1] if len(sps) >= 2 else None,
            "sps_per_epoch": sps, "num_timesteps": BRAX_EPOCHS * iterations * config.batch_size}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="DoorReach")
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--unroll-length", type=int, default=32)
    p.add_argument("--num-minibatches", type=int, default=32)
    p.add_argument("--update-epochs", type=int, default=4)
    p.add_argument("--iterations", type=int, default=20, help="timed training iterations")
    p.add_argument("--hidden", default="256,256", help="policy and value hidden widths")
    p.add_argument("--skip-brax", action="store_true")
    p.add_argument("--sharded-devices", type=int, default=1,
                   help="also time the data-parallel path on this many devices (0: skip)")
    p.add_argument("--out", default="train_throughput.json")
    args = p.parse_args()
    hidden = tuple(int(w) for w in args.hidden.split(","))
    config = PPOConfig(env_name=args.env, num_envs=args.num_envs, unroll_length=args.unroll_length,
                       num_minibatches=args.num_minibatches, update_epochs=args.update_epochs,
                       total_env_steps=args.iterations * args.num_envs * args.unroll_length, policy_hidden=hidden,
                       value_hidden=hidden)
    device = jax.devices()[0]
    result = {"meta": {"device": device.device_kind, "platform": device.platform, "jax": jax.__version__,
                       "python": platform.python_version(), "date": records.today()},
              "config": config.to_dict(), "iterations": args.iterations}
    print(f"device: {device.device_kind}; {args.env}, {args.num_envs} worlds x {args.unroll_length} steps, "
          f"{args.num_minibatches} minibatches x {args.update_epochs} epochs, hidden {hidden}")

    def save():
        records.write_json(args.out, result)

    ours = measure_ours(config, args.iterations)
    learner, ts = ours.pop("learner"), ours.pop("state")
    result["ours"] = ours
    save()
    print(f"ours:         {ours['env_steps_per_s']:>12,.0f} env steps/s  (compile {ours['compile_s']:.1f} s)", flush=True)
    roll = measure_rollout_only(config, learner, ts, args.iterations)
    result["rollout_only"] = roll
    result["ours_over_rollout"] = ours["env_steps_per_s"] / roll["env_steps_per_s"]
    save()
    print(f"rollout only: {roll['env_steps_per_s']:>12,.0f} env steps/s  -> training / rollout = "
          f"{result['ours_over_rollout']:.2f}", flush=True)
    if args.sharded_devices:
        del learner, ts
        sh = measure_sharded(config, args.iterations, args.sharded_devices)
        result["sharded"] = sh
        result["sharded_over_plain"] = sh["env_steps_per_s"] / ours["env_steps_per_s"]
        save()
        print(f"sharded ({sh['devices']} device(s)): {sh['env_steps_per_s']:>10,.0f} env steps/s  -> sharded / plain = "
              f"{result['sharded_over_plain']:.2f} (compile {sh['compile_s']:.1f} s)", flush=True)
    if not args.skip_brax:
        b = measure_brax(config, args.iterations)
        result["brax"] = b
        if b["env_steps_per_s"]:
            result["ours_over_brax"] = ours["env_steps_per_s"] / b["env_steps_per_s"]
        save()
        print(f"brax ppo:     {b['env_steps_per_s'] or float('nan'):>12,.0f} env steps/s  (wall incl. compile "
              f"{b['wall_s_incl_compile']:.1f} s) -> ours / brax = {result.get('ours_over_brax', float('nan')):.2f}")
    save()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
