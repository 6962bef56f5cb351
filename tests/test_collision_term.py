"""R_c, the collision term, against docs/rewards.md's own geometry (not the code's probe list).

The document: elbow, forearm midpoint, wrist centre and palm are probed against the panel's box
grown by a 5 cm link radius. Here those points are read from plain MuJoCo (body origins, and the
palm 6 cm behind the grasp site along its approach axis), the expected term is the formula
computed with numpy, and the env's collision flag and term are computed on the same state.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from door_rl import envs
from door_rl.robot import kinematics
from door_rl.robot.door import DoorParams
from door_rl.sim import Q_HOME, Placement

LINK_RADIUS_M = 0.05  # docs/rewards.md: "each with a 5 cm link radius"
PALM_BEHIND_GRASP_M = 0.06  # the palm's centre, behind the grasp point along the approach axis z6
WRIST_BEHIND_GRASP_M = 0.15  # the wrist centre, behind the grasp point along z6 (d6 of the D-H table)

_ik = jax.jit(kinematics.solve_ik)


@pytest.fixture(scope="module")
def reach():
    return envs.make("DoorReach", impl="warp", max_worlds=1)


def panel_frame(scene):
    """Centre, rotation (columns: outward normal, along the panel, up) and half-sizes of the panel box."""
    g = scene.model.geom("door_panel_geom").id
    return scene.data.geom_xpos[g].copy(), scene.data.geom_xmat[g].reshape(3, 3).copy(), scene.model.geom_size[g].copy()


def pose_arm(scene, grasp_pos, z6, y6):
    """Puts the arm (by IK) with its grasp point at `grasp_pos`, approach axis z6 and closing axis y6 (world)."""
    d, ids = scene.data, scene.ids
    p0, r0 = d.site_xpos[ids.frame0_site], d.site_xmat[ids.frame0_site].reshape(3, 3)
    rot = np.stack([np.cross(y6, z6), y6, z6], axis=1)
    res = _ik(r0.T @ (grasp_pos - p0), r0.T @ rot, jnp.asarray(Q_HOME))
    assert bool(res.success), f"IK failed: {float(res.position_error_m):.2g} m"
    d.qpos[ids.arm_qpos] = np.asarray(res.q, np.float64)
    mujoco.mj_forward(scene.model, d)


def documented_points(scene) -> dict:
    d = scene.data
    elbow = d.xpos[scene.model.body("link3").id]  # on joint 3's axis
    wrist = d.xpos[scene.model.body("link5").id]  # where the wrist axes meet
    grasp = d.site_xpos[scene.ids.grasp_site]
    approach = d.site_xmat[scene.ids.grasp_site].reshape(3, 3)[:, 2]
    return {"elbow": elbow, "forearm_mid": 0.5 * (elbow + wrist), "wrist_centre": wrist,
            "palm": grasp - PALM_BEHIND_GRASP_M * approach, "grasp": grasp}


def documented_term(scene) -> float:
    """docs/rewards.md's R_c: 1 if a probe lies inside the panel box grown by the link radius on every side."""
    c, R, half = panel_frame(scene)
    pts = documented_points(scene)
    probes = ("elbow", "forearm_mid", "wrist_centre", "palm")
    inside = [np.all(np.abs(R.T @ (pts[k] - c)) < half + LINK_RADIUS_M) for k in probes]
    return float(any(inside))


def face_distance(scene, p):
    """Distance [m] of a point in front of the panel from its outer face."""
    c, R, half = panel_frame(scene)
    return float(R[:, 0] @ (p - c) - half[0])


def door_info(env, door: DoorParams) -> dict:
    """The env's per-world `info` fields of `door` that its collision tests read."""
    return {"door": env._door_fields({"right_hinged": door.right_hinged, "handle_height_m": door.handle_height_m,
                                      "door_width_m": door.door_width_m, "door_damping": door.door_damping,
                                      "handle_stiffness": door.handle_stiffness, "grasp_friction": 1.0})}


def env_term(env, scene, door: DoorParams) -> float:
    """The env's collision flag on the scene's state, through the env's own per-world door fields and task terms."""
    # The scene's bodies and geoms are numbered as the env's (its welded base drops joints only).
    flag = env._arm_touches_panel(scene.data, door_info(env, door))
    terms = env.goal_reward_terms(jnp.zeros(3), jnp.ones(3), {"fingers_closed": jnp.array(False), "collision": flag,
                                                               "q_normalized": jnp.zeros(6), "q_target": jnp.zeros(6),
                                                               "prev_q_target": jnp.zeros(6)})
    return float(terms["collision"])


