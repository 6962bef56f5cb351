"""DoorOpen's start-state curriculum (training starts along the scripted expert's plan) and its reward option.

One DoorOpen env with the curriculum on (probability 1, episodes of one step, so every step
restarts every world) and the auto-reset wrapper's jitted reset, refresh and step are shared by
the module: the curriculum is edited in `state.info` between steps, as a schedule would, without
recompiling, and takes effect at the next refresh of the starts (`EnvConfig.reset_refresh` =
"iteration", the default; a learner refreshes once per iteration).
"""

import functools
import math
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl import envs, expert, training
from door_rl.envs import curriculum as start_states
from door_rl.envs.config import EXPERT_PLAN_DURATION_S, EnvConfig
from door_rl.envs.wrappers import make_batched
from door_rl.training.evaluate import make_evaluator

NUM_WORLDS = 4
# One plan time per world: fingers closed at the handle, half way through the turn, turned, door open ~40 deg.
PLAN_TIMES = np.array([3.7, 4.4, 5.0, 7.0], np.float32)


class Compiled:
    def __init__(self):
        self.env = envs.make("DoorOpen", impl="warp", max_worlds=NUM_WORLDS, episode_length=1,
                             expert_start_probability=1.0, stages_done_when_door_open=True)
        batched = make_batched(self.env, NUM_WORLDS)
        assert batched.wrapper.reset_refresh == "iteration"
        self.wrapped_reset, self.wrapped_step = jax.jit(batched.reset), jax.jit(batched.step)
        self.wrapped_refresh = jax.jit(batched.refresh)
        self.normal_reset = jax.jit(jax.vmap(self.env.reset))  # what evaluation uses
        self.zeros = jnp.zeros((NUM_WORLDS, self.env.action_size))

    def restart(self, state, probability, times=None):
        """One step (every episode ends) with the curriculum set to `probability` (and per-world
        `times`), the starts refreshed after the edit (as the next training iteration would)."""
        c = state.info["start_curriculum"].replace(probability=jnp.full(NUM_WORLDS, probability, jnp.float32))
        if times is not None:
            c = c.replace(plan_time_s=jnp.stack([jnp.asarray(times)] * 2, axis=-1))
        edited = self.wrapped_refresh(state.replace(info={**state.info, "start_curriculum": c}))
        return self.wrapped_step(edited, self.zeros)


def fresh_keys(state):
    """The keys the wrapper's next refresh of the starts gives `env.reset_with` (EpisodeAutoReset._fresh)."""
    return jax.vmap(lambda r: jax.random.split(r)[1])(state.info["reset_rng"])


@pytest.fixture(scope="module")
def cur():
    return Compiled()


@pytest.fixture(scope="module")
def first(cur):
    return cur.wrapped_reset(jax.random.PRNGKey(2))


@pytest.fixture(scope="module")
def placed(cur, first):
    return cur.restart(first, 1.0, PLAN_TIMES)


def test_training_reset_starts_on_the_plan(cur, first):
    # The wrapper's reset uses the config's curriculum (probability 1, times 3.0-7.6 s).
    np.testing.assert_array_equal(np.asarray(first.info["expert_start"]), 1.0)
    np.testing.assert_allclose(np.asarray(first.info["start_curriculum"].plan_time_s), [[3.0, 7.6]] * NUM_WORLDS,
                               rtol=1e-6)
    assert np.all(np.asarray(first.metrics["reward/distance"]) < 0.01)  # at most the last 7 mm of the approach


def test_probability_one_starts_on_the_expert_path(cur, placed):
    env, s = cur.env, placed
    np.testing.assert_array_equal(np.asarray(s.info["truncation"]), 1.0)  # every world restarted
    np.testing.assert_array_equal(np.asarray(s.info["expert_start"]), 1.0)
    # The fingers are closed on the lever at the grasp point in every world, the arm clear of the panel.
    assert np.all(np.asarray(s.info["fingers_closed"]))
    to_handle = np.asarray(s.obs)[:, env.obs_layout.slices["gripper_to_target"]]
    assert np.all(np.linalg.norm(to_handle, axis=-1) < 0.002)
    assert not np.any(np.asarray(s.info["collision"]))
    # Handle and door where the plan has them at that time (the handle turned 45 deg by 5 s).
    handle, door, _ = start_states.plan_angles(jnp.asarray(PLAN_TIMES))
    qpos = np.asarray(s.pipeline_state.qpos)
    np.testing.assert_allclose(qpos[:, env.handle_qpos], handle, atol=1e-5)
    np.testing.assert_allclose(qpos[:, env.door_qpos], door, atol=1e-5)
    assert math.degrees(qpos[2, env.handle_qpos]) == pytest.approx(45.0, abs=1e-3)
    assert 30.0 < math.degrees(qpos[3, env.door_qpos]) < 50.0
    # The progress potential: grasped (0.2), turned while grasped (0.3 x turn / 30 deg), swung (0.5).
    turned = np.clip(handle / env.latch.unlatch_angle_rad, 0.0, 1.0)
    phi = 0.2 + 0.3 * turned + 0.5 * np.clip(door / env.config.door_target_rad, 0.0, 1.0)
    np.testing.assert_allclose(np.asarray(s.info["progress"]), phi, atol=1e-5)
    # The arm's joint targets are the placed joints (the policy's increments start from there).
    np.testing.assert_allclose(np.asarray(s.info["q_target"]), qpos[:, env.arm_qpos], atol=1e-6)
    # The base follows the door: it has moved only in the world whose door is open.
    base_moved = np.linalg.norm(qpos[:, env.base_qpos[:2]], axis=-1)
    assert np.all(base_moved[:3] < 1e-6) and base_moved[3] > 0.05


