"""Independent checks: each test computes its reference from first principles, not from the code it checks.

docs/testing.md lists every numerical claim of docs/ about FK, the latch, the reward terms and
resume, and the test that checks it. The tests here fill the gaps that list found. Their
references come from MuJoCo itself (a physics run, a joint position, `qfrc_*`), from numpy, and
from the numbers and formulas as the documents write them (copied below as constants, never
imported from door_rl). The code under test only produces the state that is then measured.

The env tests step small batches of prepared worlds (impl="warp"), read positions off the
physics state by MuJoCo name (`state.pipeline_state`: MuJoCo Warp's own output) and recompute
every reward term with numpy.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from door_rl import envs
from door_rl.robot import kinematics
from door_rl.sim import Q_HOME, Placement

# ----------------------------------------------------------------------------- the documents' numbers
# docs/robot_and_door.md, "The arm's D-H table": (a [m], alpha [deg], d [m], theta offset [deg], q range [deg]).
DOC_DH = (
    (0.00, 90, 0.30, 0, (-170, 170)),
    (0.50, 0, 0.00, 90, (-110, 110)),
    (0.00, 90, 0.00, 0, (-150, 80)),
    (0.00, 90, 0.45, 0, (-175, 175)),
    (0.00, 90, 0.00, 180, (-120, 120)),
    (0.00, 0, 0.15, 0, (-175, 175)),
)
DOC_JOINTS = ("waist", "boom", "jib", "wrist_roll", "wrist_bend", "wrist_rotate")
DOC_Q_LO = np.radians([row[4][0] for row in DOC_DH])
DOC_Q_HI = np.radians([row[4][1] for row in DOC_DH])
DOC_FRAME0_HEIGHT_M = 0.38
# docs/robot_and_door.md, "Measured": FK vs MuJoCo over 1000 random configurations.
DOC_FK_POS_ERR_M, DOC_FK_ROT_ERR = 2.4e-7, 4.5e-7

# docs/robot_and_door.md, "The door".
DOC_PANEL_SIZE_M = (0.85, 2.0, 0.04)  # width, height, thickness
DOC_PANEL_MASS_KG = 15.0
DOC_HINGE_DAMPING, DOC_HINGE_FRICTION, DOC_HINGE_RANGE_DEG = 3.0, 0.3, (0.0, 100.0)
DOC_LEVER_LENGTH_M, DOC_LEVER_DIAMETER_M, DOC_HANDLE_RANGE_DEG = 0.13, 0.022, (0.0, 60.0)
DOC_HANDLE_SPRING, DOC_HANDLE_SPRINGREF = 1.5, -0.35  # N·m/rad, rad
DOC_LATCH_STIFFNESS, DOC_LATCH_DAMPING = 20000.0, 300.0  # N·m/rad, N·m·s/rad
DOC_LATCH_ZONE = math.radians(3.0)  # the panel within 3 deg of closed
DOC_UNLATCH = math.radians(30.0)  # the handle below 30 deg
DOC_HANDLE_FROM_LATCH_EDGE_M = 0.07
DOC_FINGER_TRAVEL_M = 0.040

# docs/rewards.md.
DOC_SCALES = {"distance": -1.0, "action": 0.1, "motion": 0.05, "task": 10.0, "collision": 1.0}
DOC_LIMIT_MARGIN = 0.9  # "0 inside 90 % of the half-range, -1 at a limit"
DOC_GROUPS = {"S": (0,), "E0": (1,), "E1": (2,), "E2": (3, 4), "W": (5,)}
DOC_SUCCESS_M = 0.02
DOC_GRASP_FRACTION = 0.75  # the handle's grasp point at 3/4 of the lever's length from its pivot
DOC_LINK_RADIUS_M, DOC_PALM_BEHIND_M = 0.05, 0.06
DOC_CHASSIS_SIZE_M = (0.5, 0.4, 0.24)  # the base chassis box (docs/rewards.md, "The base against the panel")
DOC_FINGER_SLACK_M, DOC_AXIS_SLACK_M = 0.004, 0.006
DOC_DOOR_TARGET = math.radians(60.0)

FAR = Placement(platform_distance_m=1.0)  # the swinging panel cannot reach the robot


# ============================================================================= FK and the D-H table
def dh_matrix(a, alpha, d, theta):
    """(i-1)T(i) = Rz(theta)·Tz(d)·Tx(a)·Rx(alpha), docs/robot_and_door.md's convention."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def doc_fk(q):
    T = np.eye(4)
    for (a, alpha, d, offset, _), qi in zip(DOC_DH, q):
        T = T @ dh_matrix(a, math.radians(alpha), d, qi + math.radians(offset))
    return T[:3, 3], T[:3, :3]


def mujoco_grasp_in_frame0(m, d, q):
    d.qpos[[m.jnt_qposadr[m.joint(n).id] for n in DOC_JOINTS]] = q
    mujoco.mj_kinematics(m, d)
    f0, g = m.site("arm_frame0").id, m.site("grasp_site").id
    R0 = d.site_xmat[f0].reshape(3, 3)
    return R0.T @ (d.site_xpos[g] - d.site_xpos[f0]), R0.T @ d.site_xmat[g].reshape(3, 3)


