"""Physics fidelity: the MJX door (impl="warp", the envs' default step) against plain MuJoCo.

What it guards: a dependency update that changes what MJX's step returns without changing the
physics a user sees in plain MuJoCo. mujoco-mjx 4.2 did: its step derives the rotation matrices
from MuJoCo Warp's quaternions after the Warp call, the envs' one-call substeps skipped that, and
every `xmat` stayed at its value before the step; `door-rl scripted` (plain MuJoCo) still opened
every door while in MJX the expert opened half and the kept policy none. No training is needed
to see such a break:

- the scripted expert (§2.4) runs through DoorOpen's action interface in MJX on doors of both
  hinge sides and must open them under the strict rule (no contact, door ≤ 1 rad/s, grasp point
  ≤ 1 m/s);
- the controls that run sent are replayed in plain MuJoCo (`mj_step`, the latch's torque set
  before every physics step from `door.latch_torque`) on CPU models written with the same
  door, and the trajectories must agree: door and handle angles, the control step the latch
  lets go, the grasp point's position and the lever's orientation (the quantities the
  observation and the expert read), and contact between the robot and the panel (MuJoCo's own
  contacts on the CPU, the env's contact signals in MJX).

The tolerances are stated beside the measured differences: both simulators integrate the same
model, but MuJoCo Warp's collision and solver (in float32) are not C MuJoCo's bit for bit.

`.ci/newest` runs this file with the kept-policy checks (marker `fidelity`) in a venv without
the constraints file.
"""

from __future__ import annotations

import copy
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from door_rl import envs, expert
from door_rl.envs import scripted
from door_rl.robot import door

pytestmark = pytest.mark.fidelity

NUM_WORLDS = 8
# A quicker schedule than the CPU default: the MJX episode is 350 control steps.
EXPERT = expert.ExpertConfig(reach_s=2.0, approach_s=0.8, close_s=0.4, turn_s=0.8, swing_s=2.6, hold_s=0.4)

# Plain MuJoCo against MJX over the whole episode (see the module docstring).
# Measured on the CPU with the tested set (docs/versions.md): door and handle within 0.005 deg,
# the grasp point within 0.01 mm, the lever's axis within 0.05 deg, the latch letting go on the
# same control step. The tolerances leave room for another MuJoCo's contacts, not for a break.
DOOR_ANGLE_TOL_DEG = 0.25
HANDLE_ANGLE_TOL_DEG = 0.25
LATCH_RELEASE_TOL_STEPS = 1
GRASP_POINT_TOL_M = 0.002
LEVER_AXIS_TOL_RAD = math.radians(0.5)


@pytest.fixture(scope="module")
def env():
    return envs.make("DoorOpen", impl="warp", terminate_on_success=False, max_worlds=NUM_WORLDS)


@pytest.fixture(scope="module")
def expert_run(env):
    """The expert's MJX episode on NUM_WORLDS doors: the start, the plans, the final state and,
    per control step and world, what it sent and what it measured."""
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(5), NUM_WORLDS))
    plans = jax.jit(jax.vmap(lambda d: scripted.plan(env, d, EXPERT)))(state.pipeline_state)
    signals = jax.vmap(env.eval_signals)

    def body(st, k):
        a = jax.vmap(lambda p, s: scripted.action(env, p, k * env.dt, s, EXPERT))(plans, st)
        st = jax.vmap(env.step)(st, a)
        s = signals(st)
        d = st.pipeline_state
        return st, {
            "success": st.metrics["reward/success"], "door_speed": s["door_speed"], "grasp_speed": s["grasp_speed"],
            "contact": s["contact"] | s["base_contact"], "ctrl": d.ctrl,
            "door_angle": d.qpos[:, env.door_qpos], "handle_angle": d.qpos[:, env.handle_qpos],
            "grasp_point": d.site_xpos[:, env.handle_grasp_site],
            "lever_axis": d.geom_xmat[:, env.lever_geom].reshape(-1, 3, 3)[:, :, 2],
        }

    n_steps = int(math.ceil(EXPERT.duration_s / env.dt))
    final, trace = jax.jit(lambda st: jax.lax.scan(body, st, jnp.arange(n_steps)))(state)
    return state, plans, final, jax.tree.map(np.asarray, trace)


def test_scripted_expert_opens_under_the_strict_rule(env, expert_run):
    state, plans, final, trace = expert_run
    rate = float(np.mean(trace["success"].max(0) > 0.5))
    print(f"strict success {rate:.3f}, peak door vel {trace['door_speed'].max():.3f} rad/s, peak grasp speed "
          f"{trace['grasp_speed'].max():.3f} m/s, contact steps {int(trace['contact'].sum())}")
    assert rate >= 0.95
    assert trace["door_speed"].max() <= 1.0 and trace["grasp_speed"].max() <= 1.0 and int(trace["contact"].sum()) == 0
    assert all(float(np.max(v)) == 0.0 for v in final.info["episode_violations"].values())
    assert np.all(np.asarray(plans.pregrasp_ok))
    # The env's success flag at the end agrees with the door angle (the door stays open).
    door_deg = np.degrees(np.asarray(final.pipeline_state.qpos[:, env.door_qpos]))
    np.testing.assert_array_equal(trace["success"][-1] > 0.5, door_deg >= 60.0)
    # Both hinge sides were in the batch.
    right_hinged = np.asarray(state.info["door_params"]["right_hinged"])
    assert 0 < right_hinged.sum() < NUM_WORLDS


