"""The scripted expert of the Foundation, run through DoorOpen's action interface in MJX."""

import math

import jax
import jax.numpy as jnp
import numpy as np

from door_rl import envs, expert
from door_rl.envs import scripted

NUM_WORLDS = 64


def test_scripted_expert_opens_90_percent_of_64_mjx_worlds():
    # A quicker schedule than the CPU default (the MJX episode is 350 control steps).
    cfg = expert.ExpertConfig(reach_s=2.0, approach_s=0.8, close_s=0.4, turn_s=0.8, swing_s=2.6, hold_s=0.4)
    env = envs.make("DoorOpen", impl="warp", terminate_on_success=False, max_worlds=NUM_WORLDS)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(5), NUM_WORLDS))
    plans = jax.jit(jax.vmap(lambda d: scripted.plan(env, d, cfg)))(state.pipeline_state)
    n_steps = int(math.ceil(cfg.duration_s / env.dt))

    def body(st, k):
        a = jax.vmap(lambda p, s: scripted.action(env, p, k * env.dt, s, cfg))(plans, st)
        st = jax.vmap(env.step)(st, a)
        return st, st.metrics["reward/success"]

    final, success = jax.jit(lambda st: jax.lax.scan(body, st, jnp.arange(n_steps)))(state)
    door_deg = np.degrees(np.asarray(final.pipeline_state.qpos[:, env.door_qpos]))
    rate = float(np.mean(door_deg >= 60.0))
    assert rate >= 0.9, f"expert success {rate:.0%} in MJX; final door angles {np.round(door_deg, 1)}"
    assert np.all(np.asarray(plans.pregrasp_ok))
    # The env's own success flag agrees with the door angle at the end.
    np.testing.assert_array_equal(np.asarray(success[-1]) > 0.5, door_deg >= 60.0)
    # Both hinge sides were in the batch.
    right_hinged = np.asarray(state.info["door_params"]["right_hinged"])
    assert 0 < right_hinged.sum() < NUM_WORLDS