def test_the_documented_dh_table_is_the_arm_mujoco_simulates(scene):
    """docs/robot_and_door.md, "The arm's D-H table": the table's rows, chained with numpy in the
    documented convention, give MuJoCo's grasp-site pose in frame 0 for random configurations;
    MuJoCo's joint ranges are the table's; frame 0 is 0.38 m above the floor. (door_rl's FK and
    the arm's MJCF are both generated from door_rl's own table, so FK-vs-MuJoCo alone cannot
    catch a table that differs from the document.)"""
    scene.reset()
    m, d = scene.model, scene.data
    for name, lo, hi in zip(DOC_JOINTS, DOC_Q_LO, DOC_Q_HI):
        np.testing.assert_allclose(m.joint(name).range, [lo, hi], atol=1e-6, err_msg=name)
    mujoco.mj_kinematics(m, d)
    assert d.site_xpos[m.site("arm_frame0").id][2] == pytest.approx(DOC_FRAME0_HEIGHT_M, abs=1e-9)
    rng = np.random.default_rng(7)
    for q in rng.uniform(DOC_Q_LO, DOC_Q_HI, size=(200, 6)):
        p_doc, R_doc = doc_fk(q)
        p_mj, R_mj = mujoco_grasp_in_frame0(m, d, q)
        np.testing.assert_allclose(p_mj, p_doc, atol=1e-6)
        np.testing.assert_allclose(R_mj, R_doc, atol=1e-6)


def test_fk_error_against_mujoco_is_of_the_documented_size(scene):
    """docs/robot_and_door.md, "Measured": FK vs MuJoCo's grasp-site pose over 1000 random
    configurations, max position error 2.4e-7 m and rotation-entry error 4.5e-7. The reference is
    MuJoCo (float64); the bound is 4x the documented figure (tests/test_kinematics.py's own bound
    is 1e-5, 40x)."""
    scene.reset()
    m, d = scene.model, scene.data
    qs = np.random.default_rng(0).uniform(DOC_Q_LO, DOC_Q_HI, size=(1000, 6))
    pos, rot = jax.jit(kinematics.batched_forward_kinematics)(jnp.asarray(qs, jnp.float32))
    pos, rot = np.asarray(pos, np.float64), np.asarray(rot, np.float64)
    ref = [mujoco_grasp_in_frame0(m, d, q) for q in qs]
    pos_err = max(np.max(np.abs(pos[i] - p)) for i, (p, _) in enumerate(ref))
    rot_err = max(np.max(np.abs(rot[i] - R)) for i, (_, R) in enumerate(ref))
    assert pos_err < 4 * DOC_FK_POS_ERR_M, f"FK position error {pos_err:.3g} m"
    assert rot_err < 4 * DOC_FK_ROT_ERR, f"FK rotation entry error {rot_err:.3g}"


# ============================================================================= the door and the latch
def door_ids(m):
    door, handle = m.joint("door_hinge"), m.joint("handle_hinge")
    return (int(m.jnt_qposadr[door.id]), int(m.jnt_dofadr[door.id]), int(m.jnt_qposadr[handle.id]),
            int(m.jnt_dofadr[handle.id]))


def push(scene, door_nm):
    """An external torque on the panel about its hinge axis (positive: opening), as a body couple."""
    m, d = scene.model, scene.data
    d.xfrc_applied[:] = 0.0
    d.xfrc_applied[m.body("door_panel").id, 3:] = door_nm * d.xaxis[m.joint("door_hinge").id]


def test_door_constants_in_the_mujoco_model_are_the_documented_ones(scene):
    """docs/robot_and_door.md, "The door" and "Physics options", read off MuJoCo's compiled model:
    0.85 x 2.0 x 0.04 m, 15 kg panel, 3 N·m·s/rad damping, 0.3 N·m friction, 0-100 deg; a 0.13 m,
    22 mm lever over 0-60 deg, 7 cm from the latch edge, grasped at 3/4 of its length; 4 ms step,
    implicit-fast, Newton with 4 and 8 line-search iterations, pyramidal cones, 7 contact pairs."""
    scene.reset(placement=FAR)
    m, d = scene.model, scene.data
    panel = m.geom("door_panel_geom").id
    np.testing.assert_allclose(2 * m.geom_size[panel], [DOC_PANEL_SIZE_M[2], DOC_PANEL_SIZE_M[0], DOC_PANEL_SIZE_M[1]],
                               atol=1e-9)
    assert m.body_mass[m.body("door_panel").id] == pytest.approx(DOC_PANEL_MASS_KG)
    door, handle = m.joint("door_hinge"), m.joint("handle_hinge")
    assert m.dof_damping[door.dofadr[0]] == pytest.approx(DOC_HINGE_DAMPING)
    assert m.dof_frictionloss[door.dofadr[0]] == pytest.approx(DOC_HINGE_FRICTION)
    np.testing.assert_allclose(np.degrees(door.range), DOC_HINGE_RANGE_DEG, atol=1e-5)
    np.testing.assert_allclose(np.degrees(handle.range), DOC_HANDLE_RANGE_DEG, atol=1e-5)
    lever = m.geom("handle_lever").id
    assert 2 * m.geom_size[lever, 1] == pytest.approx(DOC_LEVER_LENGTH_M)
    assert 2 * m.geom_size[lever, 0] == pytest.approx(DOC_LEVER_DIAMETER_M)
    pivot, grasp = d.site_xpos[m.site("handle_pivot").id], d.site_xpos[m.site("handle_grasp").id]
    assert np.linalg.norm(grasp - pivot) == pytest.approx(DOC_GRASP_FRACTION * DOC_LEVER_LENGTH_M, abs=1e-9)
    # The handle's axis 7 cm from the panel's latch-side edge, measured along the panel.
    R = d.geom_xmat[panel].reshape(3, 3)
    along = R[:, 1] @ (d.xanchor[handle.id] - d.geom_xpos[panel])
    assert m.geom_size[panel, 1] - abs(along) == pytest.approx(DOC_HANDLE_FROM_LATCH_EDGE_M, abs=1e-9)
    o = m.opt
    assert o.timestep == pytest.approx(0.004)
    assert o.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert o.solver == mujoco.mjtSolver.mjSOL_NEWTON and o.iterations == 4 and o.ls_iterations == 8
    assert o.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert m.npair == 7


