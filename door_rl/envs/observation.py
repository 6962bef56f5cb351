"""The observation layout: every entry named, sized and given its unit, in one place.

The exported-policy format and the robot runner read this layout, so it is data, not code:
`ObservationLayout(fields).slices[name]` gives where an entry lives in the flat vector.
Positions and directions are in the arm's D-H frame 0 (the waist, on the base).

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class ObsField:
    name: str
    size: int
    unit: str
    description: str


BASE_POSE = ObsField("base_pose_in_door", 4, "m, m, 1, 1",
                     "waist x, y in the door frame; sin, cos of the base heading relative to the door normal")
HINGE_SIGN = ObsField("hinge_sign", 1, "1", "+1 hinge on the robot's left, -1 on its right")
GRIPPER_TO_TARGET = ObsField("gripper_to_target", 3, "m", "target grasp point minus the gripper's grasp point")
JOINT_POS = ObsField("joint_pos_normalized", 6, "1", "arm joint angles mapped from their limits to [-1, 1]")
JOINT_VEL = ObsField("joint_vel", 6, "rad/s", "arm joint velocities")
GRIPPER_OPENING = ObsField("gripper_opening", 1, "1", "finger opening as a fraction of its travel (0 closed)")
EE_POS = ObsField("ee_pos", 3, "m", "the gripper's grasp point (the achieved goal)")
EE_ROT = ObsField("ee_rot6", 6, "1", "first two columns of the gripper's rotation matrix")
EE_VEL = ObsField("ee_linvel", 3, "m/s", "linear velocity of the grasp point")
HANDLE_ANGLE = ObsField("handle_angle", 1, "rad", "handle angle about its axis M (0 at rest)")
DOOR_ANGLE = ObsField("door_angle", 1, "rad", "door angle about its hinge N (0 closed)")
HANDLE_DOOR_VEL = ObsField("handle_door_vel", 2, "rad/s", "handle and door angular velocities")
BASE_VEL = ObsField("base_vel", 3, "m/s, m/s, rad/s", "base velocity in its own frame (x, y, yaw)")

REACH_FIELDS = (BASE_POSE, HINGE_SIGN, GRIPPER_TO_TARGET, JOINT_POS, JOINT_VEL, GRIPPER_OPENING, EE_POS, EE_ROT, EE_VEL)
OPEN_FIELDS = REACH_FIELDS + (HANDLE_ANGLE, DOOR_ANGLE, HANDLE_DOOR_VEL, BASE_VEL)


class ObservationLayout:
    """Offsets of the named entries in the flat observation vector."""

    def __init__(self, fields):
        self.fields = tuple(fields)
        self.slices = {}
        start = 0
        for f in self.fields:
            self.slices[f.name] = slice(start, start + f.size)
            start += f.size
        self.size = start

    def flatten(self, parts: dict):
        import jax.numpy as jnp

        missing = [f.name for f in self.fields if f.name not in parts]
        if missing:
            raise KeyError(f"observation entries missing: {missing}")
        return jnp.concatenate([jnp.reshape(parts[f.name], (f.size,)) for f in self.fields])

    def describe(self) -> list[dict]:
        """The layout as plain data (for the exporter): name, start, size, unit, description."""
        return [
            {"name": f.name, "start": self.slices[f.name].start, "size": f.size, "unit": f.unit, "description": f.description}
            for f in self.fields
        ]
