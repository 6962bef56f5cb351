"""The reward terms of the paper's eq. (9), Reward = R_d + R_a + R_m + R_t - R_c, as pure functions.

Each raw term is returned un-scaled (and logged); `RewardScales` weighs them. Our reading of the
paper is written down in docs/rewards.md.

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from door_rl.robot.arm_mjcf import PALM_CENTER_Z_M
from door_rl.robot.kinematics import ARM_DH

# Eq. (8), R_a = S + E0 + E1 + E2 + W: one term per joint group, in the order of Table 2's
# groups: S the waist (base rotation), E0 the boom, E1 the jib, E2 wrist roll and bend,
# W the wrist rotation. Each penalizes a joint for leaving the middle of its range.
ACTION_GROUPS = {"S": (0,), "E0": (1,), "E1": (2,), "E2": (3, 4), "W": (5,)}
LIMIT_MARGIN = 0.9  # fraction of the half-range inside which the joint-limit penalty is zero


# R_c probes the arm against the panel at these points, each a point fixed in a body's frame
# (name, body, offset in the body's frame [m]) and each standing for the axis of a link of radius
# ARM_PROBE_RADIUS_M. The grasp point (frame 6, the gripper body's origin, between the
# fingertips) is deliberately not one: the task puts it on the lever, whose axis is 6 cm from the
# panel, and a grasp the task accepts (grasp point within 17 mm of that axis) brings it as close
# as 4.3 cm, inside the 5 cm radius: a probe there would penalise the task itself. The hand is
# probed at its palm, 6 cm behind the grasp point (the fingers have no contact with the panel).
ARM_PROBES = (
    ("elbow", "link3", (0.0, 0.0, 0.0)),  # on joint 3's axis
    ("forearm_mid", "link4", (0.0, 0.0, 0.5 * ARM_DH.d_m[3])),  # halfway from the elbow to the wrist centre
    ("wrist_centre", "link5", (0.0, 0.0, 0.0)),  # where the wrist's axes meet
    ("palm", "gripper", (0.0, 0.0, PALM_CENTER_Z_M)),  # the palm box's centre
)
ARM_PROBE_RADIUS_M = 0.05


def distance_term(achieved_goal, desired_goal):
    """‖gripper - target‖ of eq. (7) [m] (scaled by ω < 0)."""
    return jnp.linalg.norm(achieved_goal - desired_goal, axis=-1)


def joint_limit_penalties(q_normalized):
    """Per-group penalties of eq. (8): 0 inside LIMIT_MARGIN of each range, rising to -1 at a limit.

    q_normalized: [..., 6] joint angles mapped to [-1, 1]. Returns a dict group -> [...] (<= 0).
    """
    excess = jnp.clip((jnp.abs(q_normalized) - LIMIT_MARGIN) / (1.0 - LIMIT_MARGIN), 0.0, 1.0)
    per_joint = -(excess**2)
    return {g: jnp.sum(per_joint[..., np.array(idx)], axis=-1) for g, idx in ACTION_GROUPS.items()}


def action_term(q_normalized):
    """R_a = S + E0 + E1 + E2 + W (<= 0)."""
    return sum(joint_limit_penalties(q_normalized).values())


def motion_term(q_target, prev_q_target):
    """R_m: minus the joint rotation commanded this step, Σ|Δq| [rad] (<= 0; penalizes jitter)."""
    return -jnp.sum(jnp.abs(q_target - prev_q_target), axis=-1)


def probes_touching_panel(probe_points, panel_pos, panel_rot, panel_half_size, radius=ARM_PROBE_RADIUS_M):
    """Per probe point [P]: whether it lies inside the panel's box grown by `radius` on every side.

    probe_points: [P, 3] world positions; panel_pos [3], panel_rot [3, 3] (columns: the box's
    axes), panel_half_size [3]: the panel's box (the door's own size: it varies per world).
    """
    local = (probe_points - panel_pos) @ panel_rot
    return jnp.all(jnp.abs(local) < panel_half_size + radius, axis=-1)


def arm_touches_panel(probe_points, panel_pos, panel_rot, panel_half_size, radius=ARM_PROBE_RADIUS_M):
    """R_c's test: whether any probe point touches the panel (`probes_touching_panel`)."""
    return jnp.any(probes_touching_panel(probe_points, panel_pos, panel_rot, panel_half_size, radius))


# The 9 edge-by-edge axes of the separating-axis test, as (i, j): a's axis i crossed with b's axis j.
_EDGE_PAIRS = np.array([(i, j) for i in range(3) for j in range(3)])