def test_latch_torque_applied_to_mujoco_is_the_documented_spring(scene):
    """docs/robot_and_door.md, "The door": the latch is a torsion spring of 20,000 N·m/rad and
    300 N·m·s/rad. The torque the scene hands MuJoCo each step (its `qfrc_applied` on the hinge)
    equals -20000·angle - 300·velocity of the state before the step, and a steady push T leaves
    the panel at T / 20000 rad (MuJoCo's physics; friction 0.3 N·m is the only other static torque)."""
    qdoor, vdoor, _, _ = door_ids(scene.model)
    d = scene.data
    for torque in (100.0, 400.0):
        scene.reset(placement=FAR)
        moving = 0
        for _ in range(150):  # 0.6 s
            push(scene, torque)
            angle, vel = float(d.qpos[qdoor]), float(d.qvel[vdoor])
            scene.step()
            expected = -DOC_LATCH_STIFFNESS * angle - DOC_LATCH_DAMPING * vel
            assert d.qfrc_applied[vdoor] == pytest.approx(expected, rel=1e-9, abs=1e-9)
            moving += abs(vel) > 1e-3
        assert moving > 5  # the damping part was exercised
        # At rest: the spring balances the push, up to the hinge's friction.
        assert abs(d.qvel[vdoor]) < 1e-4
        assert d.qpos[vdoor] == pytest.approx(torque / DOC_LATCH_STIFFNESS,
                                              abs=(DOC_HINGE_FRICTION + 0.5) / DOC_LATCH_STIFFNESS)


def test_latch_holds_up_to_its_3_degree_deflection_and_gives_way_beyond(scene):
    """docs/robot_and_door.md, "The door": the latch holds the panel while it is within 3 deg of
    closed, so a slowly rising push must open the door at 20,000 N·m/rad x 3 deg = 1047 N·m (and
    not before), after which the panel swings freely."""
    qdoor, _, _, _ = door_ids(scene.model)
    d = scene.data
    scene.reset(placement=FAR)
    rate = 500.0  # N·m/s: the lag c·dT/dt / k is 0.15 % of the threshold
    give_way = None
    for i in range(int(3.0 / scene.timestep)):
        torque = rate * i * scene.timestep
        push(scene, torque)
        scene.step()
        if give_way is None:
            if d.qpos[qdoor] > DOC_LATCH_ZONE:
                give_way = torque
                break
            # Inside the zone the panel follows the spring.
            assert d.qpos[qdoor] == pytest.approx(torque / DOC_LATCH_STIFFNESS, abs=5e-4)
    threshold = DOC_LATCH_STIFFNESS * DOC_LATCH_ZONE
    assert give_way is not None, "the latch never gave way"
    assert give_way == pytest.approx(threshold, rel=0.02), f"gave way at {give_way:.0f} N·m, documented {threshold:.0f}"
    # Off the latch a push 20x smaller than its holding torque swings the panel open.
    for _ in range(int(0.5 / scene.timestep)):
        push(scene, 50.0)
        scene.step()
    assert math.degrees(d.qpos[qdoor]) > 10.0


@pytest.mark.parametrize("offset_deg, frees", [(-2.0, False), (2.0, True)])
def test_the_handle_frees_the_panel_past_30_degrees(scene, offset_deg, frees):
    """docs/robot_and_door.md, "The door": "turning the handle past 30 deg frees the panel". The
    handle is held (kinematically) 2 deg below or above 30 deg while 200 N·m pushes the panel:
    below, the panel stays at 200/20000 rad; above, it swings open."""
    qdoor, _, qhandle, vhandle = door_ids(scene.model)
    d = scene.data
    scene.reset(placement=FAR)
    for _ in range(int(0.5 / scene.timestep)):
        d.qpos[qhandle], d.qvel[vhandle] = DOC_UNLATCH + math.radians(offset_deg), 0.0
        push(scene, 200.0)
        scene.step()
    if frees:
        assert math.degrees(d.qpos[qdoor]) > 10.0
    else:
        assert d.qpos[qdoor] == pytest.approx(200.0 / DOC_LATCH_STIFFNESS, abs=5e-4)


@pytest.mark.parametrize("offset_deg, catches", [(-0.3, True), (0.3, False)])
def test_the_latch_catches_a_panel_within_3_degrees_with_the_handle_at_rest(scene, offset_deg, catches):
    """docs/robot_and_door.md, "The door": "closing the panel with the handle at rest latches it
    again" (within 3 deg of closed). A panel left at rest at 2.7 deg is pulled shut by the latch;
    one at 3.3 deg stays where it is (nothing else acts on it)."""
    qdoor, vdoor, qhandle, _ = door_ids(scene.model)
    d = scene.data
    scene.reset(placement=FAR)
    door = DOC_LATCH_ZONE + math.radians(offset_deg)
    d.qpos[qdoor], d.qvel[vdoor] = door, 0.0
    mujoco.mj_forward(scene.model, d)
    push(scene, 0.0)
    scene.step(int(0.5 / scene.timestep))
    assert abs(math.degrees(d.qpos[qhandle])) < 1.0  # the handle stayed at rest
    if catches:
        assert abs(math.degrees(d.qpos[qdoor])) < 0.1
    else:
        assert d.qpos[qdoor] == pytest.approx(door, abs=math.radians(0.05))


