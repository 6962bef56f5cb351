"""D-H kinematics: FK against MuJoCo, the generated MJCF, the Jacobian, IK, and bad tables."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from door_rl.robot import arm_mjcf, assets
from door_rl.robot.kinematics import (
    ARM_DH,
    DHTable,
    DHTableError,
    IKConfig,
    IKResult,
    batched_forward_kinematics,
    batched_solve_ik,
    forward_kinematics,
    geometric_jacobian,
    select_best_ik,
    solve_ik_restarts,
)


def random_configs(rng, n, margin=0.0):
    lo, hi = np.asarray(ARM_DH.q_min_rad) + margin, np.asarray(ARM_DH.q_max_rad) - margin
    return rng.uniform(lo, hi, size=(n, 6))


def mujoco_grasp_pose_in_frame0(scene, q):
    """The grasp site's pose in the arm's D-H frame 0, from MuJoCo."""
    m, d = scene.model, scene.data
    d.qpos[scene.ids.arm_qpos] = q
    mujoco.mj_kinematics(m, d)
    o0 = d.site_xpos[scene.ids.frame0_site]
    R0 = d.site_xmat[scene.ids.frame0_site].reshape(3, 3)
    p = R0.T @ (d.site_xpos[scene.ids.grasp_site] - o0)
    R = R0.T @ d.site_xmat[scene.ids.grasp_site].reshape(3, 3)
    return p, R


def test_fk_matches_mujoco_site_for_1000_configs(scene):
    scene.reset()
    rng = np.random.default_rng(0)
    qs = random_configs(rng, 1000)
    # Move the base too: frame 0 must carry the base pose, FK is relative to it.
    scene.data.qpos[scene.ids.base_qpos] = [0.3, -0.2, 0.7]
    pos, rot = jax.jit(batched_forward_kinematics)(jnp.asarray(qs, jnp.float32))
    pos, rot = np.asarray(pos), np.asarray(rot)
    max_pos = max_rot = 0.0
    for i, q in enumerate(qs):
        p_mj, R_mj = mujoco_grasp_pose_in_frame0(scene, q)
        max_pos = max(max_pos, float(np.max(np.abs(pos[i] - p_mj))))
        max_rot = max(max_rot, float(np.max(np.abs(rot[i] - R_mj))))
    assert max_pos < 1e-5, f"FK position error {max_pos:.3g} m"
    assert max_rot < 1e-5, f"FK rotation entry error {max_rot:.3g}"


def test_fk_is_eq2_origin_of_frame6():
    # At q = 0 the offsets put the boom vertical and the jib and gripper horizontal: the grasp
    # point lies d1 + a2 above and d4 + d6 in front of frame 0, approach along +x.
    p, R = forward_kinematics(jnp.zeros(6))
    np.testing.assert_allclose(np.asarray(p), [0.45 + 0.15, 0.0, 0.30 + 0.50], atol=1e-6)
    np.testing.assert_allclose(np.asarray(R[:, 2]), [1.0, 0.0, 0.0], atol=1e-6)


def test_arm_xml_is_generated_from_the_dh_table():
    on_disk = assets.xml_path(assets.ARM_XML).read_text()
    assert on_disk == arm_mjcf.arm_mjcf(), "xml/arm.xml is stale: run `python -m door_rl.robot.arm_mjcf`"


def test_mujoco_joint_ranges_follow_the_table(scene):
    m = scene.model
    for i, name in enumerate(ARM_DH.joint_names):
        np.testing.assert_allclose(m.joint(name).range, [ARM_DH.q_min_rad[i], ARM_DH.q_max_rad[i]], atol=1e-9)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    q = jnp.asarray(random_configs(rng, 1, margin=0.2)[0])
    J = np.asarray(geometric_jacobian(q))
    eps = 1e-3
    p0, R0 = forward_kinematics(q)
    for i in range(6):
        dq = jnp.zeros(6).at[i].set(eps)
        p1, R1 = forward_kinematics(q + dq)
        np.testing.assert_allclose((np.asarray(p1) - np.asarray(p0)) / eps, J[:3, i], atol=2e-3)
        # Angular part: the skew part of R1 R0^T / eps.
        W = (np.asarray(R1) @ np.asarray(R0).T - np.eye(3)) / eps
        np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], J[3:, i], atol=2e-3)


@pytest.fixture(scope="module")
def ik_solver():
    """IK with restarts, batched over targets: (pos [B,3], rot [B,3,3], q0 [B,6], keys [B]) -> IKResult."""
    solve = lambda p, r, q0, k: solve_ik_restarts(p, r, q0, k)
    return jax.jit(jax.vmap(solve))


def test_local_ik_converges_from_nearby_starts():
    rng = np.random.default_rng(2)
    q_true = random_configs(rng, 256, margin=0.05)
    p, R = batched_forward_kinematics(jnp.asarray(q_true, jnp.float32))
    # 0.3 rad (per joint, std) away from a solution, as in a control loop: plain DLS suffices.
    q0 = np.clip(q_true + rng.normal(0.0, 0.3, q_true.shape), ARM_DH.q_min_rad, ARM_DH.q_max_rad)
    res = jax.jit(lambda p, r, q: batched_solve_ik(p, r, q, ARM_DH, IKConfig()))(p, R, jnp.asarray(q0, jnp.float32))
    assert np.mean(np.asarray(res.position_error_m) < 1e-3) >= 0.97


def test_ik_reaches_random_reachable_poses_below_1mm(ik_solver):
    rng = np.random.default_rng(3)
    n = 256
    q_true = random_configs(rng, n, margin=0.05)
    p, R = batched_forward_kinematics(jnp.asarray(q_true, jnp.float32))
    # Start from the middle of the joint ranges, far from the solution.
    q0 = jnp.zeros((n, 6))
    res = ik_solver(p, R, q0, jax.random.split(jax.random.PRNGKey(0), n))
    pos_err = np.asarray(res.position_error_m)
    assert np.max(pos_err) < 1e-3, f"worst IK position error {np.max(pos_err):.3g} m"
    assert np.mean(np.asarray(res.success)) >= 0.99
    # The returned configuration really reaches the target (not just the reported error).
    p_back, _ = batched_forward_kinematics(res.q)
    assert np.max(np.linalg.norm(np.asarray(p_back) - np.asarray(p), axis=-1)) < 1e-3
    assert np.all(np.asarray(res.q) >= np.asarray(ARM_DH.q_min_rad) - 1e-6)
    assert np.all(np.asarray(res.q) <= np.asarray(ARM_DH.q_max_rad) + 1e-6)


def test_ik_position_only_from_home_in_the_door_workspace():
    from door_rl.sim import Q_HOME

    rng = np.random.default_rng(3)
    # Grasp points 0.8-1.2 m above the floor (mount at 0.38 m), 0.3-0.75 m in front of the waist.
    n = 128
    targets = np.stack(
        [rng.uniform(0.3, 0.75, n), rng.uniform(-0.2, 0.2, n), rng.uniform(0.8, 1.2, n) - 0.38], axis=1
    )
    solve = jax.jit(lambda p, q0: batched_solve_ik(p, None, q0, ARM_DH, IKConfig(iterations=100)))
    res = solve(jnp.asarray(targets, jnp.float32), jnp.broadcast_to(jnp.asarray(Q_HOME, jnp.float32), (n, 6)))
    assert np.max(np.asarray(res.position_error_m)) < 1e-3
    assert np.all(np.asarray(res.success))


def test_ik_flags_unreachable_targets(ik_solver):
    rng = np.random.default_rng(4)
    n = 64
    directions = rng.normal(size=(n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    shoulder = np.array([0.0, 0.0, ARM_DH.d_m[0]])
    reach = ARM_DH.a_m[1] + ARM_DH.d_m[3] + ARM_DH.d_m[5]  # fully stretched, 1.10 m
    far = shoulder + directions * rng.uniform(1.2 * reach, 2.0 * reach, size=(n, 1))
    R = jnp.broadcast_to(jnp.eye(3), (n, 3, 3))
    res = ik_solver(jnp.asarray(far, jnp.float32), R, jnp.zeros((n, 6)), jax.random.split(jax.random.PRNGKey(1), n))
    assert not np.any(np.asarray(res.success))
    assert np.min(np.asarray(res.position_error_m)) > 0.05


def test_fk_and_ik_are_vmappable_and_jittable():
    q = jnp.zeros((3, 6))
    p, R = jax.jit(jax.vmap(forward_kinematics))(q)
    assert p.shape == (3, 3) and R.shape == (3, 3, 3)
    J = jax.vmap(geometric_jacobian)(q)
    assert J.shape == (3, 6, 6)


@pytest.mark.parametrize(
    "field, bad",
    [("a_m", (0.0,) * 5), ("alpha_rad", (0.0,) * 7), ("d_m", ((0.0, 1.0),) * 6), ("theta_offset_rad", ("x",) * 6)],
)
def test_dh_table_of_wrong_shape_names_the_field(field, bad):
    kwargs = {f: getattr(ARM_DH, f) for f in ("a_m", "alpha_rad", "d_m", "theta_offset_rad", "q_min_rad", "q_max_rad")}
    kwargs[field] = bad
    with pytest.raises(DHTableError, match=field):
        DHTable(**kwargs)


def test_dh_rows_of_wrong_shape_and_bad_limits():
    with pytest.raises(DHTableError, match=r"rows must have shape \(6, 4\)"):
        DHTable.from_rows(np.zeros((6, 3)), np.zeros((6, 2)))
    with pytest.raises(DHTableError, match=r"joint limits must have shape"):
        DHTable.from_rows(np.zeros((6, 4)), np.zeros((5, 2)))
    limits = np.tile([-1.0, 1.0], (6, 1))
    limits[2] = [1.0, -1.0]
    with pytest.raises(DHTableError, match=r"q_min_rad\[2\]"):
        DHTable.from_rows(np.zeros((6, 4)), limits)
    with pytest.raises(DHTableError, match="finite"):
        DHTable.from_rows(np.full((6, 4), math.nan), np.tile([-1.0, 1.0], (6, 1)))


# The pose of the "IK returns NaN for a reachable pose" report: the weighted Jacobian's smallest
# singular value there is ~9e-5, and several restarts converged to 1e-7 m and then turned NaN.
NAN_REPORT_Q = np.array([-1.0098, 1.0423, -0.7403, 0.1421, -0.0616, -0.3162])


def assert_finite_within_limits(q):
    q = np.asarray(q)
    assert np.all(np.isfinite(q)), f"{np.sum(~np.all(np.isfinite(q), axis=-1))} non-finite IK results"
    assert np.all(q >= np.asarray(ARM_DH.q_min_rad) - 1e-6)
    assert np.all(q <= np.asarray(ARM_DH.q_max_rad) + 1e-6)


def test_ik_solves_the_near_singular_pose_that_returned_nan(ik_solver):
    # Batch of 64 (the shape `test_ik_flags_unreachable_targets` compiled): the same target
    # under 64 restart keys, so the result does not hinge on one lucky draw of starts.
    n = 64
    p, R = forward_kinematics(jnp.asarray(NAN_REPORT_Q, jnp.float32))
    res = ik_solver(
        jnp.broadcast_to(p, (n, 3)), jnp.broadcast_to(R, (n, 3, 3)), jnp.zeros((n, 6)),
        jax.random.split(jax.random.PRNGKey(0), n),
    )
    assert_finite_within_limits(res.q)
    assert np.all(np.asarray(res.success))
    assert np.max(np.asarray(res.position_error_m)) < IKConfig().position_tol_m
    p_back, _ = batched_forward_kinematics(res.q)
    assert np.max(np.linalg.norm(np.asarray(p_back) - np.asarray(p), axis=-1)) < IKConfig().position_tol_m


def near_singular_configs(rng, n):
    """FK-able configurations at the arm's singularities: wrist nearly straight (q5 ~ 0, wrist
    roll and rotate aligned), elbow at its limit next to the stretched arm, and both."""
    q = random_configs(rng, n, margin=0.05)
    wrist = rng.choice([0.0, 1e-4, -1e-4, 1e-3, -1e-3, -0.0616], size=n)
    elbow = ARM_DH.q_max_rad[2] - rng.uniform(0.0, 0.02, size=n)
    third = n // 3
    q[:third, 4] = wrist[:third]
    q[third : 2 * third, 2] = elbow[third : 2 * third]
    q[2 * third :, 4], q[2 * third :, 2] = wrist[2 * third :], elbow[2 * third :]
    return q


def test_ik_stays_finite_within_limits_at_singularities(ik_solver):
    rng = np.random.default_rng(5)
    n = 64  # the shape compiled by the unreachable-targets test
    q_true = near_singular_configs(rng, n - 16)
    p, R = batched_forward_kinematics(jnp.asarray(q_true, jnp.float32))
    # And 16 targets just inside and outside the stretched arm's reach, where the solver ends
    # at the elbow singularity (or as close to it as the elbow limit allows).
    directions = rng.normal(size=(16, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    reach = ARM_DH.a_m[1] + ARM_DH.d_m[3] + ARM_DH.d_m[5]
    edge = np.array([0.0, 0.0, ARM_DH.d_m[0]]) + directions * reach * rng.uniform(0.99, 1.02, size=(16, 1))
    p = jnp.concatenate([p, jnp.asarray(edge, jnp.float32)])
    R = jnp.concatenate([R, jnp.broadcast_to(jnp.eye(3), (16, 3, 3))])
    res = ik_solver(p, R, jnp.zeros((n, 6)), jax.random.split(jax.random.PRNGKey(2), n))
    assert_finite_within_limits(res.q)
    assert np.all(np.isfinite(np.asarray(res.position_error_m)))
    assert np.mean(np.asarray(res.success)[: n - 16]) >= 0.95
    # Plain DLS started on the solution itself: the error is ~0 at once, so the damping is at its
    # floor for all 60 steps (the old 1e-5 floor broke down here).
    solve = jax.jit(lambda p, r, q: batched_solve_ik(p, r, q, ARM_DH, IKConfig()))
    local = solve(p[: n - 16], R[: n - 16], jnp.asarray(q_true, jnp.float32))
    assert_finite_within_limits(local.q)
    assert np.all(np.asarray(local.success))


def test_ik_results_are_finite_within_limits_for_random_reachable_poses(ik_solver):
    rng = np.random.default_rng(6)
    n = 256  # the shape compiled by `test_ik_reaches_random_reachable_poses_below_1mm`
    # No margin: joints right at their limits, and whatever singular poses the draw brings.
    q_true = random_configs(rng, n)
    p, R = batched_forward_kinematics(jnp.asarray(q_true, jnp.float32))
    res = ik_solver(p, R, jnp.zeros((n, 6)), jax.random.split(jax.random.PRNGKey(3), n))
    assert_finite_within_limits(res.q)
    assert np.mean(np.asarray(res.success)) >= 0.99


def test_select_best_ik_never_prefers_a_non_finite_result():
    nan = math.nan
    q = np.zeros((4, 6), np.float32)
    q[0] = nan
    results = IKResult(
        q=jnp.asarray(q) + jnp.arange(4.0)[:, None],  # row i is all i (row 0 all NaN)
        success=jnp.asarray([False, False, True, False]),
        position_error_m=jnp.asarray([nan, 1e-3, 5e-5, 2e-3]),
        rotation_error_rad=jnp.asarray([nan, 0.0, 0.0, 0.0]),
    )
    # A NaN cost counts as +inf (a bare argmin would pick it).
    best = select_best_ik(results, results.position_error_m)
    assert float(best.q[0]) == 2.0 and bool(best.success)
    # So does a low cost of a result whose q or errors are NaN.
    best = select_best_ik(results, jnp.asarray([-1.0, 3.0, 1.0, 2.0]))
    assert float(best.q[0]) == 2.0
    best = select_best_ik(results, jnp.asarray([nan, 3.0, jnp.inf, 2.0]))
    assert float(best.q[0]) == 3.0
    # Under jit and over a batch of candidate sets too.
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), results)
    best = jax.jit(jax.vmap(select_best_ik))(batch, batch.position_error_m)
    np.testing.assert_array_equal(np.asarray(best.q[:, 0]), [2.0, 2.0])