def test_grasp_point_at_the_lever_near_the_panel_is_no_collision(reach, scene):
    # Straight in at the handle, the grasp point 1.5 cm past the lever's axis (a grasp the task
    # accepts: within 17 mm of the axis), so 4.5 cm from the panel; the palm is 10.5 cm away.
    door = DoorParams()
    scene.reset(door, Placement())
    c, R, half = panel_frame(scene)
    target = scene.data.site_xpos[scene.ids.handle_grasp_site] - 0.015 * R[:, 0]
    pose_arm(scene, target, z6=-R[:, 0], y6=R[:, 2])
    pts = documented_points(scene)
    assert face_distance(scene, pts["grasp"]) == pytest.approx(0.045, abs=1e-3)
    assert face_distance(scene, pts["palm"]) == pytest.approx(0.105, abs=1e-3)
    assert documented_term(scene) == 0.0
    assert env_term(reach, scene, door) == 0.0


@pytest.mark.parametrize("probe", ["palm", "wrist_centre"])
def test_a_documented_probe_inside_the_radius_is_penalized(reach, scene, probe):
    door = DoorParams(hinge_side="right")
    scene.reset(door, Placement())
    c, R, half = panel_frame(scene)
    n, along, up = R[:, 0], R[:, 1], R[:, 2]
    spot = c + (half[0] + 0.04) * n + 0.2 * along - 0.2 * up  # 4 cm off the face, away from the handle
    if probe == "palm":
        # Hand tilted 60 deg from the panel's normal, the palm's centre 4 cm from the face.
        z6 = -0.5 * n + np.sqrt(0.75) * along
        pose_arm(scene, spot + PALM_BEHIND_GRASP_M * z6, z6=z6, y6=up)
    else:
        # Hand along the panel and turned 30 deg away from it, the wrist centre 4 cm from the face.
        z6 = 0.5 * n + np.sqrt(0.75) * along
        pose_arm(scene, spot + WRIST_BEHIND_GRASP_M * z6, z6=z6, y6=up)
    pts = documented_points(scene)
    assert face_distance(scene, pts[probe]) == pytest.approx(0.04, abs=1e-3)
    others = [k for k in ("palm", "wrist_centre") if k != probe]
    assert all(face_distance(scene, pts[k]) > LINK_RADIUS_M for k in others)
    assert documented_term(scene) == 1.0
    assert env_term(reach, scene, door) == 1.0



def test_the_palm_box_test_sees_a_palm_edge_on_the_panel_the_probes_miss(reach, scene):
    # Hand along the panel with the fingers' closing axis (the palm box's long, 6 cm half side)
    # pointing at it and the palm's centre 5.5 cm from the face: every probe is outside its 5 cm
    # radius, but the palm's end is 0.5 cm into the panel (EnvConfig.collision_palm_box).
    door = DoorParams(hinge_side="right")
    scene.reset(door, Placement())
    c, R, half = panel_frame(scene)
    n, along, up = R[:, 0], R[:, 1], R[:, 2]
    palm = c + (half[0] + 0.055) * n + 0.2 * along - 0.2 * up
    pose_arm(scene, palm + PALM_BEHIND_GRASP_M * along, z6=along, y6=-n)
    pts = documented_points(scene)
    assert face_distance(scene, pts["palm"]) == pytest.approx(0.055, abs=1e-3)
    assert documented_term(scene) == 0.0 and env_term(reach, scene, door) == 0.0
    info = door_info(reach, door)
    assert bool(reach._palm_touches_panel(scene.data, info))
    assert not bool(reach._robot_touches_panel(scene.data, info))  # off by default
    with_palm = envs.make("DoorReach", impl="warp", max_worlds=1, collision_palm_box=True)
    assert bool(with_palm._robot_touches_panel(scene.data, info))
    # 2 cm farther out the palm's end clears the panel too.
    pose_arm(scene, palm + 0.02 * n + PALM_BEHIND_GRASP_M * along, z6=along, y6=-n)
    assert not bool(with_palm._robot_touches_panel(scene.data, info))