def test_the_handle_spring_is_1_5_per_rad_preloaded_from_minus_0_35_rad(scene):
    """docs/robot_and_door.md, "The door": a 1.5 N·m/rad spring with reference -0.35 rad, preloaded
    against the rest stop. Held by a known torque, the handle settles where torque + gravity
    (MuJoCo's `qfrc_bias` at rest) = 1.5·(angle + 0.35); released, it rests on its stop, which
    pushes back with the preload 1.5·0.35 N·m less gravity (MuJoCo's `qfrc_constraint`)."""
    m, d = scene.model, scene.data
    _, _, qhandle, vhandle = door_ids(m)
    for torque in (0.0, 0.9, 1.1):
        scene.reset(placement=FAR)
        push(scene, 0.0)
        for _ in range(int(1.0 / scene.timestep)):
            d.qfrc_applied[vhandle] = torque
            scene.step()
        mujoco.mj_forward(m, d)
        angle, gravity = float(d.qpos[qhandle]), -float(d.qfrc_bias[vhandle])
        assert abs(d.qvel[vhandle]) < 1e-4
        assert 0.05 < gravity < 0.5  # the lever's weight turns it down (positive angles)
        spring = DOC_HANDLE_SPRING * (angle - DOC_HANDLE_SPRINGREF)
        if torque == 0.0:
            assert abs(angle) < math.radians(0.5)
            assert d.qfrc_constraint[vhandle] == pytest.approx(spring - gravity, abs=0.01)
        else:
            assert angle > math.radians(10.0)
            assert torque + gravity == pytest.approx(spring, abs=2e-3)


# ============================================================================= the reward terms, recomputed
class World:
    """One world of a batched MJX state as numpy arrays, looked up by MuJoCo name.

    Positions are MuJoCo Warp's (`site_xpos`, `geom_xpos`, `xpos`, ...). After `mjx.step` they are
    those of its last forward pass, i.e. of the joint angles one 4 ms physics step before the final
    `qpos` (MuJoCo integrates after computing them); the env's reward sees the same ones.
    """

    def __init__(self, m: mujoco.MjModel, state, i: int, door_width_m: float):
        ps = state.pipeline_state
        self.m = m
        take = lambda x: np.asarray(x[i], np.float64)
        self.qpos, self.qvel, self.ctrl = take(ps.qpos), take(ps.qvel), take(ps.ctrl)
        self.site_xpos, self.site_xmat = take(ps.site_xpos), take(ps.site_xmat).reshape(-1, 3, 3)
        self.geom_xpos, self.geom_xmat = take(ps.geom_xpos), take(ps.geom_xmat).reshape(-1, 3, 3)
        self.xpos, self.xanchor, self.xaxis = take(ps.xpos), take(ps.xanchor), take(ps.xaxis)
        self.door_width_m = door_width_m

    def joint(self, name):
        return self.qpos[self.m.jnt_qposadr[self.m.joint(name).id]]

    def site(self, name):
        return self.site_xpos[self.m.site(name).id]

    def arm_q(self):
        return np.array([self.joint(n) for n in DOC_JOINTS])

    def arm_targets(self):
        return np.array([self.ctrl[self.m.actuator(n).id] for n in DOC_JOINTS])

    def panel(self):
        """Centre, rotation and half-sizes (docs: 0.04 m thick, 2.0 m high, this door's width)."""
        g = self.m.geom("door_panel_geom").id
        half = 0.5 * np.array([DOC_PANEL_SIZE_M[2], self.door_width_m, DOC_PANEL_SIZE_M[1]])
        return self.geom_xpos[g], self.geom_xmat[g], half


def doc_fingers_closed(w: World) -> bool:
    """docs/rewards.md: commanded shut, the fingers stopped at the lever's radius (between half of
    it and 4 mm more), the grasp point within 6 mm of the lever's surface along its axis."""
    r = 0.5 * DOC_LEVER_DIAMETER_M
    commanded_shut = w.ctrl[w.m.actuator("gripper").id] < 0.5 * DOC_FINGER_TRAVEL_M
    opening = w.joint("finger_left")
    stopped = 0.5 * r < opening < r + DOC_FINGER_SLACK_M
    lever = w.m.geom("handle_lever").id
    c, axis = w.geom_xpos[lever], w.geom_xmat[lever][:, 2]
    p = w.site("grasp_site") - c
    t = np.clip(p @ axis, -0.5 * DOC_LEVER_LENGTH_M, 0.5 * DOC_LEVER_LENGTH_M)
    on_axis = np.linalg.norm(p - t * axis) < r + DOC_AXIS_SLACK_M
    return bool(commanded_shut and stopped and on_axis)


def _corners(c, R, half):
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)
    return c + (signs * half) @ R.T


def doc_boxes_overlap(box_a, box_b) -> bool:
    """Two boxes overlap unless their corners' projections separate on one of the 15 axes (each
    box's three axes and their nine cross products), checked by projecting all 16 corners."""
    ca, cb = _corners(*box_a), _corners(*box_b)
    axes = [box_a[1][:, k] for k in range(3)] + [box_b[1][:, k] for k in range(3)]
    axes += [np.cross(box_a[1][:, i], box_b[1][:, j]) for i in range(3) for j in range(3)]
    for ax in axes:
        if np.linalg.norm(ax) < 1e-9:
            continue
        pa, pb = ca @ ax, cb @ ax
        if pa.max() < pb.min() or pb.max() < pa.min():
            return False
    return True


def doc_base_contact(w: World) -> bool:
    """docs/rewards.md, "The base against the panel": the base's 0.5 x 0.4 x 0.24 m chassis box
    overlapping the panel's box."""
    g = w.m.geom("base_chassis").id
    chassis = (w.geom_xpos[g], w.geom_xmat[g], 0.5 * np.array(DOC_CHASSIS_SIZE_M))
    return doc_boxes_overlap(chassis, w.panel())


