"""`EnvConfig.reach_success`: DoorReach's success with the fingers closed ("grasp") or without ("position").

Constructed states (impl="warp", two worlds, one step): world 0 has the grasp point put on the
handle's grasp point by IK with the fingers open, world 1 has it 5 cm in front of the handle. The
same state is stepped under both rules and read where each consumer reads success: the task term
(`metrics["reward/task"]`, which `training.evaluate` counts as `eval/success_rate`), `done`, the
reward, and the goal interface a relabeller gets (`env_spec.goal_interface`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl import envs
from door_rl.envs.config import REACH_SUCCESS_RULES, EnvConfig, RewardScales
from door_rl.robot import kinematics
from door_rl.robot.scene_model import Q_HOME
from door_rl.training import env_spec

WORLDS = 2
NEAR, FAR = 0, 1
FAR_OFFSET_M = 0.05  # world 1's grasp point this far in front of the handle's, toward the robot


def _approach_joints(env, ik, state, i, offset_m):
    """Arm joints putting world `i`'s grasp point `offset_m` in front of the handle's grasp point
    (along the panel's outward normal), approaching straight into the panel with the fingers'
    closing axis across the lever."""
    ps = state.pipeline_state
    pos = lambda x, k: np.asarray(x[i, k], np.float64)
    rot = lambda x, k: np.asarray(x[i, k], np.float64).reshape(3, 3)
    p0, r0 = pos(ps.site_xpos, env.frame0_site), rot(ps.site_xmat, env.frame0_site)
    panel_c, panel_r = pos(ps.geom_xpos, env.panel_geom), rot(ps.geom_xmat, env.panel_geom)
    normal = panel_r[:, 0] * np.sign(panel_r[:, 0] @ (p0 - panel_c))  # toward the robot
    lever_axis = rot(ps.geom_xmat, env.lever_geom)[:, 2]
    z6 = -normal
    y6 = np.cross(z6, lever_axis)
    y6 = y6 / np.linalg.norm(y6) * np.sign(y6[2])
    target = pos(ps.site_xpos, env.handle_grasp_site) + offset_m * normal
    grasp_rot = np.stack([np.cross(y6, z6), y6, z6], axis=1)
    res = ik(jnp.asarray(r0.T @ (target - p0), jnp.float32), jnp.asarray(r0.T @ grasp_rot, jnp.float32),
             jnp.asarray(Q_HOME, jnp.float32))
    assert bool(res.success), f"IK failed: {float(res.position_error_m):.2g} m"
    return np.asarray(res.q, np.float32)


def _place_arms(env, state, joints):
    """The state with each world's arm at `joints[i]`, at rest, its servo targets there too."""
    ps = state.pipeline_state
    qpos, qvel, ctrl = np.array(ps.qpos), np.zeros_like(np.asarray(ps.qvel)), np.array(ps.ctrl)
    for i, q in enumerate(joints):
        qpos[i, env.arm_qpos] = q
        ctrl[i, env.arm_act] = q
    ps = ps.replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel), ctrl=jnp.asarray(ctrl))
    return state.replace(pipeline_state=ps, info={**state.info, "q_target": jnp.asarray(np.stack(joints))})


@pytest.fixture(scope="module")
def stepped():
    """{rule: (env, state before, state after)} for one step holding the arms, the gripper open."""
    made = {rule: envs.make("DoorReach", impl="warp", max_worlds=WORLDS, episode_length=3, reach_success=rule)
            for rule in REACH_SUCCESS_RULES}
    env = made["grasp"]
    s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), WORLDS))
    ik = jax.jit(kinematics.solve_ik)
    s0 = _place_arms(env, s0, [_approach_joints(env, ik, s0, NEAR, 0.0),
                               _approach_joints(env, ik, s0, FAR, FAR_OFFSET_M)])
    hold_open = jnp.zeros((WORLDS, env.action_size)).at[:, 6].set(1.0)  # joint targets kept, gripper open
    return {rule: (e, s0, jax.jit(jax.vmap(e.step))(s0, hold_open)) for rule, e in made.items()}


def test_defaults_and_checks():
    assert EnvConfig().reach_success == "grasp"
    assert envs.default_config("DoorReach").reach_success == "grasp"
    assert REACH_SUCCESS_RULES == ("grasp", "position")
    with pytest.raises(ValueError, match=r"EnvConfig\.reach_success must be one of \('grasp', 'position'\), got 'reach'"):
        EnvConfig(reach_success="reach")
    # The path the CLI's --env-set takes.
    with pytest.raises(ValueError, match=r"EnvConfig\.reach_success must be one of"):
        env_spec.check_env_fields("DoorReach", {"reach_success": "fingers"})
    env_spec.check_env_fields("DoorReach", {"reach_success": "position"})
    # DoorOpen's success is the door's: a reach-only rule is refused before its model is built.
    with pytest.raises(ValueError, match=r"EnvConfig\.reach_success applies to DoorReach only.*must be \"grasp\""):
        envs.make("DoorOpen", impl="warp", max_worlds=1, reach_success="position")


def test_near_with_open_fingers_succeeds_only_under_position(stepped):
    (_, _, grasp), (_, _, position) = stepped["grasp"], stepped["position"]
    # The rule changes no physics: the same state was reached under both.
    np.testing.assert_array_equal(np.asarray(grasp.info["achieved_goal"]), np.asarray(position.info["achieved_goal"]))
    distance = np.asarray(grasp.metrics["reward/distance"])
    threshold = EnvConfig().success_distance_m
    assert distance[NEAR] < threshold, distance
    assert threshold < distance[FAR] < 2 * FAR_OFFSET_M, distance
    assert not np.any(np.asarray(grasp.info["fingers_closed"]))  # open: the grasp test fails everywhere
    task = {rule: np.asarray(s.metrics["reward/task"]) for rule, (_, _, s) in stepped.items()}
    done = {rule: np.asarray(s.done) for rule, (_, _, s) in stepped.items()}
    assert task["position"][NEAR] == 1.0 and done["position"][NEAR] == 1.0
    assert task["grasp"][NEAR] == 0.0 and done["grasp"][NEAR] == 0.0
    assert task["position"][FAR] == task["grasp"][FAR] == 0.0 and done["position"][FAR] == done["grasp"][FAR] == 0.0
    # R_t is the whole difference between the two rules' rewards.
    gap = np.asarray(position.reward) - np.asarray(grasp.reward)
    np.testing.assert_allclose(gap, [float(RewardScales().task), 0.0], atol=1e-5)


def test_relabelled_goal_at_an_achieved_position(stepped):
    """A relabeller's substitute goal: the position world 1's gripper reached (fingers open)."""
    out = {}
    for rule, (env, s0, s1) in stepped.items():
        goals = env_spec.goal_interface(env)
        record = jax.vmap(goals.record)(s0, s1)
        substitute = record["achieved_goal"][FAR]
        one = jax.tree_util.tree_map(lambda x: x[FAR], record)
        out[rule] = (bool(goals.success(one["achieved_goal"], substitute, one)),
                     float(goals.reward(one["achieved_goal"], substitute, one)),
                     float(goals.reward(one["achieved_goal"], one["desired_goal"], one)))
    assert out["position"][0] and not out["grasp"][0]
    assert out["position"][1] - out["grasp"][1] == pytest.approx(float(RewardScales().task), abs=1e-5)
    # For its own goal (5 cm off) the world succeeds under neither, and the rewards agree.
    assert out["position"][2] == pytest.approx(out["grasp"][2], abs=1e-6)
