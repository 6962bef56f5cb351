"""Denavit–Hartenberg kinematics of the 6-DOF arm: forward kinematics, Jacobian, batched IK.

Convention: *standard* (distal) D-H, one row per joint i = 1..6,

    (i-1)T(i) = Rz(theta_i + theta_offset_i) · Tz(d_i) · Tx(a_i) · Rx(alpha_i),

so joint i turns about z_(i-1), and the end point of the paper's eq. (2),
P0 = 0T1·1T2·…·5T6·[0 0 0 1]ᵀ, is the origin of frame 6. In this arm frame 6 sits at the grasp
point between the fingertips with z6 the approach direction and y6 the direction the fingers
close along. The table's twists follow the shape of the paper's Table 1 (90°, 0°, 90°, 90°, 90°, 0°).

Every function here is written for one configuration (`q` of shape [6]) and is pure jax, so it
can be jitted and vmapped; `batched_*` wrappers vmap over a leading batch axis.

Layer: robot (pure model, no task; may import door_rl.robot and door_rl.validation).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

NUM_JOINTS = 6

JOINT_NAMES = ("waist", "boom", "jib", "wrist_roll", "wrist_bend", "wrist_rotate")


class DHTableError(ValueError):
    """A D-H table with the wrong shape or values; the message names the field."""


@dataclasses.dataclass(frozen=True)
class DHTable:
    """D-H parameters of the arm, one entry per joint (standard convention, SI units).

    Attributes:
      a_m: link lengths a_i along x_i [m].
      alpha_rad: link twists alpha_i about x_i [rad].
      d_m: link offsets d_i along z_(i-1) [m].
      theta_offset_rad: constant added to the joint variable: D-H angle = q_i + offset_i [rad].
      q_min_rad, q_max_rad: joint limits of the joint variable q_i [rad].
      joint_names: one name per joint, also the MuJoCo joint names.
    """

    a_m: tuple[float, ...]
    alpha_rad: tuple[float, ...]
    d_m: tuple[float, ...]
    theta_offset_rad: tuple[float, ...]
    q_min_rad: tuple[float, ...]
    q_max_rad: tuple[float, ...]
    joint_names: tuple[str, ...] = JOINT_NAMES

    def __post_init__(self):
        for field in ("a_m", "alpha_rad", "d_m", "theta_offset_rad", "q_min_rad", "q_max_rad"):
            value = getattr(self, field)
            try:
                arr = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError) as err:
                raise DHTableError(f"DHTable.{field} must be {NUM_JOINTS} numbers, got {value!r}") from err
            if arr.shape != (NUM_JOINTS,):
                raise DHTableError(
                    f"DHTable.{field} must have shape ({NUM_JOINTS},) (one value per joint), "
                    f"got shape {arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise DHTableError(f"DHTable.{field} must be finite, got {tuple(arr)}")
            object.__setattr__(self, field, tuple(float(v) for v in arr))
        if len(self.joint_names) != NUM_JOINTS:
            raise DHTableError(
                f"DHTable.joint_names must have {NUM_JOINTS} names, got {len(self.joint_names)}"
            )
        object.__setattr__(self, "joint_names", tuple(str(n) for n in self.joint_names))
        lo, hi = np.asarray(self.q_min_rad), np.asarray(self.q_max_rad)
        bad = np.nonzero(lo >= hi)[0]
        if bad.size:
            i = int(bad[0])
            raise DHTableError(
                f"DHTable.q_min_rad[{i}] ({lo[i]:.4g}) must be below q_max_rad[{i}] ({hi[i]:.4g})"
            )

    @classmethod
    def from_rows(cls, rows, q_limits_rad, joint_names=JOINT_NAMES) -> "DHTable":
        """Builds a table from rows (a_m, alpha_rad, d_m, theta_offset_rad) and (lo, hi) limits."""
        rows = np.asarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape != (NUM_JOINTS, 4):
            raise DHTableError(
                f"D-H rows must have shape ({NUM_JOINTS}, 4) as (a_m, alpha_rad, d_m, theta_offset_rad), "
                f"got shape {rows.shape}"
            )
        limits = np.asarray(q_limits_rad, dtype=np.float64)
        if limits.shape != (NUM_JOINTS, 2):
            raise DHTableError(
                f"joint limits must have shape ({NUM_JOINTS}, 2) as (lo, hi) rad, got shape {limits.shape}"
            )
        return cls(
            a_m=tuple(rows[:, 0]),
            alpha_rad=tuple(rows[:, 1]),
            d_m=tuple(rows[:, 2]),
            theta_offset_rad=tuple(rows[:, 3]),
            q_min_rad=tuple(limits[:, 0]),
            q_max_rad=tuple(limits[:, 1]),
            joint_names=joint_names,
        )

    @property
    def q_min(self) -> jnp.ndarray:
        return jnp.asarray(self.q_min_rad)

    @property
    def q_max(self) -> jnp.ndarray:
        return jnp.asarray(self.q_max_rad)

    def rows(self) -> np.ndarray:
        """[6, 4] array of (a_m, alpha_rad, d_m, theta_offset_rad)."""
        return np.stack([self.a_m, self.alpha_rad, self.d_m, self.theta_offset_rad], axis=1)


_DEG = math.pi / 180.0

# The arm of this project, sized so that grasp points 0.8–1.2 m above the floor are reachable
# with a horizontal approach from 0.4–0.8 m in front of the door (the arm's mount sits 0.38 m
# above the floor on the base): shoulder 0.30 m above the mount, a 0.50 m boom, a 0.45 m jib
# (forearm) and 0.15 m from the wrist centre to the grasp point, about a UR5 on a tracked base.
# Offsets put q = 0 at an "L" pose: boom vertical, jib and gripper horizontal and forward
# (wrist_bend = 0 is the straight wrist, where wrist_roll and wrist_rotate line up).
# Limits keep the elbow on one side (jib < 80°, the stretched arm is at 90°) so IK is unique
# for the approach poses this project uses.
ARM_DH = DHTable.from_rows(
    rows=[
        # a_m,  alpha_rad,   d_m,  theta_offset_rad
        (0.00, 90 * _DEG, 0.30, 0.0),
        (0.50, 0 * _DEG, 0.00, 90 * _DEG),
        (0.00, 90 * _DEG, 0.00, 0.0),
        (0.00, 90 * _DEG, 0.45, 0.0),
        (0.00, 90 * _DEG, 0.00, 180 * _DEG),
        (0.00, 0 * _DEG, 0.15, 0.0),
    ],
    q_limits_rad=[
        (-170 * _DEG, 170 * _DEG),
        (-110 * _DEG, 110 * _DEG),
        (-150 * _DEG, 80 * _DEG),
        (-175 * _DEG, 175 * _DEG),
        (-120 * _DEG, 120 * _DEG),
        (-175 * _DEG, 175 * _DEG),
    ],
)


def normalize_joint_angles(q, q_lo, q_hi):
    """Joint angles [..., 6] mapped from their limits [q_lo, q_hi] to [-1, 1] (the observation's
    `joint_pos_normalized`, and R_a's q̂)."""
    return 2.0 * (q - q_lo) / (q_hi - q_lo) - 1.0


def denormalize_joint_angles(q_normalized, q_lo, q_hi):
    """The inverse of `normalize_joint_angles`: angles [rad] from their [-1, 1] image."""
    return q_lo + 0.5 * (q_normalized + 1.0) * (q_hi - q_lo)


def dh_transform(theta, d, a, alpha):
    """Homogeneous transform Rz(theta)·Tz(d)·Tx(a)·Rx(alpha), shape [4, 4]."""
    ct, st = jnp.cos(theta), jnp.sin(theta)
    ca, sa = jnp.cos(alpha), jnp.sin(alpha)
    zero, one = jnp.zeros_like(ct), jnp.ones_like(ct)
    return jnp.stack(
        [
            jnp.stack([ct, -st * ca, st * sa, a * ct]),
            jnp.stack([st, ct * ca, -ct * sa, a * st]),
            jnp.stack([zero, sa * one, ca * one, d * one]),
            jnp.stack([zero, zero, zero, one]),
        ]
    )


def joint_frames(q, dh: DHTable = ARM_DH):
    """Frames 0..6 in the arm's base frame 0: [7, 4, 4]; frame i-1 holds joint i's axis (z)."""
    q = jnp.asarray(q)
    theta = q + jnp.asarray(dh.theta_offset_rad, dtype=q.dtype)
    d = jnp.asarray(dh.d_m, dtype=q.dtype)
    a = jnp.asarray(dh.a_m, dtype=q.dtype)
    alpha = jnp.asarray(dh.alpha_rad, dtype=q.dtype)
    links = jax.vmap(dh_transform)(theta, d, a, alpha)  # [6, 4, 4]: (i-1)T(i)

    def chain(T, link):
        T = T @ link
        return T, T

    eye = jnp.eye(4, dtype=q.dtype)
    _, frames = jax.lax.scan(chain, eye, links)
    return jnp.concatenate([eye[None], frames], axis=0)


def forward_kinematics(q, dh: DHTable = ARM_DH):
    """Pose of frame 6 (the grasp point) in frame 0: position [3] (m) and rotation [3, 3].

    This is the paper's eq. (2): the position is 0T6 applied to the homogeneous origin.
    """
    T = joint_frames(q, dh)[-1]
    p0 = T @ jnp.array([0.0, 0.0, 0.0, 1.0], dtype=T.dtype)
    return p0[:3], T[:3, :3]


def geometric_jacobian(q, dh: DHTable = ARM_DH):
    """Geometric Jacobian of frame 6 in frame 0, [6, 6]: rows 0–2 linear, 3–5 angular velocity.

    For revolute joint i: J_v = z_(i-1) × (p_6 - p_(i-1)), J_w = z_(i-1).
    """
    frames = joint_frames(q, dh)
    z = frames[:-1, :3, 2]  # [6, 3]
    p = frames[:-1, :3, 3]  # [6, 3]
    p_end = frames[-1, :3, 3]
    jv = jnp.cross(z, p_end[None, :] - p)
    return jnp.concatenate([jv.T, z.T], axis=0)


def rotation_error(rot_target, rot):
    """Axis-angle vector (in frame 0) that rotates `rot` onto `rot_target`, [3] rad."""
    r_err = rot_target @ rot.T
    # Robust log map: use the skew part, scaled by angle/sin(angle), with a safe small-angle limit.
    skew = 0.5 * jnp.array([r_err[2, 1] - r_err[1, 2], r_err[0, 2] - r_err[2, 0], r_err[1, 0] - r_err[0, 1]])
    cos_angle = jnp.clip(0.5 * (jnp.trace(r_err) - 1.0), -1.0, 1.0)
    sin_angle = jnp.linalg.norm(skew)
    angle = jnp.arctan2(sin_angle, cos_angle)
    scale = jnp.where(sin_angle > 1e-9, angle / jnp.maximum(sin_angle, 1e-9), 1.0)
    # Near angle = pi the skew part vanishes; fall back to the diagonal to pick an axis.
    near_pi = (cos_angle < -0.999) & (sin_angle < 1e-3)
    diag_axis = jnp.sqrt(jnp.clip(0.5 * (jnp.diagonal(r_err) + 1.0), 0.0, 1.0))
    diag_axis = diag_axis * jnp.where(skew >= 0.0, 1.0, -1.0)
    return jnp.where(near_pi, jnp.pi * diag_axis, scale * skew)


class IKResult(NamedTuple):
    """Result of `solve_ik`. Fields have a leading batch axis when batched."""

    q: jnp.ndarray  # [6] joint angles, inside the limits [rad]
    success: jnp.ndarray  # [] bool: both errors under their tolerances
    position_error_m: jnp.ndarray  # [] ‖p_target - p(q)‖ [m]
    rotation_error_rad: jnp.ndarray  # [] angle between target and reached rotation [rad]


# Floor of the DLS damping lambda [m]. The damping fades with the error so the last steps converge
# quickly, but near a singularity (with the wrist almost straight the weighted Jacobian's smallest
# singular value can be ~1e-4, so an eigenvalue of J J^T is ~1e-8) lambda^2 then falls below
# float32's rounding of J J^T (about eps * |J|^2 ~ 1e-7), the solve returns garbage or NaN and a
# converged iterate is thrown away. lambda^2 = 9e-8 keeps the damped matrix clear of that noise:
# on near-singular poses, steps that wreck a converged iterate drop from a third of the runs
# (lambda = 1e-5) to under 0.1 %. A higher floor slows convergence along directions with singular
# values below it (at such a pose the best of 32 restarts ends 5e-5 m off with 1e-3, 6e-8 m with
# 3e-4); the rare breakdowns left are caught by keeping the best iterate (`solve_ik`).
MIN_DAMPING = 3e-4


@dataclasses.dataclass(frozen=True)
class IKConfig:
    """Damped-least-squares IK settings.

    Attributes:
      iterations: fixed number of DLS steps (fixed so the solver jits to one loop).
      damping: lambda of the DLS step (J^T (J J^T + lambda^2 I)^-1) [m]; larger is more robust
        near singularities and slower to converge.
      max_step_rad: per-iteration clip of the largest joint change, for stability far away.
      rotation_weight_m: metres of position error one radian of rotation error weighs; 0 solves
        position only.
      position_tol_m, rotation_tol_rad: success thresholds.
      min_damping: floor of the damping as it fades near the target [m]; see `MIN_DAMPING`.
    """

    iterations: int = 60
    damping: float = 0.02
    max_step_rad: float = 0.3
    rotation_weight_m: float = 0.3
    position_tol_m: float = 1e-4
    rotation_tol_rad: float = 1e-3
    min_damping: float = MIN_DAMPING

    def __post_init__(self):
        if int(self.iterations) < 1:
            raise ValueError(f"IKConfig.iterations must be >= 1, got {self.iterations}")
        for field in ("damping", "max_step_rad", "position_tol_m", "rotation_tol_rad", "min_damping"):
            value = float(getattr(self, field))
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"IKConfig.{field} must be a positive finite number, got {value}")
        if not (float(self.rotation_weight_m) >= 0.0 and math.isfinite(self.rotation_weight_m)):
            raise ValueError(f"IKConfig.rotation_weight_m must be >= 0, got {self.rotation_weight_m}")