def doc_collision(w: World) -> float:
    """docs/rewards.md's R_c: a probe inside the panel's box grown by 5 cm on every side, or (new
    configs: "The base against the panel") the base's chassis box overlapping the panel's box."""
    m = w.m
    elbow, wrist = w.xpos[m.body("link3").id], w.xpos[m.body("link5").id]
    approach = w.site_xmat[m.site("grasp_site").id][:, 2]
    palm = w.site("grasp_site") - DOC_PALM_BEHIND_M * approach
    c, R, half = w.panel()
    probes = (elbow, 0.5 * (elbow + wrist), wrist, palm)
    arm = any(np.all(np.abs(R.T @ (p - c)) < half + DOC_LINK_RADIUS_M) for p in probes)
    return float(arm or doc_base_contact(w))


def doc_action_term(q):
    q_hat = 2.0 * (q - DOC_Q_LO) / (DOC_Q_HI - DOC_Q_LO) - 1.0
    # "-1 at a limit": a joint a hair past its soft limit counts as at it.
    excess = np.minimum(np.maximum(np.abs(q_hat) - DOC_LIMIT_MARGIN, 0.0) / (1.0 - DOC_LIMIT_MARGIN), 1.0)
    per_joint = -(excess**2)
    return sum(float(np.sum(per_joint[list(idx)])) for idx in DOC_GROUPS.values())


def doc_common_terms(w: World, prev_targets, action, joint_step):
    """R_d, R_a, R_m and R_c of docs/rewards.md from one world's state after the step.

    The commanded targets are the previous ones plus action x joint step, kept inside the D-H
    table's ranges (a servo target outside a joint's range is never commanded; docs/rewards.md
    does not spell this out)."""
    targets = np.clip(prev_targets + np.asarray(action[:6]) * np.asarray(joint_step), DOC_Q_LO, DOC_Q_HI)
    # The commanded joint targets are what MuJoCo's servos got.
    np.testing.assert_allclose(w.arm_targets(), targets, atol=1e-6)
    return {
        "distance": float(np.linalg.norm(w.site("grasp_site") - w.site("handle_grasp"))),
        "action": doc_action_term(w.arm_q()),
        "motion": -float(np.sum(np.abs(targets - prev_targets))),
        "collision": doc_collision(w),
    }


def doc_reward(terms, sparse=False):
    s = DOC_SCALES
    if sparse:
        return s["task"] * terms["task"] - s["collision"] * terms["collision"]
    return (s["distance"] * terms["distance"] + s["action"] * terms["action"] + s["motion"] * terms["motion"]
            + s["task"] * terms["task"] - s["collision"] * terms["collision"])


def rodrigues(axis, angle):
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


_ik = None


def arm_joints_for(w: World, target, z6, y6):
    """Arm joints (by IK, a tool here: the reference never depends on it) putting the grasp point at
    `target` with approach axis z6 and closing axis y6 (world frame)."""
    global _ik
    if _ik is None:
        _ik = jax.jit(kinematics.solve_ik)
    f0 = w.m.site("arm_frame0").id
    p0, R0 = w.site_xpos[f0], w.site_xmat[f0]
    rot = np.stack([np.cross(y6, z6), y6, z6], axis=1)
    res = _ik(jnp.asarray(R0.T @ (target - p0), jnp.float32), jnp.asarray(R0.T @ rot, jnp.float32),
              jnp.asarray(Q_HOME, jnp.float32))
    assert bool(res.success), f"IK failed: {float(res.position_error_m):.2g} m"
    return np.asarray(res.q, np.float64)


def panel_axes(w: World):
    """The panel's centre, outward normal (toward the robot), direction along it toward the robot, and up."""
    c, R, _ = w.panel()
    p0 = w.site("arm_frame0")
    normal = R[:, 0] * np.sign(R[:, 0] @ (p0 - c))
    along = R[:, 1] * np.sign(R[:, 1] @ (p0 - c))
    return c, normal, along, R[:, 2]


def grasp_joints(w: World, handle_angle=0.0, past_axis_m=0.0):
    """Joints putting the grasp point on the handle's grasp point (moved `past_axis_m` further in,
    toward the panel) with the handle turned by `handle_angle`: approach straight into the panel,
    fingers closing across the lever."""
    m = w.m
    handle = m.joint("handle_hinge").id
    turn = rodrigues(w.xaxis[handle], handle_angle)
    anchor = w.xanchor[handle]
    target = anchor + turn @ (w.site("handle_grasp") - anchor)
    lever_axis = turn @ w.geom_xmat[m.geom("handle_lever").id][:, 2]
    _, normal, _, _ = panel_axes(w)
    z6 = -normal
    y6 = np.cross(z6, lever_axis)
    y6 = y6 / np.linalg.norm(y6) * np.sign(y6[2])
    return arm_joints_for(w, target + past_axis_m * z6, z6, y6)


def palm_near_panel_joints(w: World, gap_m=0.04):
    """Joints putting the palm's centre `gap_m` off the panel's face (hand tilted 60° from the normal,
    away from the handle): inside the documented 5 cm radius, the other probes outside it."""
    c, normal, along, up = panel_axes(w)
    spot = c + (0.5 * DOC_PANEL_SIZE_M[2] + gap_m) * normal + 0.2 * along - 0.2 * up
    z6 = -0.5 * normal + math.sqrt(0.75) * along
    return arm_joints_for(w, spot + DOC_PALM_BEHIND_M * z6, z6, up)