def _cpu_world(env, state, world: int):
    """Plain MuJoCo model and data of one MJX world at its start: the env's model with this
    world's door written as the MJX world's (door fields, the door frame's pose, the grasp friction)."""
    m = copy.deepcopy(env.mj_model)
    fields = {k: np.asarray(v[world], np.float64) for k, v in state.info["door"].items()}
    for name, rows, values in door.door_model_writes(env.door_layout, fields):
        target = getattr(m, name)
        target[rows] = np.reshape(values, np.shape(target[rows]))
    m.body_pos[env.door_root_body] = fields["root_pos"]
    m.body_quat[env.door_root_body] = fields["root_quat"]
    mu = float(fields["grasp_friction"])
    m.pair_friction[env.grasp_pairs] = [mu, mu, 0.005, 1e-4, 1e-4]
    d = mujoco.MjData(m)
    data = state.pipeline_state
    d.qpos[:] = np.asarray(data.qpos[world])
    d.qvel[:] = np.asarray(data.qvel[world])
    d.ctrl[:] = np.asarray(data.ctrl[world])
    d.mocap_pos[:] = np.asarray(data.mocap_pos[world])
    d.mocap_quat[:] = np.asarray(data.mocap_quat[world])
    mujoco.mj_forward(m, d)
    return m, d


def _robot_panel_contact(env, m, d) -> bool:
    """Whether any MuJoCo contact joins the panel's geom and a geom of the robot."""
    door_bodies = set(int(b) for b in env.door_layout.body_ids) | {int(env.door_root_body)}
    for c in d.contact[: d.ncon]:
        g1, g2 = int(c.geom1), int(c.geom2)
        if env.panel_geom in (g1, g2):
            other = g2 if g1 == env.panel_geom else g1
            if int(m.geom_bodyid[other]) not in door_bodies and int(m.geom_bodyid[other]) != 0:
                return True
    return False


def _replay_on_cpu(env, state, trace, world: int) -> dict:
    """The MJX run's controls for `world` replayed in plain MuJoCo, the latch as the env applies it."""
    m, d = _cpu_world(env, state, world)
    n_substeps = int(round(env.dt / m.opt.timestep))
    out = {k: [] for k in ("door_angle", "handle_angle", "grasp_point", "lever_axis", "contact")}
    for ctrl in trace["ctrl"][:, world]:
        d.ctrl[:] = ctrl
        contact = False
        for _ in range(n_substeps):
            d.qfrc_applied[env.door_dof] = door.latch_torque(d.qpos[env.door_qpos], d.qvel[env.door_dof],
                                                             d.qpos[env.handle_qpos], env.latch)
            mujoco.mj_step(m, d)
            contact |= _robot_panel_contact(env, m, d)
        out["door_angle"].append(d.qpos[env.door_qpos])
        out["handle_angle"].append(d.qpos[env.handle_qpos])
        out["grasp_point"].append(d.site_xpos[env.handle_grasp_site].copy())
        out["lever_axis"].append(d.geom_xmat[env.lever_geom].reshape(3, 3)[:, 2].copy())
        out["contact"].append(contact)
    return {k: np.asarray(v) for k, v in out.items()}


def _release_step(door_angle, handle_angle, latch) -> int:
    """The first control step at which the latch no longer holds the panel (-1 if it never lets go)."""
    free = ~door.latch_engaged(door_angle, handle_angle, latch)
    return int(np.argmax(free)) if free.any() else -1


@pytest.fixture(scope="module")
def cpu_replays(env, expert_run):
    state, _, _, trace = expert_run
    right = np.asarray(state.info["door_params"]["right_hinged"]) > 0.5
    worlds = [int(np.nonzero(right)[0][0]), int(np.nonzero(~right)[0][0])]  # one door of each hinge side
    return worlds, [_replay_on_cpu(env, state, trace, w) for w in worlds]


def test_mjx_and_plain_mujoco_agree_on_the_expert_episode(env, expert_run, cpu_replays):
    state, _, _, trace = expert_run
    worlds, replays = cpu_replays
    for w, cpu in zip(worlds, replays):
        mjx_door, mjx_handle = trace["door_angle"][:, w], trace["handle_angle"][:, w]
        door_err = np.degrees(np.abs(cpu["door_angle"] - mjx_door)).max()
        handle_err = np.degrees(np.abs(cpu["handle_angle"] - mjx_handle)).max()
        grasp_err = np.linalg.norm(cpu["grasp_point"] - trace["grasp_point"][:, w], axis=-1).max()
        cos = np.clip(np.sum(cpu["lever_axis"] * trace["lever_axis"][:, w], axis=-1), -1.0, 1.0)
        axis_err = np.arccos(cos).max()
        releases = (_release_step(cpu["door_angle"], cpu["handle_angle"], env.latch),
                    _release_step(mjx_door, mjx_handle, env.latch))
        print(f"world {w}: door {door_err:.3f} deg, handle {handle_err:.3f} deg, grasp point {grasp_err * 1e3:.2f} mm, "
              f"lever axis {math.degrees(axis_err):.3f} deg, latch lets go at {releases} (cpu, mjx), "
              f"final door {math.degrees(cpu['door_angle'][-1]):.1f} / {math.degrees(mjx_door[-1]):.1f} deg")
        # The episode did what the test is about: the latch let go and the door swung open.
        assert releases[1] > 0 and math.degrees(mjx_door[-1]) >= 60.0
        assert door_err <= DOOR_ANGLE_TOL_DEG and handle_err <= HANDLE_ANGLE_TOL_DEG
        assert abs(releases[0] - releases[1]) <= LATCH_RELEASE_TOL_STEPS
        assert grasp_err <= GRASP_POINT_TOL_M and axis_err <= LEVER_AXIS_TOL_RAD
        assert not cpu["contact"].any() and not trace["contact"][:, w].any()
