"""The MJX door environments on the CPU (impl="warp", a few worlds; compiled once per session)."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl import envs
from door_rl.envs import rewards
from door_rl.envs.config import EnvConfig, Randomization, RewardScales, check_randomization
from door_rl.envs.door_env import sample_door
from door_rl.envs.wrappers import make_batched

NUM_WORLDS = 4


class Compiled:
    """One env and its jitted, vmapped functions, shared by the tests of a task."""

    def __init__(self, name):
        self.env = envs.make(name, impl="warp", episode_length=3)
        self.reset = jax.jit(jax.vmap(self.env.reset))
        self.step = jax.jit(jax.vmap(self.env.step))
        self.keys = jax.random.split(jax.random.PRNGKey(0), NUM_WORLDS)


@pytest.fixture(scope="session", params=["DoorReach", "DoorOpen"])
def task(request):
    return Compiled(request.param)


@pytest.fixture(scope="session")
def reach():
    return Compiled("DoorReach")


def random_actions(key, env):
    return jax.random.uniform(key, (NUM_WORLDS, env.action_size), minval=-1.0, maxval=1.0)


def test_jit_smoke_shapes_finite_deterministic(task):
    env = task.env
    s = task.reset(task.keys)
    assert s.obs.shape == (NUM_WORLDS, env.observation_size)
    for i in range(3):
        s = task.step(s, random_actions(jax.random.PRNGKey(i), env))
    assert s.obs.shape == (NUM_WORLDS, env.observation_size)
    assert np.all(np.isfinite(np.asarray(s.obs))) and np.all(np.isfinite(np.asarray(s.reward)))
    assert env.action_size == (10 if env.mobile_base else 7)
    # Same key, same trajectory.
    s2 = task.reset(task.keys)
    for i in range(3):
        s2 = task.step(s2, random_actions(jax.random.PRNGKey(i), env))
    np.testing.assert_array_equal(np.asarray(s.obs), np.asarray(s2.obs))


def test_observation_layout_is_named_with_units(task):
    layout = task.env.obs_layout
    described = layout.describe()
    assert sum(d["size"] for d in described) == task.env.observation_size
    assert all(d["unit"] and d["description"] for d in described)
    names = [d["name"] for d in described]
    for required in ("base_pose_in_door", "gripper_to_target", "joint_pos_normalized", "joint_vel", "gripper_opening"):
        assert required in names
    if task.env.mobile_base:
        assert "door_angle" in names and "handle_angle" in names


def test_warp_overflow_prints_are_off_and_the_options_otherwise_kept(reach):
    # The print is per world and step from inside the kernels; it flooded training logs.
    opt = reach.env.mjx_model.opt
    assert opt._impl.warn_overflow == 0
    assert opt.iterations == reach.env.mj_model.opt.iterations
    assert float(opt.timestep) == pytest.approx(reach.env.mj_model.opt.timestep)


def test_reward_terms_hand_computed(reach):
    env = reach.env
    achieved = jnp.array([0.5, 0.1, 0.9])
    desired = jnp.array([0.5, 0.1 + 0.03, 0.9 + 0.04])  # 5 cm away
    q_norm = jnp.array([0.95, 0.0, -0.2, 1.0, 0.0, -0.93])
    q_target = jnp.array([0.1, 0.2, 0.3, 0.0, 0.0, 0.0])
    prev = jnp.array([0.0, 0.25, 0.3, 0.0, 0.1, 0.0])
    info = {"fingers_closed": jnp.array(True), "collision": jnp.array(True), "q_normalized": q_norm,
            "q_target": q_target, "prev_q_target": prev}
    terms = env.goal_reward_terms(achieved, desired, info)
    assert float(terms["distance"]) == pytest.approx(0.05, abs=1e-7)
    # Joint-limit penalties: waist (0.95-0.9)/0.1 = 0.5 -> -0.25; wrist roll at the limit -> -1;
    # wrist rotate (0.93-0.9)/0.1 = 0.3 -> -0.09.
    groups = rewards.joint_limit_penalties(q_norm)
    assert float(groups["S"]) == pytest.approx(-0.25, abs=1e-6)
    assert float(groups["E2"]) == pytest.approx(-1.0, abs=1e-6)
    assert float(groups["W"]) == pytest.approx(-0.09, abs=1e-6)
    assert float(terms["action"]) == pytest.approx(-1.34, abs=1e-6)
    assert float(terms["motion"]) == pytest.approx(-(0.1 + 0.05 + 0.1), abs=1e-6)
    assert float(terms["task"]) == 0.0  # 5 cm is outside the 2 cm success radius
    assert float(terms["collision"]) == 1.0
    # Default scales: distance -1 /m, action 0.1, motion 0.05, task 10, collision 1.
    assert RewardScales().distance == -1.0 and RewardScales().task == 10.0
    expected = -1.0 * 0.05 + 0.1 * -1.34 + 0.05 * -0.25 + 10.0 * 0.0 - 1.0 * 1.0
    assert float(env.compute_reward(achieved, desired, info)) == pytest.approx(expected, abs=1e-6)
    # At the target with the fingers closed: the task bonus.
    near = env.goal_reward_terms(achieved, achieved + jnp.array([0.0, 0.0, 0.01]), info)
    assert float(near["task"]) == 1.0


def test_sparse_mode_keeps_only_task_and_collision():
    env = envs.make("DoorReach", impl="warp", sparse_reward=True)
    info = {"fingers_closed": jnp.array(True), "collision": jnp.array(False), "q_normalized": jnp.zeros(6),
            "q_target": jnp.ones(6), "prev_q_target": jnp.zeros(6)}
    far = env.compute_reward(jnp.zeros(3), jnp.ones(3), info)
    near = env.compute_reward(jnp.zeros(3), jnp.array([0.0, 0.0, 0.01]), info)
    assert float(far) == 0.0
    assert float(near) == pytest.approx(10.0)


def test_goal_interface_matches_env_with_goal_set_directly(reach):
    env = reach.env
    s = reach.reset(reach.keys)
    s = reach.step(s, random_actions(jax.random.PRNGKey(7), env))
    # Substitute goals: points near where the grippers actually got (what a relabeller uses).
    substitute = s.info["achieved_goal"] + jnp.array([0.01, -0.005, 0.0])
    relabelled_obs = jax.vmap(env.goal_observation)(s.obs, substitute)
    direct_info = dict(s.info, desired_goal=substitute)
    direct_obs = jax.jit(jax.vmap(env._observe))(s.pipeline_state, direct_info)
    np.testing.assert_allclose(np.asarray(relabelled_obs), np.asarray(direct_obs), atol=1e-6)
    # Reward: the pure function equals the env's own terms computed with that goal.
    sl = env.obs_layout.slices["joint_pos_normalized"]
    reward_info = {"fingers_closed": s.info["fingers_closed"], "collision": s.info["collision"],
                   "q_normalized": s.obs[:, sl], "q_target": s.info["q_target"], "prev_q_target": s.info["q_target"]}
    pure = jax.vmap(env.compute_reward)(s.info["achieved_goal"], substitute, reward_info)
    terms = jax.jit(jax.vmap(lambda d, i: env._reward_terms(d, i, jnp.zeros(7), i["q_target"])))(s.pipeline_state, direct_info)
    direct = rewards.combine(terms, env.reward_scales, env.config.sparse_reward)
    np.testing.assert_allclose(np.asarray(pure), np.asarray(direct), atol=1e-5)


def test_randomization_differs_by_key_and_respects_ranges(reach):
    r = Randomization()
    params = jax.vmap(lambda k: sample_door(k, r))(jax.random.split(jax.random.PRNGKey(3), 2000))
    for name in ("handle_height_m", "door_width_m", "platform_distance_m", "lateral_offset_m", "yaw_error_rad",
                 "door_damping", "handle_stiffness", "grasp_friction"):
        lo, hi = np.asarray(getattr(r, name))
        v = np.asarray(params[name])
        assert v.min() >= lo and v.max() <= hi, name
        assert v.max() - v.min() > 0.8 * (hi - lo), name  # the range is actually covered
    assert 0.4 < float(np.mean(np.asarray(params["right_hinged"]))) < 0.6
    s = reach.reset(reach.keys)
    mocap = np.asarray(s.pipeline_state.mocap_pos[:, 0])
    assert not np.allclose(mocap[0], mocap[1])
    handle = np.asarray(s.info["desired_goal"])
    assert np.all(handle[:, 2] >= 0.85 - 1e-6) and np.all(handle[:, 2] <= 1.15 + 1e-6)


def test_nan_in_one_world_ends_it_and_spares_the_others(reach):
    env = reach.env
    s = reach.reset(reach.keys)
    a = jnp.zeros((NUM_WORLDS, env.action_size))
    clean = reach.step(s, a)
    bad_qvel = s.pipeline_state.qvel.at[2].set(jnp.nan)
    poisoned = reach.step(s.replace(pipeline_state=s.pipeline_state.replace(qvel=bad_qvel)), a)
    assert float(poisoned.done[2]) == 1.0 and float(poisoned.metrics["nan_physics"][2]) == 1.0
    assert np.all(np.isfinite(np.asarray(poisoned.obs[2]))) and np.isfinite(float(poisoned.reward[2]))
    others = np.array([0, 1, 3])
    np.testing.assert_array_equal(np.asarray(poisoned.obs[others]), np.asarray(clean.obs[others]))
    assert np.all(np.asarray(poisoned.done[others]) == 0.0)


def test_nan_actions_are_clipped_to_zero_and_counted(reach):
    env = reach.env
    s = reach.reset(reach.keys)
    zeros = jnp.zeros((NUM_WORLDS, env.action_size))
    nan_a = zeros.at[0, 3].set(jnp.nan)
    a = reach.step(s, nan_a)
    b = reach.step(s, zeros)
    np.testing.assert_array_equal(np.asarray(a.obs), np.asarray(b.obs))
    assert float(a.metrics["nan_action"][0]) == 1.0 and float(a.metrics["nan_action"][1]) == 0.0


def test_wrong_action_shape_is_a_clear_error(reach):
    s = reach.reset(reach.keys)
    with pytest.raises(ValueError, match=r"action must have shape \(7,\)"):
        jax.vmap(reach.env.step)(s, jnp.zeros((NUM_WORLDS, 6)))


def test_unknown_task_and_bad_config_values():
    with pytest.raises(ValueError, match="unknown environment 'DoorKnock'"):
        envs.make("DoorKnock")
    with pytest.raises(ValueError, match="control_dt_s"):
        EnvConfig(control_dt_s=0.005)
    with pytest.raises(ValueError, match="impl"):
        EnvConfig(impl="cuda")
    with pytest.raises(ValueError, match="episode_length"):
        EnvConfig(episode_length=0)
    with pytest.raises(ValueError, match=r"EnvConfig.warp_graph_mode must be one of \('auto', 'none', 'jax', 'warp', "):
        EnvConfig(warp_graph_mode="cuda")
    with pytest.raises(ValueError, match="unknown EnvConfig field"):
        envs.make("DoorReach", episode_lenght=10)
    with pytest.raises(ValueError, match=r"Randomization.platform_distance_m must lie within"):
        check_randomization(Randomization(platform_distance_m=jnp.array([0.1, 0.8])))
    with pytest.raises(ValueError, match=r"Randomization.handle_height_m must satisfy lo <= hi"):
        check_randomization(Randomization(handle_height_m=jnp.array([1.1, 0.9])))


def test_auto_reset_gives_each_world_a_fresh_door(reach):
    env = reach.env
    reset, step, _ = make_batched(env, NUM_WORLDS, episode_length=2)
    reset, step = jax.jit(reset), jax.jit(step)
    s0 = reset(jax.random.PRNGKey(11))
    a = jnp.zeros((NUM_WORLDS, env.action_size))
    s1 = step(s0, a)
    assert np.all(np.asarray(s1.done) == 0.0) and np.all(np.asarray(s1.info["truncation"]) == 0.0)
    s2 = step(s1, a)
    # Time limit: done and truncated (not terminated), and every world starts a new episode...
    assert np.all(np.asarray(s2.done) == 1.0) and np.all(np.asarray(s2.info["truncation"]) == 1.0)
    assert np.all(np.asarray(s2.info["steps"]) == 0)
    # ...with a new door and placement, different in each world.
    m0 = np.asarray(s0.pipeline_state.mocap_pos[:, 0])
    m2 = np.asarray(s2.pipeline_state.mocap_pos[:, 0])
    assert not np.any(np.all(np.isclose(m0, m2), axis=-1))
    assert len({tuple(np.round(m, 6)) for m in m2}) == NUM_WORLDS
    assert np.all(np.asarray(s2.metrics["episode_length"]) == 2.0)  # the finished episode's length is reported
    # The observation is the new state's, read from its physics (MuJoCo's names), not the finished one's.
    check_observation_against_physics(env, s2)
    obs, final = np.asarray(s2.obs), np.asarray(s2.info["final_obs"])
    sl = env.obs_layout.slices
    np.testing.assert_allclose(obs[:, sl["gripper_opening"]], 1.0, atol=1e-6)  # a fresh start: gripper open
    assert np.all(final[:, sl["gripper_opening"]] < 0.9)  # the finished episode's gripper was closing (action 0)
    assert not np.any(np.all(np.isclose(obs[:, sl["gripper_to_target"]], final[:, sl["gripper_to_target"]], atol=1e-3),
                             axis=-1))


def check_observation_against_physics(env, s):
    """Each named observation entry equals the quantity read from `s.pipeline_state` by MuJoCo name.

    Positions and directions in the arm's frame 0 (site `arm_frame0`); joint angles mapped from
    MuJoCo's joint ranges to [-1, 1]; the gripper opening as a fraction of the gripper's control range.
    """
    from door_rl.robot.kinematics import JOINT_NAMES

    m, d = env.mj_model, s.pipeline_state
    site_xpos, site_xmat = np.asarray(d.site_xpos, np.float64), np.asarray(d.site_xmat, np.float64)
    qpos, qvel = np.asarray(d.qpos, np.float64), np.asarray(d.qvel, np.float64)
    site = lambda name: m.site(name).id
    joints = [m.joint(n).id for n in JOINT_NAMES]
    lo, hi = m.jnt_range[joints, 0], m.jnt_range[joints, 1]
    finger = m.jnt_qposadr[m.joint("finger_left").id]
    travel = m.actuator_ctrlrange[m.actuator("gripper").id, 1]
    obs = np.asarray(s.obs, np.float64)
    for i in range(obs.shape[0]):
        r0 = site_xmat[i, site("arm_frame0")].reshape(3, 3)
        p0 = site_xpos[i, site("arm_frame0")]
        grasp, handle = site_xpos[i, site("grasp_site")], site_xpos[i, site("handle_grasp")]
        np.testing.assert_allclose(np.asarray(s.info["desired_goal"][i]), handle, atol=1e-6)
        np.testing.assert_allclose(np.asarray(s.info["achieved_goal"][i]), grasp, atol=1e-6)
        grasp_rot = r0.T @ site_xmat[i, site("grasp_site")].reshape(3, 3)
        expected = {
            "gripper_to_target": r0.T @ (handle - grasp),
            "ee_pos": r0.T @ (grasp - p0),
            "ee_rot6": np.concatenate([grasp_rot[:, 0], grasp_rot[:, 1]]),
            "joint_pos_normalized": 2.0 * (qpos[i, m.jnt_qposadr[joints]] - lo) / (hi - lo) - 1.0,
            "joint_vel": qvel[i, m.jnt_dofadr[joints]],
            "gripper_opening": [qpos[i, finger] / travel],
        }
        for name, value in expected.items():
            np.testing.assert_allclose(obs[i, env.obs_layout.slices[name]], value, atol=2e-5, err_msg=f"{name}, world {i}")


def test_jax_and_warp_implementations_agree_on_reset(reach):
    # impl="jax" compiles a physics step slowly on the CPU (minutes for this scene), so only the
    # reset (one forward pass) is compared: both must build and place the same doors. The jax
    # reset is compiled for one world and called per key (a third less compile than vmapped).
    # It is compiled at XLA's optimisation level 1, not the suite's 0 (tests/conftest.py): at 0
    # this program took 7-9 s per call on this workplace's 2-core CPU, at 1 it takes 0.1 s and
    # compiles in about the same 15-20 s. The level changes rounding only, far below the
    # tolerances compared here.
    env_jax = envs.make("DoorReach", impl="jax", episode_length=3)
    keys = reach.keys[:2]
    reset_jax = jax.jit(env_jax.reset).lower(keys[0]).compile(
        compiler_options={"xla_backend_optimization_level": 1})
    s_jax = [reset_jax(k) for k in keys]
    s_warp = reach.reset(reach.keys)  # the session's compiled reset; its first worlds have these keys
    for w, s in enumerate(s_jax):
        np.testing.assert_allclose(np.asarray(s.obs), np.asarray(s_warp.obs[w]), atol=1e-4)
        np.testing.assert_allclose(np.asarray(s.info["desired_goal"]), np.asarray(s_warp.info["desired_goal"][w]),
                                   atol=1e-5)


def test_door_open_task_term_pays_the_change_of_its_progress_potential(task):
    """r_task = Φ(s') − Φ(s) + success on doors that swing (the potential moves every step), not only
    from the parked start where every term is 0. World 0 is the normal start (latched, Φ = 0), world
    1 swings open from 8°, world 2 shut from 14°, world 3 stands open at 65°, past the 60° success
    angle (the bonus every step). None is grasped, so Φ = 0.5·min(door/60°, 1) from the door's
    joint angle (the grasp and turn stages are not reached here)."""
    env = task.env
    if not env.mobile_base:
        pytest.skip("DoorOpen only")
    s = task.reset(task.keys)
    d = s.pipeline_state
    door0, door_vel = np.radians([0.0, 8.0, 14.0, 65.0]), np.array([0.0, 1.0, -1.5, 0.0])
    s = s.replace(pipeline_state=d.replace(qpos=d.qpos.at[1:, env.door_qpos].set(door0[1:]),
                                           qvel=d.qvel.at[:, env.door_dof].set(door_vel)))
    s = task.step(s, random_actions(jax.random.PRNGKey(9), env))  # the stored potential now follows the moved doors
    prev = start = np.asarray(s.info["progress"])
    target = env.config.door_target_rad
    for i in range(3):
        s = task.step(s, random_actions(jax.random.PRNGKey(10 + i), env))
        m = {k: np.asarray(v) for k, v in s.metrics.items()}
        door = np.asarray(s.pipeline_state.qpos[:, env.door_qpos], np.float64)
        assert not np.any(np.asarray(s.info["fingers_closed"]))
        np.testing.assert_allclose(m["reward/progress"], 0.5 * np.clip(door / target, 0.0, 1.0), atol=1e-6)
        np.testing.assert_array_equal(m["reward/success"], (door >= target).astype(np.float32))
        np.testing.assert_allclose(m["reward/task"], m["reward/progress"] - prev + m["reward/success"], atol=1e-6)
        np.testing.assert_array_equal(np.asarray(s.info["progress"]), m["reward/progress"])
        prev = m["reward/progress"]
        assert m["reward/success"][3] == 1.0 and m["reward/success"][:3].sum() == 0.0
    change = prev - start
    assert abs(change[0]) < 1e-6 and change[1] > 0.02 and change[2] < -0.03, change  # Φ moved, both ways
