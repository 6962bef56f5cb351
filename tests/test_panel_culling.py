"""A palm pressed on the far edge of the widest panel is a contact, on the CPU and in MJX (impl="warp").

A wider door's panel grows about its centre, and collision culling reads the geoms' bounding
spheres (`geom_rbound`) and boxes (`geom_aabb`), not their sizes: MuJoCo Warp's broadphase drops
any pair whose oriented boxes do not overlap. With the nominal 0.85 m panel's box the strip along
a wider panel's edges would never touch anything (door.geom_bounds). The palm is placed wholly in
that strip, flush with the edge farthest from the hinge, pressed 5 mm into the panel; both
simulators must see the contact and push the arm back.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from door_rl import envs
from door_rl.robot import kinematics
from door_rl.robot.arm_mjcf import PALM_CENTER_Z_M, PALM_HALF_SIZE_M
from door_rl.robot.door import NOMINAL_WIDTH_M, DoorParams
from door_rl.envs.config import RANDOMIZATION_LIMITS, Randomization
from door_rl.sim import Q_HOME, Placement

WIDEST_M = RANDOMIZATION_LIMITS["door_width_m"][1]  # the widest door the randomisation may draw
PRESS_M = 0.005  # palm into the panel
PALM_HEIGHT_M = 0.8  # 20 cm below the handle
SIDES = ("left", "right")

_ik = jax.jit(kinematics.solve_ik)


def panel_contacts(model, data):
    """Number of penetrating palm-panel contacts."""
    pair = {model.geom("gripper_palm").id, model.geom("door_panel_geom").id}
    return sum(1 for i in range(data.ncon) if set(data.contact[i].geom) == pair and data.contact[i].dist < 0)


@pytest.fixture(scope="module")
def pressed(scene):
    """Per hinge side, the palm pressed on the far edge: the arm's joint angles and the CPU's results."""
    out = {}
    m, d, ids = scene.model, scene.data, scene.ids
    for side in SIDES:
        scene.reset(DoorParams(hinge_side=side, door_width_m=WIDEST_M), Placement())
        g = m.geom("door_panel_geom").id
        c, R, half = d.geom_xpos[g].copy(), d.geom_xmat[g].reshape(3, 3).copy(), m.geom_size[g].copy()
        assert half[1] == pytest.approx(WIDEST_M / 2)
        n, up = R[:, 0], R[:, 2]  # the outward normal (towards the robot), up
        z6 = -n
        away = R[:, 1] * np.sign(R[:, 1] @ (c - d.xanchor[ids.door_jnt]))  # along the panel, away from the hinge
        # Approach straight in, fingers closing vertically: the palm's 3 cm half-width lies along
        # the panel, its side flush with the far edge.
        palm = (c + (half[0] + PALM_HALF_SIZE_M[2] - PRESS_M) * n + (half[1] - PALM_HALF_SIZE_M[0]) * away
                + (PALM_HEIGHT_M - c[2]) * up)
        grasp = palm - PALM_CENTER_Z_M * z6  # the palm's centre is 6 cm behind the grasp point
        p0, r0 = d.site_xpos[ids.frame0_site].copy(), d.site_xmat[ids.frame0_site].reshape(3, 3).copy()
        rot = np.stack([np.cross(up, z6), up, z6], axis=1)
        res = _ik(r0.T @ (grasp - p0), r0.T @ rot, jnp.asarray(Q_HOME))
        assert bool(res.success), side
        q = np.asarray(res.q, np.float64)
        d.qpos[ids.arm_qpos] = q
        d.ctrl[ids.arm_act] = q
        mujoco.mj_forward(m, d)
        # The palm lies wholly beyond the half-width of the nominal panel about the same centre:
        # a bounding box of the nominal size would not reach it.
        palm_local = R.T @ (d.geom_xpos[m.geom("gripper_palm").id] - c)
        assert abs(palm_local[1]) - PALM_HALF_SIZE_M[0] > NOMINAL_WIDTH_M / 2 + 0.01, side
        out[side] = {"q": q, "contacts": panel_contacts(m, d), "arm_force": d.qfrc_constraint[ids.arm_dof].copy(),
                     "panel_pos": c}
    return out


@pytest.mark.parametrize("side", SIDES)
def test_cpu_sees_the_palm_on_the_far_edge(pressed, side):
    p = pressed[side]
    assert p["contacts"] > 0
    assert np.linalg.norm(p["arm_force"]) > 1.0


def test_mjx_warp_sees_the_palm_on_the_far_edge(pressed):
    env = envs.make("DoorReach", impl="warp", max_worlds=len(SIDES))
    fixed = lambda v: jnp.asarray([v, v], jnp.float32)
    one = Randomization(handle_height_m=fixed(1.0), door_width_m=fixed(WIDEST_M), platform_distance_m=fixed(0.6),
                        lateral_offset_m=fixed(0.0), yaw_error_rad=fixed(0.0), arm_start_noise_rad=jnp.asarray(0.0))
    # Same door as the CPU's for each world; world 0 left-hinged (p = 0), world 1 right-hinged (p = 1).
    per_world = jax.tree_util.tree_map(lambda x: jnp.stack([x] * len(SIDES)), one)
    per_world = per_world.replace(right_hinge_probability=jnp.asarray([0.0, 1.0]))

    def press(key, randomization, q):
        s = env.reset_with(key, randomization)
        d = s.pipeline_state
        return env.physics_restore(d, {"qpos": d.qpos.at[env.arm_qpos].set(q), "ctrl": d.ctrl.at[env.arm_act].set(q)},
                                   s.info)

    q = jnp.asarray(np.stack([pressed[s]["q"] for s in SIDES]), jnp.float32)
    data = jax.jit(jax.vmap(press))(jax.random.split(jax.random.PRNGKey(0), len(SIDES)), per_world, q)
    for i, side in enumerate(SIDES):
        np.testing.assert_allclose(np.asarray(data.geom_xpos[i, env.panel_geom]), pressed[side]["panel_pos"], atol=1e-5)
        arm_force = np.asarray(data.qfrc_constraint[i, env.arm_dof])
        assert np.linalg.norm(arm_force) > 1.0, f"{side}: no contact force, the palm-panel contact was culled"
        np.testing.assert_allclose(arm_force, pressed[side]["arm_force"], rtol=0.2, atol=0.5)