def q_from_normalized(q_hat):
    return DOC_Q_LO + 0.5 * (np.asarray(q_hat) + 1.0) * (DOC_Q_HI - DOC_Q_LO)


# Near-limit arm pose (normalized joint angles): three joints past the 90 % margin, wrist roll at 0.99.
NEAR_LIMITS = np.array([0.95, -0.2, 0.3, 0.99, -0.96, 0.5])


def prepare(env, state, edits: dict):
    """The batched state with some worlds' joints, velocities, controls and targets replaced.

    edits: world -> dict with any of "arm" [6], "handle", "door", "door_vel", "fingers" (opening, m).
    The targets (info["q_target"] and the servo controls) follow the arm joints.
    """
    m = env.mj_model
    ps = state.pipeline_state
    qpos, qvel, ctrl = np.array(ps.qpos), np.array(ps.qvel), np.array(ps.ctrl)
    q_target = np.array(state.info["q_target"])
    qadr = lambda n: m.jnt_qposadr[m.joint(n).id]
    vadr = lambda n: m.jnt_dofadr[m.joint(n).id]
    arm_q = [qadr(n) for n in DOC_JOINTS]
    arm_act = [m.actuator(n).id for n in DOC_JOINTS]
    for i, e in edits.items():
        qvel[i] = 0.0
        if "arm" in e:
            qpos[i, arm_q] = e["arm"]
            ctrl[i, arm_act] = e["arm"]
            q_target[i] = e["arm"]
        if "fingers" in e:
            qpos[i, [qadr("finger_left"), qadr("finger_right")]] = e["fingers"]
            ctrl[i, m.actuator("gripper").id] = 0.0
        if "handle" in e:
            qpos[i, qadr("handle_hinge")] = e["handle"]
        if "door" in e:
            qpos[i, qadr("door_hinge")] = e["door"]
            qvel[i, vadr("door_hinge")] = e.get("door_vel", 0.0)
    ps = ps.replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel), ctrl=jnp.asarray(ctrl))
    return state.replace(pipeline_state=ps, info={**state.info, "q_target": jnp.asarray(q_target, jnp.float32)})


def env_metrics(state, i):
    return {k[len("reward/"):]: float(v[i]) for k, v in state.metrics.items() if k.startswith("reward/")}


def widths(state):
    return np.asarray(state.info["door_params"]["door_width_m"], np.float64)


def assert_terms_match(doc, env_terms, world):
    for k, v in doc.items():
        assert env_terms[k] == pytest.approx(v, abs=2e-6), f"world {world}: reward/{k} {env_terms[k]!r}, documented {v!r}"


class Batch:
    """An env, its sparse twin, and their jitted, vmapped reset and step (shared by a module)."""

    def __init__(self, name, worlds):
        self.env = envs.make(name, impl="warp", max_worlds=worlds)
        self.sparse = envs.make(name, impl="warp", max_worlds=worlds, sparse_reward=True)
        self.reset = jax.jit(jax.vmap(self.env.reset))
        self.step = jax.jit(jax.vmap(self.env.step))
        self.sparse_step = jax.jit(jax.vmap(self.sparse.step))
        self.keys = jax.random.split(jax.random.PRNGKey(5), worlds)


# DoorReach worlds: 0 normal start; 1 gripper closed on the lever at the grasp point; 2 joints near
# their limits; 3 the palm 4 cm off the panel; 4 and 5 the gripper closed on the lever with the grasp
# point 1.5 cm and 1.9 cm past its axis (the documented bound is the lever's radius + 6 mm = 1.7 cm).
REACH_WORLDS = 6
OPEN_WORLDS = 4  # 0: normal; 1: grasped, handle turned 20 deg; 2: door swinging at 40 deg, joints near limits; 3: door at 62 deg


@pytest.fixture(scope="module")
def reach_batch():
    return Batch("DoorReach", REACH_WORLDS)


@pytest.fixture(scope="module")
def open_batch():
    return Batch("DoorOpen", OPEN_WORLDS)


def reach_actions(env):
    a = np.array(jax.random.uniform(jax.random.PRNGKey(1), (REACH_WORLDS, env.action_size), minval=-1, maxval=1))
    a[[1, 3, 4, 5], :6], a[[1, 4, 5], 6] = 0.0, -1.0  # hold the pose; gripper shut on the lever
    a[2, 3], a[2, 6] = 1.0, -1.0  # wrist roll pushed into its limit (the target clips), gripper shut
    return jnp.asarray(a, jnp.float32)