def _same_values(a, b, rtol, atol, err_msg=""):
    a, b = np.asarray(a), np.asarray(b)
    if np.issubdtype(a.dtype, np.floating):
        np.testing.assert_allclose(a, b, rtol=rtol, atol=atol, err_msg=err_msg)
    else:
        np.testing.assert_array_equal(a, b, err_msg=err_msg)


def test_probability_zero_is_the_normal_reset_and_needs_no_recompile(cur, placed, monkeypatch):
    env = cur.env
    # The `placed` fixture ran the jitted refresh and step with probability 1; with 0 they must be
    # those compiled programs again. They call env.step and env.reset_with only while jax traces
    # them (a Python side effect), and jax.monitoring reports every trace and backend compile.
    traced, events = [], []

    def counted(name, fn):
        def call(*args, **kwargs):
            traced.append(name)
            return fn(*args, **kwargs)
        return call

    for name in ("step", "reset_with"):
        monkeypatch.setattr(env, name, counted(name, getattr(env, name)))

    def listener(event, duration_s, **kwargs):
        if event in ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/backend_compile_duration"):
            events.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        s = cur.restart(placed, 0.0)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
        monkeypatch.undo()
    assert traced == [] and events == [], (traced, events)
    normal = cur.normal_reset(fresh_keys(placed))
    np.testing.assert_array_equal(np.asarray(s.info["expert_start"]), 0.0)
    # Two compiled programs: the same values to float32 rounding (a few ulp; which digits round
    # which way depends on XLA's optimisation level, level 0 in this suite), integers exactly.
    same = functools.partial(_same_values, rtol=5e-7, atol=1e-7)
    same(s.obs, normal.obs)
    for field in env.physics_checkpoint(normal.pipeline_state):
        same(getattr(s.pipeline_state, field), getattr(normal.pipeline_state, field), err_msg=field)
    for key in normal.info:  # the wrapper's own keys (steps, truncation, ...) aside
        jax.tree_util.tree_map(same, s.info[key], normal.info[key])
    assert "expert_start" not in normal.info
    # A normal start is parked far from the handle with the gripper open.
    assert np.all(np.asarray(normal.metrics["reward/distance"]) > 0.1)
    assert not np.any(np.asarray(normal.info["fingers_closed"]))


def test_evaluation_always_starts_normally(cur, monkeypatch):
    # The evaluator of the curriculum env (probability 1) resets with `env.reset`, which asks
    # for no curriculum; the test above shows that start is the normal one.
    env = cur.env
    curricula = []
    original = env.reset_with

    def recording(rng, randomization, curriculum=None):
        curricula.append(curriculum)
        return original(rng, randomization, curriculum)

    monkeypatch.setattr(env, "reset_with", recording)
    zero_policy = lambda params, stats, obs: jnp.zeros((obs.shape[0], env.action_size))
    evaluate = make_evaluator(env, zero_policy, NUM_WORLDS, episode_length=1)
    shapes = jax.eval_shape(evaluate, {}, {}, jax.random.PRNGKey(4))  # traced, not compiled
    assert shapes["success"].shape == (NUM_WORLDS,)
    assert curricula == [None]


def test_stages_count_as_done_once_the_door_is_off_the_latch(cur, placed):
    # The world with the door open ~40 deg, with the grasp lost: with `stages_done_when_door_open`
    # its potential keeps the grasp and turn stages; without, it loses them (0.5).
    env = cur.env
    plain = envs.make("DoorOpen", impl="warp", max_worlds=1)
    qpos = placed.pipeline_state.qpos

    def progress(e, world):
        # The world's own arrays that DoorOpen's reward terms read (its joint angles, and for the
        # grasp test and `off_axis_turn` the command and the poses of the lever and the hand).
        ps = placed.pipeline_state
        data = types.SimpleNamespace(**{k: getattr(ps, k)[world]
                                        for k in ("qpos", "ctrl", "geom_xpos", "geom_xmat", "site_xpos", "xmat")})
        info = {k: v[world] for k, v in placed.info.items() if k in ("achieved_goal", "desired_goal", "q_target", "progress",
                                                                     "collision")}
        info["fingers_closed"] = jnp.asarray(False)
        return float(e._reward_terms(data, info, jnp.zeros(env.action_size), info["q_target"])["progress"])

    swung = float(qpos[3, env.door_qpos]) / env.config.door_target_rad
    assert progress(env, 3) == pytest.approx(0.5 + 0.5 * swung, abs=1e-5)
    assert progress(plain, 3) == pytest.approx(0.5 * swung, abs=1e-5)
    # On the latch (door closed, handle turned) the two agree: the grasp counts only while it holds.
    assert progress(env, 2) == pytest.approx(0.0, abs=1e-6)
    assert progress(plain, 2) == pytest.approx(0.0, abs=1e-6)


def test_bad_curriculum_settings_are_clear_errors():
    assert EXPERT_PLAN_DURATION_S == pytest.approx(expert.ExpertConfig().duration_s)
    with pytest.raises(ValueError, match="EnvConfig.expert_start_probability"):
        EnvConfig(expert_start_probability=1.5)
    with pytest.raises(ValueError, match="EnvConfig.expert_start_time_s"):
        EnvConfig(expert_start_time_s=(5.0, 4.0))
    with pytest.raises(ValueError, match="EnvConfig.expert_start_time_s"):
        EnvConfig(expert_start_time_s=(3.0, 12.0))
    with pytest.raises(ValueError, match="DoorOpen only"):
        envs.make("DoorReach", expert_start_probability=0.5)
    # Without the option there is no curriculum (and none of it is compiled).
    assert envs.make("DoorOpen", max_worlds=1).start_curriculum is None