def solve_ik(target_pos, target_rot, q_init, dh: DHTable = ARM_DH, config: IKConfig = IKConfig()) -> IKResult:
    """Damped-least-squares IK for one target, with joint limits.

    Args:
      target_pos: [3] grasp-point position in frame 0 [m].
      target_rot: [3, 3] target rotation of frame 6, or None for position-only IK.
      q_init: [6] initial joint angles [rad] (clipped into the limits).
    Returns:
      IKResult of the iterate with the smallest weighted error (finite and inside the limits);
      `success` is False for targets the arm cannot reach (outside the workspace or only
      reachable past a joint limit).
    """
    q_lo, q_hi = dh.q_min, dh.q_max
    q = jnp.asarray(q_init, dtype=jnp.result_type(float))
    # A non-finite start would make every iterate NaN; start such joints mid-range instead.
    q = jnp.clip(jnp.where(jnp.isfinite(q), q, 0.5 * (q_lo + q_hi)), q_lo, q_hi)
    target_pos = jnp.asarray(target_pos, dtype=q.dtype)
    use_rot = target_rot is not None and config.rotation_weight_m > 0.0
    target_rot = jnp.eye(3, dtype=q.dtype) if target_rot is None else jnp.asarray(target_rot, dtype=q.dtype)
    w = config.rotation_weight_m if use_rot else 0.0
    lam2 = config.damping**2

    def errors(q):
        pos, rot = forward_kinematics(q, dh)
        return target_pos - pos, rotation_error(target_rot, rot)

    def weighted(e_pos, e_rot):
        return jnp.concatenate([e_pos, w * e_rot]) if use_rot else e_pos

    def step(carry, _):
        q, best_q, best_cost = carry
        e_pos, e_rot = errors(q)
        J = geometric_jacobian(q, dh)
        err = weighted(e_pos, e_rot)
        J = jnp.concatenate([J[:3], w * J[3:]], axis=0) if use_rot else J[:3]
        # The iterate with the smallest error so far is the answer, not the last one: in float32
        # a step from an already converged iterate can make things worse.
        cost = _finite_or_inf(jnp.dot(err, err))
        better = cost < best_cost
        best_q = jnp.where(better, q, best_q)
        best_cost = jnp.where(better, cost, best_cost)
        # Levenberg-Marquardt-style damping: full damping far from the target (robust near
        # singularities), fading as the error shrinks so the last steps converge quickly, but
        # never below the floor that keeps the float32 solve sound (see `MIN_DAMPING`).
        lam2_k = jnp.maximum(lam2 * jnp.minimum(1.0, jnp.dot(err, err) / lam2), config.min_damping**2)
        JJt = J @ J.T + lam2_k * jnp.eye(J.shape[0], dtype=q.dtype)
        dq = J.T @ jnp.linalg.solve(JJt, err)
        biggest = jnp.max(jnp.abs(dq))
        dq = dq * jnp.minimum(1.0, config.max_step_rad / jnp.maximum(biggest, 1e-12))
        q_next = jnp.clip(q + dq, q_lo, q_hi)
        # Should the solve still break down, stay put rather than let a NaN replace a finite
        # iterate (NaN would also poison every later step).
        q_next = jnp.where(jnp.all(jnp.isfinite(q_next)), q_next, q)
        return (q_next, best_q, best_cost), None

    init = (q, q, jnp.asarray(jnp.inf, q.dtype))
    (q_last, best_q, best_cost), _ = jax.lax.scan(step, init, None, length=config.iterations)
    err_last = weighted(*errors(q_last))
    q = jnp.where(_finite_or_inf(jnp.dot(err_last, err_last)) < best_cost, q_last, best_q)
    e_pos, e_rot = errors(q)
    pos_err = jnp.linalg.norm(e_pos)
    rot_err = jnp.linalg.norm(e_rot) if use_rot else jnp.zeros((), q.dtype)
    success = (pos_err < config.position_tol_m) & (rot_err < config.rotation_tol_rad)
    return IKResult(q=q, success=success, position_error_m=pos_err, rotation_error_rad=rot_err)