def test_door_reach_step_rewards_are_the_documented_terms(reach_batch):
    """docs/rewards.md, table and "Sparse mode", for a DoorReach step: R_d = ‖grasp point − handle
    grasp point‖; R_a = Σ −((|q̂| − 0.9)/0.1)² over joints past 90 % of their half-range (the D-H
    table's ranges); R_m = −Σ|Δq_target|; R_t = 1 iff within 2 cm with the fingers closed on the
    lever (commanded shut, stopped between half the lever's radius and 4 mm more, grasp point within
    6 mm of the lever's surface); R_c the probes-in-the-grown-panel test; reward = −1·R_d + 0.1·R_a
    + 0.05·R_m + 10·R_t − 1·R_c, and in sparse mode 10·R_t − 1·R_c. Every term is recomputed with
    numpy from the MuJoCo state (positions by name) and compared with `metrics["reward/<term>"]`,
    `info["fingers_closed"]` and the reward."""
    b, env, m = reach_batch, reach_batch.env, reach_batch.env.mj_model
    s0 = b.reset(b.keys)
    w = [World(m, s0, i, widths(s0)[i]) for i in range(REACH_WORLDS)]
    shut = 0.5 * DOC_LEVER_DIAMETER_M
    s0 = prepare(env, s0, {1: {"arm": grasp_joints(w[1]), "fingers": shut},
                           2: {"arm": q_from_normalized(NEAR_LIMITS)},
                           3: {"arm": palm_near_panel_joints(w[3])},
                           4: {"arm": grasp_joints(w[4], past_axis_m=0.015), "fingers": shut},
                           5: {"arm": grasp_joints(w[5], past_axis_m=0.019), "fingers": shut}})
    prev_targets = np.asarray(s0.info["q_target"], np.float64)
    actions = reach_actions(env)
    s1, s1_sparse = b.step(s0, actions), b.sparse_step(s0, actions)
    for i in range(REACH_WORLDS):
        w = World(m, s1, i, widths(s1)[i])
        doc = doc_common_terms(w, prev_targets[i], np.asarray(actions[i]), env.config.joint_step_rad)
        closed = doc_fingers_closed(w)
        doc["task"] = float(doc["distance"] < DOC_SUCCESS_M and closed)
        assert bool(s1.info["fingers_closed"][i]) == closed, i
        assert_terms_match(doc, env_metrics(s1, i), i)
        assert float(s1.reward[i]) == pytest.approx(doc_reward(doc), abs=2e-5), i
        # Sparse mode: the same physics, the reward of two terms only.
        assert float(s1_sparse.reward[i]) == pytest.approx(doc_reward(doc, sparse=True), abs=2e-5), i
        # Each world exercises what it was set up for.
        if i in (1, 4):
            assert doc["task"] == 1.0 and float(s1.done[i]) == 1.0
        if i == 2:
            assert doc["action"] < -0.5 and doc["motion"] < 0.0
            assert w.arm_targets()[3] == pytest.approx(DOC_Q_HI[3], abs=1e-6)  # the target clipped at the limit
        if i == 3:
            assert doc["collision"] == 1.0
        if i == 5:  # within 2 cm, the fingers on the lever, but the grasp point too far past its axis
            assert doc["distance"] < DOC_SUCCESS_M and not closed and doc["task"] == 0.0
            assert 0.5 * shut < w.joint("finger_left") < shut + DOC_FINGER_SLACK_M


def doc_potential(w: World):
    """docs/rewards.md, "DoorOpen: staged shaping":
    Φ = 0.2·grasped + 0.3·grasped·min(handle/30°, 1) + 0.5·min(door/target, 1).

    The ratios are also kept at or above 0, which the document does not write: MuJoCo's soft
    stops let a handle at rest sit at about -0.6° and a latched panel at about -1e-5 rad, and the
    env clips there (a stage cannot be less than not begun).
    """
    grasped = float(doc_fingers_closed(w))
    handle, door = w.joint("handle_hinge"), w.joint("door_hinge")
    turned = min(max(handle / DOC_UNLATCH, 0.0), 1.0)
    swung = min(max(door / DOC_DOOR_TARGET, 0.0), 1.0)
    return 0.2 * grasped + 0.3 * grasped * turned + 0.5 * swung


def open_actions(env, seed):
    a = np.array(jax.random.uniform(jax.random.PRNGKey(seed), (OPEN_WORLDS, env.action_size), minval=-1, maxval=1))
    a[1, :6], a[1, 6], a[1, 7:] = 0.0, -1.0, 0.0  # hold the grasp, gripper shut, base still
    a[2, 3] = 1.0  # wrist roll pushed into its limit
    return jnp.asarray(a, jnp.float32)


@pytest.fixture(scope="module")
def open_steps(open_batch):
    """Two steps (A, B) of the prepared DoorOpen worlds; B is the step whose rewards are checked."""
    b, env, m = open_batch, open_batch.env, open_batch.env.mj_model
    s0 = b.reset(b.keys)
    handle_turn = math.radians(20.0)
    grasp_q = grasp_joints(World(m, s0, 1, widths(s0)[1]), handle_turn)
    s0 = prepare(env, s0, {1: {"arm": grasp_q, "fingers": 0.5 * DOC_LEVER_DIAMETER_M, "handle": handle_turn},
                           2: {"arm": q_from_normalized(NEAR_LIMITS), "door": math.radians(40.0), "door_vel": 1.0},
                           3: {"door": math.radians(62.0)}})
    a_A, a_B = open_actions(env, 2), open_actions(env, 3)
    s_A = b.step(s0, a_A)
    return s_A, a_B, b.step(s_A, a_B)


