"""`EnvConfig.reset_refresh`: the auto-reset's next starts precomputed once per training iteration
("iteration") or computed at every step ("step", the behaviour of saved runs, bit for bit).

PointReach (no physics, compiles in seconds) carries most checks; one DoorReach env (impl="warp",
4 worlds, the config of tests/test_envs.py's, so the session's compilation cache can share its
reset and step) shows a finished world continuing from exactly its cached start and a refresh
drawing a new door.
"""

import json
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl import envs
from door_rl.algos import on_policy, ppo
from door_rl.algos.config import PPOConfig
from door_rl.envs.config import EnvConfig
from door_rl.envs.wrappers import make_batched
from door_rl.training import env_spec, loop, run_dir

ROOT = Path(__file__).resolve().parent.parent
NUM_WORLDS = 4


def point(mode):
    return envs.make("PointReach", episode_length=3, terminate_on_success=False, reset_refresh=mode)


def actions(i, size):
    return jax.random.uniform(jax.random.PRNGKey(100 + i), (NUM_WORLDS, size), minval=-1, maxval=1)


@pytest.fixture(scope="module")
def point_step():
    b = make_batched(point("step"), NUM_WORLDS)
    return b, jax.jit(b.reset), jax.jit(b.step)


@pytest.fixture(scope="module")
def point_iteration():
    b = make_batched(point("iteration"), NUM_WORLDS, episode_length=2)
    return b, jax.jit(b.reset), jax.jit(b.step), jax.jit(b.refresh)


def test_the_option_is_checked_and_new_configs_refresh_per_iteration():
    assert EnvConfig().reset_refresh == "iteration"
    with pytest.raises(ValueError, match=r"EnvConfig.reset_refresh must be one of \('iteration', 'step'\)"):
        EnvConfig(reset_refresh="episode")
    with pytest.raises(ValueError, match="reset_refresh"):
        make_batched(point("step"), 2, reset_refresh="never")


# The 7-step trajectory below, recorded with the wrapper as it was before `reset_refresh` existed
# (commit 2dfe607): PointReach, 4 worlds, episodes of 3 steps (two auto-resets per world), key 3,
# actions uniform from keys 100..106.
RECORDED_OBS = [
    [-0.40134409070014954, -0.1401095688343048, 0.3544617295265198, 0.7137393951416016, 0.30922117829322815,
     -0.31460040807724],
    [0.0537247434258461, -0.023953711614012718, -0.2920371890068054, 0.025579236447811127, 0.19494310021400452,
     -0.10249477624893188],
    [0.4208834171295166, -0.4038016200065613, -0.1357642114162445, -0.11506736278533936, 0.4116223454475403,
     -0.03284493088722229],
    [0.3950961232185364, 0.03759162500500679, 0.4479035437107086, 0.0009061694145202637, 0.0670216828584671,
     -0.12523260712623596]]
RECORDED_RESET_RNG = [[2010313990, 928668099], [7439003, 2115781468], [1486945956, 2628965763],
                      [3914760960, 2794865481]]
RECORDED_RETURN = [-0.8438831567764282, -0.22559551894664764, -0.4324662387371063, -0.1443452537059784]


def test_step_refresh_is_the_old_auto_reset_bit_for_bit(point_step):
    b, reset, step = point_step
    s = reset(jax.random.PRNGKey(3))
    assert "next_start" not in s.info
    refresh = jax.jit(b.refresh)
    for i in range(7):
        before = s
        s = step(refresh(s), actions(i, 3))  # refresh is the identity here
        if i in (2, 5):  # every world finished: it continues from a fresh reset of its key, computed now
            fresh = jax.vmap(b.wrapper._fresh, in_axes=(0, 0))(before.info["reset_rng"], before.info["randomization"])
            np.testing.assert_array_equal(np.asarray(s.obs), np.asarray(fresh.obs))
            np.testing.assert_array_equal(np.asarray(s.info["reset_rng"]), np.asarray(fresh.info["reset_rng"]))
    np.testing.assert_array_equal(np.asarray(s.obs), np.asarray(RECORDED_OBS, np.float32))
    np.testing.assert_array_equal(np.asarray(s.info["reset_rng"]), np.asarray(RECORDED_RESET_RNG, np.uint32))
    # A sum over the episode's steps: its last bit depends on XLA's optimisation level (recorded at
    # the default; this suite compiles at level 0), so to float32 rounding.
    np.testing.assert_allclose(np.asarray(s.metrics["episode_return"]), np.asarray(RECORDED_RETURN, np.float32),
                               rtol=5e-7, atol=0)


def test_iteration_refresh_reuses_one_start_within_an_unroll_and_redraws_it(point_iteration):
    b, reset, step, refresh = point_iteration
    s0 = reset(jax.random.PRNGKey(3))
    cached = s0.info["next_start"]
    # The first start is the one "step" would give (same key).
    np.testing.assert_array_equal(np.asarray(s0.obs), np.asarray(jax.jit(make_batched(point("step"), NUM_WORLDS).reset)(
        jax.random.PRNGKey(3)).obs))
    s = s0
    starts = []
    for i in range(4):  # episodes of 2 steps: every world finishes twice without a refresh
        s = step(s, actions(i, 3))
        if i % 2:
            starts.append(np.asarray(s.obs))
            np.testing.assert_array_equal(np.asarray(s.info["truncation"]), 1.0)
            np.testing.assert_array_equal(np.asarray(s.obs), np.asarray(cached["obs"]))
            np.testing.assert_array_equal(np.asarray(s.pipeline_state.pos), np.asarray(cached["physics"]["pos"]))
            np.testing.assert_array_equal(np.asarray(s.info["desired_goal"]), np.asarray(cached["info"]["desired_goal"]))
    np.testing.assert_array_equal(starts[0], starts[1])  # the documented price
    np.testing.assert_array_equal(np.asarray(s.info["reset_rng"]), np.asarray(s0.info["reset_rng"]))  # no draw per step
    r = refresh(s)
    assert not np.any(np.all(np.isclose(np.asarray(r.info["next_start"]["obs"]), np.asarray(cached["obs"])), axis=-1))
    assert not np.any(np.all(np.asarray(r.info["reset_rng"]) == np.asarray(s.info["reset_rng"]), axis=-1))
    # The running episode is untouched, and a refresh draws with the key a "step" reset would use.
    np.testing.assert_array_equal(np.asarray(r.obs), np.asarray(s.obs))
    fresh = jax.vmap(b.wrapper._fresh)(s.info["reset_rng"], s.info["randomization"])
    np.testing.assert_array_equal(np.asarray(r.info["next_start"]["obs"]), np.asarray(fresh.obs))