def batched_forward_kinematics(q, dh: DHTable = ARM_DH):
    """`forward_kinematics` over a batch: q [B, 6] -> ([B, 3], [B, 3, 3])."""
    return jax.vmap(lambda qi: forward_kinematics(qi, dh))(q)


def batched_solve_ik(target_pos, target_rot, q_init, dh: DHTable = ARM_DH, config: IKConfig = IKConfig()) -> IKResult:
    """`solve_ik` over a batch: target_pos [B, 3], target_rot [B, 3, 3] or None, q_init [B, 6]."""
    if target_rot is None:
        return jax.vmap(lambda p, q0: solve_ik(p, None, q0, dh, config))(target_pos, q_init)
    return jax.vmap(lambda p, r, q0: solve_ik(p, r, q0, dh, config))(target_pos, target_rot, q_init)


def solve_ik_restarts(
    target_pos, target_rot, q_init, key, num_restarts: int = 32, dh: DHTable = ARM_DH, config: IKConfig = IKConfig()
) -> IKResult:
    """`solve_ik` from `q_init` and from `num_restarts - 1` uniform random configurations; the best wins.

    DLS is a local method: from a poor start it can stall against a joint limit or in a local
    minimum. Restarting from random configurations inside the limits (all solved in parallel)
    finds a solution whenever one exists; `success` is False only if every start failed.
    """
    if num_restarts < 1:
        raise ValueError(f"num_restarts must be >= 1, got {num_restarts}")
    q_init = jnp.asarray(q_init, dtype=jnp.result_type(float))
    randoms = jax.random.uniform(
        key, (num_restarts - 1, NUM_JOINTS), dtype=q_init.dtype, minval=dh.q_min, maxval=dh.q_max
    )
    # Half of the random starts get the waist angle that points the arm at the wrist centre (or
    # directly away from it): the waist is the one joint whose solution the target nearly fixes.
    target_pos = jnp.asarray(target_pos, q_init.dtype)
    wrist = target_pos if target_rot is None else target_pos - dh.d_m[-1] * jnp.asarray(target_rot, q_init.dtype)[:, 2]
    waist = jnp.arctan2(wrist[1], wrist[0]) + jnp.pi * (jnp.arange(num_restarts - 1) % 4 == 3)
    waist = jnp.clip(jnp.arctan2(jnp.sin(waist), jnp.cos(waist)), dh.q_min[0], dh.q_max[0])
    aimed = jnp.arange(num_restarts - 1) % 2 == 1
    randoms = randoms.at[:, 0].set(jnp.where(aimed, waist, randoms[:, 0]))
    seeds = jnp.concatenate([q_init[None], randoms], axis=0)
    n = seeds.shape[0]
    pos = jnp.broadcast_to(jnp.asarray(target_pos, q_init.dtype), (n, 3))
    rot = None if target_rot is None else jnp.broadcast_to(jnp.asarray(target_rot, q_init.dtype), (n, 3, 3))
    results = batched_solve_ik(pos, rot, seeds, dh, config)
    best = _best(results, config)
    # A spherical wrist reaches each pose twice, (q4, q5, q6) and (q4 + pi, -q5, q6 + pi); when
    # the first stalls against a wrist limit, the other often converges.
    flipped = wrist_flip(best.q)
    second = solve_ik(target_pos, target_rot, flipped, dh, config)
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), best, second)
    return _best(both, config)