def boxes_overlap(pos_a, rot_a, half_a, pos_b, rot_b, half_b):
    """Whether two oriented boxes overlap (the separating-axis test over the 15 candidate axes).

    pos [3] centres, rot [3, 3] (columns: the box's axes in the world), half [3] half sizes [m].
    The base's check against the panel (`EnvConfig.collision_includes_base`): both are boxes, and
    the panel's free edge can meet the chassis's side face with no corner of either inside the other,
    so corner probes alone would miss it.
    """
    r = rot_a.T @ rot_b  # b's axes in a's frame
    t = rot_a.T @ (pos_b - pos_a)
    abs_r = jnp.abs(r) + 1e-6  # near-parallel edges: their cross product is ~0, keep the test stable
    sep_a = jnp.abs(t) > half_a + abs_r @ half_b
    sep_b = jnp.abs(r.T @ t) > abs_r.T @ half_a + half_b
    i, j = _EDGE_PAIRS[:, 0], _EDGE_PAIRS[:, 1]
    i1, i2, j1, j2 = (i + 1) % 3, (i + 2) % 3, (j + 1) % 3, (j + 2) % 3
    reach_a = half_a[i1] * abs_r[i2, j] + half_a[i2] * abs_r[i1, j]
    reach_b = half_b[j1] * abs_r[i, j2] + half_b[j2] * abs_r[i, j1]
    gap = jnp.abs(t[i2] * r[i1, j] - t[i1] * r[i2, j])
    sep_edges = gap > reach_a + reach_b
    return ~(jnp.any(sep_a) | jnp.any(sep_b) | jnp.any(sep_edges))


def overspeed_term(speed, limit):
    """max(0, speed - limit): how far a speed (>= 0) exceeds its limit (>= 0; a penalty's raw term)."""
    return jnp.maximum(speed - limit, 0.0)


def action_rate_term(action, prev_action):
    """||a_t - a_{t-1}||² of the (clipped) actions (>= 0; a penalty's raw term)."""
    return jnp.sum((action - prev_action) ** 2, axis=-1)


def base_overaccel_term(base_action, prev_base_action, base_speed, accel_limit, dt_s):
    """Σ max(0, |Δv| / dt - a_max) over the base's x, y, yaw velocity commands (>= 0; a penalty's raw term).

    Δv is the change of the commanded velocity (the actions times `base_speed`: m/s, m/s,
    rad/s) over one control step of `dt_s`; `accel_limit` the platform's limits (m/s², m/s²,
    rad/s²). A runner's envelope clamps any change past them, so a policy that commands one
    is no longer the policy that was trained; the term says by how much [m/s² and rad/s²].
    """
    dv = jnp.abs(base_action - prev_base_action) * jnp.asarray(base_speed)
    return jnp.sum(jnp.maximum(dv / dt_s - jnp.asarray(accel_limit), 0.0), axis=-1)


def ungrasped_turn_term(turned, grasped, off_latch):
    """turned · (1 - grasped) · (1 - off_latch): the handle turned (0-1 of the unlatch angle) while
    the fingers are not closed on it and the latch can still catch (all in [0, 1]; a penalty's raw term).

    A lever pressed down by the open gripper's fingers, or knocked by the wrist, unlatches the
    door as well as a turned grasp does; the door is then pulled by hooking it, not held.
    """
    return turned * (1.0 - grasped) * (1.0 - off_latch)


def off_axis_turn_term(turned, axis_distance_m, off_latch, radius_m, bound_m):
    """turned · clip((d - r) / (d_max - r), 0, 1) · (1 - off_latch): how far the grasp point has
    drifted from the lever's axis while the handle turns on the latch (in [0, 1]; a penalty's raw term).

    d is the grasp point's distance [m] to the lever's axis, r the lever's radius (a hand centred on
    the bar is within it) and d_max the grasp test's bound (past it the fingers no longer count as
    closed on the lever, and `ungrasped_turn` pays instead). A hand sliding off the lever as it
    turns is a hold about to be lost; the graded term says so before the test fails.
    """
    drift = jnp.clip((axis_distance_m - radius_m) / (bound_m - radius_m), 0.0, 1.0)
    return turned * drift * (1.0 - off_latch)


# Penalty terms some tasks add (DoorOpen's), each subtracted with its scale (RewardScales' field of the same name).
EXTRA_PENALTIES = ("door_overspeed", "grasp_overspeed", "action_rate", "base_overaccel", "ungrasped_turn",
                   "off_axis_turn")


def combine(terms: dict, scales, sparse: bool):
    """Weighted sum of the raw terms; in sparse mode only the task bonus and the collision penalty.

    The `EXTRA_PENALTIES` present in `terms` are subtracted with their scales (dense mode only);
    a task without them rewards exactly as before they existed.
    """
    r_t = scales.task * terms["task"]
    r_c = scales.collision * terms["collision"]
    if sparse:
        return r_t - r_c
    reward = scales.distance * terms["distance"] + scales.action * terms["action"] + scales.motion * terms["motion"] + r_t - r_c
    for name in EXTRA_PENALTIES:
        if name in terms:
            reward = reward - getattr(scales, name) * terms[name]
    return reward
