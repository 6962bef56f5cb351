"""What the runner and a robot exchange: a timestamped `RobotState`, a `RobotCommand`, and the
`RobotDriver` protocol a user implements for their arm.

Units are SI and frames are the policy's: joint angles in rad in the D-H convention of
policy.json's robot.dh (zero and sign as there: calibrate the robot's encoders to it), frame 0
is the arm's D-H base frame (at the waist, on the mobile base), the door frame has x along the
door's normal toward the robot side and y along the panel, origin at the door's root (see
docs/robot_and_door.md). A driver owns the robot's own units and conventions and converts at
its boundary.

Mapping onto ros2_control (docs/deploy.md): `read` comes from the joint_states broadcaster and
the robot's localisation and perception; `send` writes the six arm joints' *position* command
interface (RobotCommand.joint_target_rad), the gripper's position interface (opening fraction
× finger travel) and, for a mobile base, the base controller's velocity interface
(RobotCommand.base_velocity, x/y/yaw in the base frame); `hold` sends the current positions and
zero velocity; `stop` triggers the controller's stop (or a protective stop).

Layer: deploy (numpy only; may import door_rl.validation).
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

import numpy as np


@dataclasses.dataclass(frozen=True)
class RobotState:
    """One measurement of the robot and the task, taken at `time_s` (a monotonic clock, s).

    Attributes:
      time_s: when the measurement was taken (monotonic, s); the watchdog compares it with the runner's clock.
      joint_pos_rad: [6] arm joint angles (rad).
      joint_vel_rad_s: [6] arm joint velocities (rad/s).
      gripper_opening: finger opening as a fraction of its travel (0 closed, 1 open).
      target_in_frame0_m: [3] the grasp point to reach, in frame 0 (m), e.g. from door_rl.perception.
      base_pose_in_door: (x m, y m, heading rad) of frame 0's origin and x axis in the door frame.
      right_hinged: whether the door's hinge is on the robot's right.
      base_vel: (x m/s, y m/s, yaw rad/s) of the base in its own frame (mobile-base policies).
      handle_angle_rad, door_angle_rad, handle_vel_rad_s, door_vel_rad_s: the door's state
        (door-opening policies; from the robot's sensing of the door).
      estop: the robot's emergency stop is pressed.
    """

    time_s: float
    joint_pos_rad: np.ndarray
    joint_vel_rad_s: np.ndarray
    gripper_opening: float
    target_in_frame0_m: np.ndarray
    base_pose_in_door: tuple = (0.0, 0.0, 0.0)
    right_hinged: bool = False
    base_vel: tuple = (0.0, 0.0, 0.0)
    handle_angle_rad: float = 0.0
    door_angle_rad: float = 0.0
    handle_vel_rad_s: float = 0.0
    door_vel_rad_s: float = 0.0
    estop: bool = False

    def arrays(self) -> dict:
        """Every numeric field as a float64 array (for the finite check)."""
        out = {}
        for f in dataclasses.fields(self):
            if f.name in ("right_hinged", "estop"):
                continue
            out[f.name] = np.asarray(getattr(self, f.name), np.float64)
        return out


@dataclasses.dataclass(frozen=True)
class RobotCommand:
    """What the runner sends each control period.

    Attributes:
      joint_target_rad: [6] arm joint position targets (rad).
      gripper_opening: finger opening target as a fraction of travel (0 closed, 1 open).
      base_velocity: (x m/s, y m/s, yaw rad/s) in the base frame; zeros for a parked base.
    """

    joint_target_rad: np.ndarray
    gripper_opening: float
    base_velocity: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))


@runtime_checkable
class RobotDriver(Protocol):
    """A robot as the runner sees it. Implement these four methods for your arm.

    read() -> RobotState | None: the newest measurement, or None when none is available (the
      runner's watchdog then holds and, past its timeout, stops). Must not block longer than
      a fraction of the control period.
    send(command: RobotCommand) -> None: apply the targets (non-blocking).
    hold() -> None: keep the current pose (joint targets at the measured angles, zero base velocity).
    stop() -> None: a controlled stop; the runner sends nothing after it in this episode.

    A minimal driver (docs/deploy.md has it with a ros2_control mapping):

        class MyArm:
            def read(self):
                js = my_robot.joint_state()
                return RobotState(time_s=js.stamp, joint_pos_rad=js.q, joint_vel_rad_s=js.dq,
                                  gripper_opening=my_gripper.opening(), target_in_frame0_m=target)
            def send(self, cmd):
                my_robot.position_command(cmd.joint_target_rad); my_gripper.move(cmd.gripper_opening)
            def hold(self):
                my_robot.position_command(my_robot.joint_state().q)
            def stop(self):
                my_robot.protective_stop()
    """

    def read(self) -> RobotState | None: ...

    def send(self, command: RobotCommand) -> None: ...

    def hold(self) -> None: ...

    def stop(self) -> None: ...
