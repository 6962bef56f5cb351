"""Domain randomisation of what the robot reads and how late it acts (EnvConfig.obs_*,
act_latency_steps): the policy's observation is delayed and noisy, its command acts a step late,
the physics is the true one (impl="warp", 4 DoorReach worlds)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl import envs
from door_rl.envs.config import EnvConfig, RewardScales

NUM_WORLDS = 4
PERTURBED = dict(obs_latency_steps=1, act_latency_steps=1, obs_target_noise_std_m=0.005, obs_target_error_std_m=0.01,
                 obs_joint_pos_noise_std_rad=0.002, obs_joint_vel_noise_std_rad_s=0.02)


ACTIONS = [jax.random.uniform(jax.random.PRNGKey(i), (NUM_WORLDS, 7), minval=-1.0, maxval=1.0) for i in range(3)]
HOLD = np.zeros((NUM_WORLDS, 7), np.float32)
HOLD[:, 6] = 1.0  # joint targets kept, the gripper open as at the start


_COMPILED = {}


def rollout(env, actions):
    # One pair of jitted functions per env: a new jax.jit of the same env would trace and compile
    # it again (and MuJoCo Warp's FFI calls get new ids per trace, so no compile cache helps).
    if id(env) not in _COMPILED:
        _COMPILED[id(env)] = env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
    _, reset, step = _COMPILED[id(env)]
    s = reset(jax.random.split(jax.random.PRNGKey(3), NUM_WORLDS))
    states = [s]
    for a in actions:
        s = step(s, a)
        states.append(s)
    return states


@pytest.fixture(scope="module")
def runs():
    exact = envs.make("DoorReach", impl="warp", episode_length=5)
    noisy = envs.make("DoorReach", config=EnvConfig(episode_length=5, **PERTURBED),
                      reward_scales=RewardScales(action_rate=jnp.asarray(0.5)))
    # The exact env is sent what the late servos of the perturbed one act on.
    return exact, rollout(exact, [HOLD] + ACTIONS[:-1]), noisy, rollout(noisy, ACTIONS)


@pytest.fixture(scope="module")
def prompt(runs):
    """The exact env sent the commands themselves (what a world with latency 0 sees)."""
    return rollout(runs[0], ACTIONS)


def test_commands_act_a_step_late_on_the_true_physics(runs):
    _, exact, _, noisy = runs
    for e, n in zip(exact, noisy):
        np.testing.assert_array_equal(np.asarray(e.pipeline_state.qpos), np.asarray(n.pipeline_state.qpos))
        np.testing.assert_array_equal(np.asarray(e.metrics["reward/distance"]), np.asarray(n.metrics["reward/distance"]))


def test_latency_and_noise_on_what_the_policy_reads(runs):
    env, exact, _, noisy = runs
    s = env.obs_layout.slices
    # One step of latency: the first step reports the start, step t + 1 the state of step t.
    np.testing.assert_array_equal(np.asarray(noisy[1].obs), np.asarray(noisy[0].obs))
    for t in (1, 2):
        late, truth = np.asarray(noisy[t + 1].obs), np.asarray(exact[t].obs)
        for name in ("ee_pos", "ee_rot6", "gripper_opening"):  # exact readings
            np.testing.assert_allclose(late[:, s[name]], truth[:, s[name]], atol=1e-6)
        # The target reading: the episode's error (std 1 cm) plus noise (std 5 mm), per axis.
        err = late[:, s["gripper_to_target"]] - truth[:, s["gripper_to_target"]]
        assert 1e-4 < np.abs(err).max() < 0.08
        dq = late[:, s["joint_pos_normalized"]] - truth[:, s["joint_pos_normalized"]]
        assert 0 < np.abs(dq).max() < 0.05
    offsets = np.asarray(noisy[0].info["target_offset"])
    np.testing.assert_array_equal(offsets, np.asarray(noisy[-1].info["target_offset"]))  # once per episode
    assert len({tuple(o) for o in offsets.round(6)}) == NUM_WORLDS  # and per world
    assert "obs_rng" not in exact[0].info and "obs_history" not in exact[0].info  # off: nothing traced


def test_bad_values_name_the_field_and_range():
    with pytest.raises(ValueError, match=r"obs_latency_steps must be an integer in \[0, 3\]"):
        EnvConfig(obs_latency_steps=4)
    with pytest.raises(ValueError, match="obs_target_noise_std_m"):
        EnvConfig(obs_target_noise_std_m=0.5)


def test_action_rate_penalty_on_door_reach(runs):
    """With a weight, DoorReach pays ||a_t - a_(t-1)||² of what the policy sent, and the goal
    record carries it so a relabelled reward equals the env's own."""
    exact, exact_states, env, states = runs
    assert "reward/action_rate" not in exact_states[1].metrics  # no weight: the terms as before
    prev = np.zeros((NUM_WORLDS, 7), np.float32)
    for t, a in enumerate(ACTIONS):
        a = np.asarray(a)
        np.testing.assert_allclose(np.asarray(states[t + 1].metrics["reward/action_rate"]),
                                   ((a - prev) ** 2).sum(-1), rtol=1e-5)
        prev = a
        record = jax.vmap(env.goal_record)(states[t], states[t + 1])
        again = jax.vmap(env.compute_reward)(record["achieved_goal"], record["desired_goal"], record)
        np.testing.assert_allclose(np.asarray(again), np.asarray(states[t + 1].reward), rtol=1e-5, atol=1e-6)