@pytest.fixture(scope="module")
def reach():
    env = envs.make("DoorReach", impl="warp", episode_length=3)
    b = make_batched(env, NUM_WORLDS, episode_length=2)
    return env, b, jax.jit(b.reset), jax.jit(b.step), jax.jit(b.refresh)


def test_a_finished_door_world_continues_from_exactly_its_cached_start(reach):
    env, b, reset, step, refresh = reach
    assert b.wrapper.reset_refresh == "iteration"
    s0 = reset(jax.random.PRNGKey(11))
    cached = s0.info["next_start"]
    a = jnp.zeros((NUM_WORLDS, env.action_size))
    s2 = step(step(s0, a), a)
    np.testing.assert_array_equal(np.asarray(s2.done), 1.0)
    np.testing.assert_array_equal(np.asarray(s2.obs), np.asarray(cached["obs"]))
    for field, value in cached["physics"].items():
        np.testing.assert_array_equal(np.asarray(getattr(s2.pipeline_state, field)), np.asarray(value), err_msg=field)
    for key, value in cached["info"].items():
        jax.tree_util.tree_map(np.testing.assert_array_equal, s2.info[key], value)
    # The derived physics (recomputed by forward after the selection) is the fresh reset's: the
    # observation read from it again is the cached one.
    np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(env.observe_for_policy))(s2.pipeline_state, s2.info)),
                               np.asarray(cached["obs"]), atol=1e-6)
    # A refresh draws a new door for every world (the door root's placement differs).
    r = refresh(s2)
    m_old = np.asarray(cached["physics"]["mocap_pos"][:, 0])
    m_new = np.asarray(r.info["next_start"]["physics"]["mocap_pos"][:, 0])
    assert not np.any(np.all(np.isclose(m_old, m_new), axis=-1))
    assert not np.any(np.isclose(np.asarray(r.info["next_start"]["info"]["door_params"]["door_width_m"]),
                                 np.asarray(cached["info"]["door_params"]["door_width_m"])))


def test_the_learner_refreshes_once_per_iteration_before_its_rollout():
    config = PPOConfig(env_name="PointReach", num_envs=NUM_WORLDS, unroll_length=3, num_minibatches=1,
                       update_epochs=1, total_env_steps=NUM_WORLDS * 3 * 2, policy_hidden=(8,), value_hidden=(8,),
                       env_overrides=(("episode_length", 2),))
    vec = env_spec.vec_env(env_spec.make_env(config), config.num_envs)
    events = []

    def note(name):
        jax.debug.callback(lambda: events.append(name), ordered=True)

    def refresh(state):
        note("refresh")
        return vec.refresh(state)

    def step(state, action):
        note("step")
        return vec.step(state, action)

    learner = on_policy.make_learner(config, vec._replace(refresh=refresh, step=step), ppo.algorithm(config))
    ts = learner.init(jax.random.PRNGKey(0))
    ts, _ = jax.jit(lambda t: learner.iterate(t, 2))(ts)
    jax.effects_barrier()
    assert events == ["refresh", "step", "step", "step"] * 2
    # The real refresh ran: the worlds' keys advanced once per iteration (once at reset, twice since).
    first = learner.init(jax.random.PRNGKey(0)).env_state
    assert not np.any(np.all(np.asarray(ts.env_state.info["reset_rng"]) == np.asarray(first.info["reset_rng"]), -1))


@pytest.mark.parametrize("kept", ["door_reach_ppo", "door_open_ppo_world_frame"])
def test_a_saved_run_without_the_field_loads_with_step_refresh(kept, tmp_path):
    run = tmp_path / kept
    run.mkdir()
    shutil.copy(ROOT / "trained" / kept / "config.json", run / "config.json")
    record = json.loads((run / "config.json").read_text())
    assert "reset_refresh" not in record["env"]["config"]  # the format this is about
    config, run_config = run_dir.load_configs(run)
    assert dict(config.env_overrides)["reset_refresh"] == "step"
    assert envs.default_config(config.env_name, **dict(config.env_overrides)).reset_refresh == "step"
    # Its checkpoints' config hash is the one it was saved with (the filled field hashes as absent).
    saved = config.replace(env_overrides={k: v for k, v in dict(config.env_overrides).items() if k != "reset_refresh"})
    assert run_dir.config_hash(config, run_config) == run_dir.config_hash(saved, run_config)
    # A config.json that names the option keeps it.
    record["env"]["config"]["reset_refresh"] = "iteration"
    (run / "config.json").write_text(json.dumps(record))
    assert "reset_refresh" not in dict(run_dir.load_configs(run)[0].env_overrides)
