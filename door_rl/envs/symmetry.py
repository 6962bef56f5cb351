"""The left–right mirror symmetry of the door tasks, as pure maps of observations and actions.

A right-hinged door is the left-hinged one mirrored in the door's x–z plane (`door_rl.robot.door`), and
the robot is mirror-symmetric about its own x–z plane: the waist sits on the base's centre line
and the joint ranges of the joints whose axes leave that plane (waist, wrist roll, wrist rotate)
are symmetric. So every left-door world has a right-door twin, its mirror image in frame 0's
x–z plane (y -> -y), which goes through the mirrored motions. With `EnvConfig.observe_as_right_hinged`
the envs show a policy every door as a right-hinged one: for a left-hinged door they hand out the
twin's observation and read the action as the twin's. One behaviour then serves both sides, and
every episode teaches it.

The arm's mirror (found from the D-H model, checked in `tests/test_symmetry.py`): the twin's
joint angles are q' = S·q + C with S = (-1, 1, 1, -1, 1, -1) and C = (0, 0, 0, 0, 0, π); its
grasp frame is M·R·M·Rz(π) for M = diag(1, -1, 1). The π on the wrist rotation uses the
gripper's own symmetry (two equal fingers: turned half a turn about the approach axis it is
the same gripper), so the home pose (waist 0, wrist rotate π/2) is its own twin. Joint
increments, velocities and base velocities pick up only the signs.

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from door_rl.robot.kinematics import denormalize_joint_angles, normalize_joint_angles

JOINT_SIGNS = np.array([-1.0, 1.0, 1.0, -1.0, 1.0, -1.0])
JOINT_OFFSETS_RAD = np.array([0.0, 0.0, 0.0, 0.0, 0.0, math.pi])
# Base velocity (x, y, yaw) in the base's own frame.
BASE_VEL_SIGNS = np.array([1.0, -1.0, -1.0])
_FLIP_Y = np.array([1.0, -1.0, 1.0])
# First two columns of M·R·M·Rz(π): column 0 becomes -M·c0, column 1 becomes M·c1.
_ROT6_SIGNS = np.concatenate([-_FLIP_Y, _FLIP_Y])


def mirror_joint_angles(q):
    """The twin's joint angles [..., 6] (rad). An involution."""
    return jnp.asarray(JOINT_SIGNS) * q + jnp.asarray(JOINT_OFFSETS_RAD)


def mirror_action(action):
    """The twin's action [..., 7] (DoorReach) or [..., 10] (DoorOpen). An involution."""
    n = action.shape[-1]
    signs = np.concatenate([JOINT_SIGNS, [1.0], BASE_VEL_SIGNS])[:n]
    if n not in (7, 10):
        raise ValueError(f"mirror_action: actions have 7 (DoorReach) or 10 (DoorOpen) entries, got {n}")
    return action * jnp.asarray(signs)


def mirror_observation(obs, layout, q_lo, q_hi):
    """The twin's observation [..., obs] for the named entries of `layout` (an ObservationLayout).

    `q_lo`, `q_hi` [6]: the joint limits the normalised joint angles are mapped from. An
    involution (up to rounding). Raises ValueError for an entry it does not know how to mirror.
    """
    s = layout.slices
    out = obs
    q_lo, q_hi = jnp.asarray(q_lo), jnp.asarray(q_hi)

    def scale(name, signs):
        return out.at[..., s[name]].multiply(jnp.asarray(signs, obs.dtype))

    for field in layout.fields:
        name = field.name
        if name == "base_pose_in_door":  # x, y, sin(heading), cos(heading)
            out = scale(name, [1.0, -1.0, -1.0, 1.0])
        elif name == "hinge_sign":
            out = scale(name, [-1.0])
        elif name in ("gripper_to_target", "ee_pos", "ee_linvel"):
            out = scale(name, _FLIP_Y)
        elif name == "joint_pos_normalized":
            q = denormalize_joint_angles(obs[..., s[name]], q_lo, q_hi)
            out = out.at[..., s[name]].set(normalize_joint_angles(mirror_joint_angles(q), q_lo, q_hi))
        elif name == "joint_vel":
            out = scale(name, JOINT_SIGNS)
        elif name == "ee_rot6":
            out = scale(name, _ROT6_SIGNS)
        elif name == "base_vel":
            out = scale(name, BASE_VEL_SIGNS)
        elif name in ("gripper_opening", "handle_angle", "door_angle", "handle_door_vel"):
            pass  # the same in the twin: opening, and angles that are positive toward opening on both sides
        else:
            raise ValueError(f"mirror_observation: no mirror known for the observation entry {name!r}")
    return out