def test_a_random_latency_is_drawn_per_episode_and_delays_by_that_many_steps(prompt):
    env = envs.make("DoorReach", config=EnvConfig(episode_length=5, obs_latency_steps=1, obs_latency_random=True))
    exact, late = prompt, rollout(env, ACTIONS)
    d = np.asarray(late[0].info["obs_latency"])
    assert set(d.tolist()) == {0, 1}, d  # both in these 4 worlds (the draw is fixed by the key)
    np.testing.assert_array_equal(np.asarray(late[-1].info["obs_latency"]), d)  # kept for the episode
    for t in (1, 2, 3):
        obs, now, before = (np.asarray(x) for x in (late[t].obs, exact[t].obs, exact[t - 1].obs))
        np.testing.assert_allclose(obs[d == 0], now[d == 0], atol=1e-6)
        np.testing.assert_allclose(obs[d == 1], before[d == 1], atol=1e-6)
    with pytest.raises(ValueError, match="obs_latency_random must be true or false"):
        EnvConfig(obs_latency_random=1)


def test_a_random_action_latency_is_drawn_per_episode(runs, prompt):
    """act_latency_random: a world whose draw is 0 moves as the exact env sent the same
    commands, a world whose draw is 1 as the exact env sent them a step late."""
    late_exact, prompt_exact = runs[1], prompt
    env = envs.make("DoorReach", config=EnvConfig(episode_length=5, act_latency_steps=1, act_latency_random=True))
    late = rollout(env, ACTIONS)
    d = np.asarray(late[0].info["act_latency"])
    assert set(d.tolist()) == {0, 1}, d  # both in these 4 worlds (the draw is fixed by the key)
    np.testing.assert_array_equal(np.asarray(late[-1].info["act_latency"]), d)  # kept for the episode
    for t in range(1, len(late)):
        qpos = np.asarray(late[t].pipeline_state.qpos)
        np.testing.assert_allclose(qpos[d == 0], np.asarray(prompt_exact[t].pipeline_state.qpos)[d == 0], atol=1e-6)
        np.testing.assert_allclose(qpos[d == 1], np.asarray(late_exact[t].pipeline_state.qpos)[d == 1], atol=1e-6)
    with pytest.raises(ValueError, match="act_latency_random must be true or false"):
        EnvConfig(act_latency_random=1)
