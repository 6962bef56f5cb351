"""Does the DoorOpen reward rank the openings we want above those we do not? Episode returns of
three behaviours under the strict success rule, with the default reward weights and with the
robot run's (experiments/ppo_door_open_robot.json: door_overspeed 1, grasp_overspeed 1,
action_rate 0.01): the scripted §2.4 expert (world frame), the old kept policy
(trained/door_open_ppo_world_frame, in its own frame: fast, colliding, bang-bang), and holding still (zero
actions). A learner maximises the return, so unless the expert's return is the highest, the
training run would be asked for the wrong thing. CPU, impl="warp", one episode per world; the
return stops accumulating at the episode's end (success under the strict rule ends it).

    python experiments/reward_check.py --worlds 8 --out docs/data/reward_check.json
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from door_rl import envs
from door_rl.envs import scripted
from door_rl.expert import plan as expert
from door_rl.io import records
from door_rl.training import env_spec, kept, run_dir

ROBOT_WEIGHTS = {"door_overspeed": 1.0, "grasp_overspeed": 1.0, "action_rate": 0.01}
OLD_POLICY = "trained/door_open_ppo_world_frame"


def episode_returns(env, first_action, action, steps: int, key, worlds: int):
    """Per-world return until the episode's end, the per-term sums, and the strict success rate."""
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(key, worlds))
    aux = first_action(state)
    names = [n for n in state.metrics if n.startswith("reward/")]

    def body(carry, k):
        st, done, ret, terms = carry
        st = jax.vmap(env.step)(st, action(k, st, aux))
        live = 1.0 - done
        terms = {n: terms[n] + live * st.metrics[n] for n in names}
        return (st, jnp.maximum(done, st.done), ret + live * st.reward, terms), st.metrics["reward/success"]

    init = (state, jnp.zeros(worlds), jnp.zeros(worlds), {n: jnp.zeros(worlds) for n in names})
    (_, _, ret, terms), success = jax.jit(lambda c: jax.lax.scan(body, c, jnp.arange(steps)))(init)
    return (np.asarray(ret), {n.split("/", 1)[1]: float(np.mean(v)) for n, v in terms.items()},
            float(np.mean(np.asarray(success).max(0) > 0.5)))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--worlds", type=int, default=8)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default=None, help="JSON file for the table's data")
    argv = sys.argv[1:] if argv is None else argv
    a = p.parse_args(argv)
    schedule = expert.ExpertConfig()
    rows = []
    for weights, overrides in (("default", {}), ("robot run", ROBOT_WEIGHTS)):
        scales = env_spec.reward_scales("DoorOpen", tuple(overrides.items()))
        base = dict(impl="warp", max_worlds=a.worlds, success_rule="strict")
        world_env = envs.make("DoorOpen", envs.default_config("DoorOpen", **base), reward_scales=scales)
        steps = int(math.ceil(schedule.duration_s / world_env.dt)) + 10  # the expert's whole opening
        _, fields = run_dir.run_env_fields(OLD_POLICY)
        policy_env = envs.make("DoorOpen", envs.default_config("DoorOpen", **{**fields, **base}), reward_scales=scales)
        deterministic, _, _ = kept.policy_functions(OLD_POLICY, policy_env)
        plan_all = jax.jit(jax.vmap(lambda d: scripted.plan(world_env, d, schedule)))
        behaviours = {
            "scripted expert": (world_env,
                                lambda st: plan_all(st.pipeline_state),
                                lambda k, st, plans: jax.vmap(
                                    lambda p_, s: scripted.action(world_env, p_, k * world_env.dt, s, schedule))(plans, st)),
            "old kept policy": (policy_env, lambda st: None, lambda k, st, _: jax.vmap(deterministic)(st.obs)),
            "holding still": (world_env, lambda st: None,
                              lambda k, st, _: jnp.zeros((a.worlds, world_env.action_size))),
        }
        for name, (env, first, act) in behaviours.items():
            ret, terms, success = episode_returns(env, first, act, steps, jax.random.PRNGKey(a.seed), a.worlds)
            rows.append({"weights": weights, "behaviour": name, "return_mean": float(ret.mean()),
                         "return_min": float(ret.min()), "return_max": float(ret.max()), "strict_success": success,
                         "term_sums": terms})
            print(f"{weights:>9} | {name:<16} | return {ret.mean():8.1f} (min {ret.min():8.1f}, max {ret.max():8.1f}) | "
                  f"strict success {success:.2f}", flush=True)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        records.write_json(a.out, {"command": "python experiments/reward_check.py " + " ".join(argv),
                                   "date": records.today(), "worlds": a.worlds, "steps": steps, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