def wrist_flip(q):
    """The other wrist solution of the same pose: (q4 + pi, -q5, q6 + pi), angles wrapped."""
    q = jnp.asarray(q)
    flipped = q.at[..., 3].add(jnp.pi).at[..., 4].multiply(-1.0).at[..., 5].add(jnp.pi)
    return flipped.at[..., 3:].set(jnp.arctan2(jnp.sin(flipped[..., 3:]), jnp.cos(flipped[..., 3:])))


def _finite_or_inf(x):
    return jnp.where(jnp.isfinite(x), x, jnp.inf)


def select_best_ik(results: IKResult, cost) -> IKResult:
    """The result with the smallest `cost` [N] out of N IK results (fields with a leading axis N).

    NaN-safe, unlike a bare `argmin` (which prefers NaN): a non-finite cost, or a result whose q
    or errors are not finite, counts as +inf, so a finite result always beats a non-finite one.
    Among equals (all +inf, say) the first wins.
    """
    finite = (
        jnp.all(jnp.isfinite(results.q), axis=-1)
        & jnp.isfinite(results.position_error_m)
        & jnp.isfinite(results.rotation_error_rad)
    )
    cost = jnp.where(finite, _finite_or_inf(cost), jnp.inf)
    i = jnp.argmin(cost)
    return jax.tree_util.tree_map(lambda x: x[i], results)


def _best(results: IKResult, config: IKConfig) -> IKResult:
    """The best of a batch of IK results: successes first, then the smallest weighted error."""
    score = results.position_error_m + config.rotation_weight_m * results.rotation_error_rad
    # Successes score below `bound`, so failures shifted by it rank after them. (Shifting the
    # successes by -1e6 instead rounds all of them to one float32 and the first would win, not
    # the most accurate.)
    bound = config.position_tol_m + config.rotation_weight_m * config.rotation_tol_rad
    score = jnp.where(results.success, score, score + bound)
    return select_best_ik(results, score)