def test_door_open_step_rewards_are_the_documented_terms_and_potential_change(open_batch, open_steps):
    """docs/rewards.md, "DoorOpen: staged shaping" and "Sparse mode", for a DoorOpen step: R_d, R_a,
    R_m, R_c as for DoorReach; r_t = Φ(s_{t+1}) − Φ(s_t) + 1·success with
    Φ = 0.2·grasped + 0.3·grasped·min(handle/30°, 1) + 0.5·min(door/60°, 1), success = door ≥ 60°;
    the raw Φ logged as reward/progress; sparse mode: reward = 10·success − 1·R_c. Φ of both states
    is recomputed with numpy from their MuJoCo joint angles and finger geometry (not the env's
    stored potential)."""
    b, env, m = open_batch, open_batch.env, open_batch.env.mj_model
    s_A, a_B, s_B = open_steps
    s_B_sparse = b.sparse_step(s_A, a_B)
    base_contact = np.asarray(jax.vmap(env.eval_signals)(s_B)["base_contact"])  # the evaluation's own split
    prev_targets = np.asarray(s_A.info["q_target"], np.float64)
    for i in range(OPEN_WORLDS):
        w_A, w_B = World(m, s_A, i, widths(s_A)[i]), World(m, s_B, i, widths(s_B)[i])
        doc = doc_common_terms(w_B, prev_targets[i], np.asarray(a_B[i]), env.config.joint_step_rad)
        np.testing.assert_allclose(w_A.arm_targets(), prev_targets[i], atol=1e-6)
        success = float(w_B.joint("door_hinge") >= DOC_DOOR_TARGET)
        phi_A, phi_B = doc_potential(w_A), doc_potential(w_B)
        doc.update(task=phi_B - phi_A + success, progress=phi_B, success=success)
        assert_terms_match(doc, env_metrics(s_B, i), i)
        assert bool(base_contact[i]) == doc_base_contact(w_B), i
        if i == 2:  # the door set 40° open swings into the platform: the chassis's contact counts
            assert doc["collision"] == 1.0 and base_contact[i]
        assert float(s_B.reward[i]) == pytest.approx(doc_reward(doc), abs=2e-5), i
        sparse = dict(doc, task=success)
        assert float(s_B_sparse.reward[i]) == pytest.approx(doc_reward(sparse, sparse=True), abs=2e-5), i
        if i == 1:  # grasped with the handle turned: both grasp stages exercised
            assert doc_fingers_closed(w_A) and doc_fingers_closed(w_B)
            assert 0.2 + 0.3 * 0.3 < phi_B < 0.5
        if i == 2:
            assert doc["action"] < -0.5 and abs(phi_B - phi_A) > 1e-3  # the swing moved Φ
        if i == 3:
            assert success == 1.0 and float(s_B_sparse.reward[i]) > 8.0


def test_stages_done_when_door_open_follow_the_documented_ramp():
    """docs/rewards.md, "stages kept off the latch": with `stages_done_when_door_open`,
    grasped -> max(grasped, o) and grasped·turned -> max(grasped·turned, o), o = min(door/3°, 1),
    so Φ = 0.5 + 0.5·swung from 3° on whatever the fingers do; unchanged on the latch. The
    potential is recomputed from the formula for doors inside and past the 3° ramp (the
    existing test checks 0° and 40° only)."""
    env = envs.make("DoorOpen", impl="warp", max_worlds=1, stages_done_when_door_open=True)
    m = env.mj_model
    qpos0 = np.asarray(m.qpos0, np.float32)
    info = {"achieved_goal": jnp.zeros(3), "desired_goal": jnp.ones(3), "q_target": jnp.zeros(6),
            "progress": jnp.zeros(()), "collision": jnp.asarray(False)}
    for door_deg in (0.0, 1.0, 2.0, 2.9, 4.0, 30.0):
        for handle_deg in (0.0, 10.0, 45.0):
            for grasped in (False, True):
                qpos = qpos0.copy()
                qpos[m.jnt_qposadr[m.joint("door_hinge").id]] = math.radians(door_deg)
                qpos[m.jnt_qposadr[m.joint("handle_hinge").id]] = math.radians(handle_deg)
                data = mujoco.MjData(m)  # the model's own kinematics at these joint angles
                data.qpos[:] = qpos
                mujoco.mj_forward(m, data)
                terms = env._reward_terms(data, {**info, "fingers_closed": jnp.asarray(grasped)}, jnp.zeros(10),
                                          jnp.zeros(6))
                o = min(math.radians(door_deg) / DOC_LATCH_ZONE, 1.0)
                g = max(float(grasped), o)
                gt = max(float(grasped) * min(math.radians(handle_deg) / DOC_UNLATCH, 1.0), o)
                phi = 0.2 * g + 0.3 * gt + 0.5 * min(math.radians(door_deg) / DOC_DOOR_TARGET, 1.0)
                assert float(terms["progress"]) == pytest.approx(phi, abs=1e-6), (door_deg, handle_deg, grasped)


# ============================================================================= resume
def test_a_door_env_state_saved_and_restored_continues_bit_for_bit(open_batch, open_steps):
    """design.md ("Training state and checkpoints"): a checkpoint keeps the physics state proper and
    recomputes the derived quantities on restore, so a run continues exactly. tests/test_checkpoint.py
    shows it for PointReach; here for DoorOpen: state A's physics arrays taken to the host (as a
    checkpoint stores them), restored into another world's state, then stepped, must give the same
    step B as the uninterrupted state, bit for bit (the reference is the run that was never saved)."""
    b, env = open_batch, open_batch.env
    s_A, a_B, s_B = open_steps
    saved = jax.tree_util.tree_map(np.asarray, env.physics_checkpoint(s_A.pipeline_state))
    template = b.reset(jax.random.split(jax.random.PRNGKey(99), OPEN_WORLDS)).pipeline_state
    restore = jax.jit(jax.vmap(env.physics_restore))
    restored = s_A.replace(pipeline_state=restore(template, jax.tree_util.tree_map(jnp.asarray, saved), s_A.info))
    s_B2 = b.step(restored, a_B)
    for name in ("obs", "reward", "done"):
        np.testing.assert_array_equal(np.asarray(getattr(s_B2, name)), np.asarray(getattr(s_B, name)), err_msg=name)
    for k in s_B.metrics:
        np.testing.assert_array_equal(np.asarray(s_B2.metrics[k]), np.asarray(s_B.metrics[k]), err_msg=k)
    for f in saved:
        np.testing.assert_array_equal(np.asarray(getattr(s_B2.pipeline_state, f)),
                                      np.asarray(getattr(s_B.pipeline_state, f)), err_msg=f)
    # The template really was another state (so the restore did the work).
    assert not np.array_equal(np.asarray(template.qpos), np.asarray(s_A.pipeline_state.qpos))
