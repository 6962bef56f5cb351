"""The scripted door opening of the paper's §2.4, through IK.

From the handle's pose at rest the expert plans: reach a pre-grasp pose in front of the handle,
move in to the grasp point (3/4 of the lever's length from its pivot), close the gripper, turn
the handle about its axis M from A to B, then swing the door about its hinge axis N from B to C.
While the door swings the base follows it, holding its pose in the panel's frame, so the arm
keeps one configuration and the pulled door never sweeps into the robot.

The plan (`ExpertPlan`) and the per-step targets (`expert_targets`) are pure jax, so the same
code drives the CPU scene (`door_rl.sim.run_scripted_opening`) and batched MJX worlds
(`door_rl.envs.scripted`).

Layer: expert (a pure-jax plan over the robot model). May import jax, numpy and door_rl.robot,
door_rl.validation; no simulator, no task, no learner.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from door_rl.robot import kinematics
from door_rl.robot.kinematics import ARM_DH, IKConfig


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Timing and geometry of the scripted opening (durations in s, angles in rad).

    Attributes:
      control_dt: seconds between IK updates (a whole number of physics steps).
      reach_s: joint-space move from the start pose to the pre-grasp pose.
      approach_s: straight-line move from pre-grasp to grasp along the approach axis.
      close_s: gripper closing.
      turn_s: handle turn about M from A (rest) to B (`handle_turn_rad`).
      swing_s: door swing about N from B to C (`door_swing_rad`).
      hold_s: holding still at C before the episode ends.
      pregrasp_backoff_m: distance of the pre-grasp pose behind the grasp point.
      handle_turn_rad: handle angle B; must pass the latch's unlatch angle (30 deg).
      door_swing_rad: door angle C (the tasks ask for 60 deg; the expert aims past it).
      base_gain: proportional gain of the base's pose tracking [1/s].
    """

    control_dt: float = 0.02
    reach_s: float = 2.0
    approach_s: float = 1.2
    close_s: float = 0.6
    turn_s: float = 1.2
    swing_s: float = 4.0
    hold_s: float = 0.6
    pregrasp_backoff_m: float = 0.10
    handle_turn_rad: float = math.radians(45.0)
    door_swing_rad: float = math.radians(72.0)
    base_gain: float = 4.0

    @property
    def phase_ends_s(self) -> tuple[float, ...]:
        ends, t = [], 0.0
        for dur in (self.reach_s, self.approach_s, self.close_s, self.turn_s, self.swing_s, self.hold_s):
            t += dur
            ends.append(t)
        return tuple(ends)

    @property
    def duration_s(self) -> float:
        return self.phase_ends_s[-1]


PHASES = ("reach", "approach", "close", "turn", "swing", "hold")


class ExpertPlan(NamedTuple):
    """Everything the expert needs, fixed at the start of an episode (world frame, SI units)."""

    grasp_pos: jnp.ndarray  # [3] handle grasp point at rest
    grasp_rot: jnp.ndarray  # [3, 3] gripper orientation at the grasp (columns x6, y6, z6)
    handle_pivot: jnp.ndarray  # [3] a point on axis M
    handle_axis: jnp.ndarray  # [3] unit axis M (positive rotation turns the handle down)
    hinge_point: jnp.ndarray  # [3] a point on axis N
    hinge_axis: jnp.ndarray  # [3] unit axis N (positive rotation opens the door)
    base_pose: jnp.ndarray  # [3] base x, y, yaw at the start
    q_start: jnp.ndarray  # [6] arm joints at the start
    q_pregrasp: jnp.ndarray  # [6] IK solution of the pre-grasp pose from the start base pose
    pregrasp_ok: jnp.ndarray  # [] bool: that IK succeeded


class ExpertTargets(NamedTuple):
    grasp_pos: jnp.ndarray  # [3] desired grasp point (world)
    grasp_rot: jnp.ndarray  # [3, 3] desired gripper orientation (world)
    base_pose: jnp.ndarray  # [3] desired base x, y, yaw
    base_velocity: jnp.ndarray  # [3] its time derivative (feed-forward)
    gripper_open: jnp.ndarray  # [] 1 open, 0 closed
    joint_space: jnp.ndarray  # [] bool: in the reach phase, follow `q_joint` instead of IK
    q_joint: jnp.ndarray  # [6] joint-space target of the reach phase


def _axis_rotation(axis, angle):
    """Rodrigues: rotation matrix about a unit axis, [3, 3]."""
    x, y, z = axis[0], axis[1], axis[2]
    K = jnp.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return jnp.eye(3) + jnp.sin(angle) * K + (1.0 - jnp.cos(angle)) * (K @ K)


def _smooth(u):
    """Smoothstep on [0, 1]: zero velocity at both ends."""
    u = jnp.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _smooth_rate(u, duration):
    u = jnp.clip(u, 0.0, 1.0)
    return 6.0 * u * (1.0 - u) / duration


def grasp_orientation(door_normal):
    """Gripper orientation for a horizontal lever: approach (z6) into the door, fingers (y6) vertical."""
    z6 = -door_normal / jnp.linalg.norm(door_normal)
    up = jnp.array([0.0, 0.0, 1.0])
    y6 = up - jnp.dot(up, z6) * z6
    y6 = y6 / jnp.linalg.norm(y6)
    x6 = jnp.cross(y6, z6)
    return jnp.stack([x6, y6, z6], axis=1)


def plan_angles(t, config: ExpertConfig = ExpertConfig()):
    """(handle angle, door angle, gripper opening fraction) the plan prescribes at time `t` [s].

    Smooth in time: the handle turns from A (rest) to B during the turn phase and stays there,
    the door swings from B to C during the swing phase, the gripper closes during the close phase.
    """
    _, e_appr, e_close, e_turn, _, _ = config.phase_ends_s
    handle = config.handle_turn_rad * _smooth((t - e_close) / config.turn_s)
    door = config.door_swing_rad * _smooth((t - e_turn) / config.swing_s)
    gripper_open = jnp.where(t < e_appr, 1.0, 1.0 - _smooth((t - e_appr) / config.close_s))
    return handle, door, gripper_open


def expert_targets(plan: ExpertPlan, t, config: ExpertConfig = ExpertConfig()) -> ExpertTargets:
    """Desired gripper pose, base pose and gripper state at time `t` [s] of the episode."""
    c = config
    e_reach, e_appr, e_close, e_turn, e_swing, _ = c.phase_ends_s

    handle_angle, door_angle, gripper_open = plan_angles(t, c)
    u_swing = (t - e_turn) / c.swing_s
    door_rate = c.door_swing_rad * _smooth_rate(u_swing, c.swing_s) * ((u_swing > 0) & (u_swing < 1))

    # Grasp pose: rest pose, turned about M, then swung about N (M swings with the door).
    R_M = _axis_rotation(plan.handle_axis, handle_angle)
    R_N = _axis_rotation(plan.hinge_axis, door_angle)
    turned_pos = plan.handle_pivot + R_M @ (plan.grasp_pos - plan.handle_pivot)
    grasp_pos = plan.hinge_point + R_N @ (turned_pos - plan.hinge_point)
    grasp_rot = R_N @ R_M @ plan.grasp_rot

    # Before the grasp: back off along the approach axis (z6), closing in during the approach.
    backoff = c.pregrasp_backoff_m * (1.0 - _smooth((t - e_reach) / c.approach_s))
    grasp_pos = grasp_pos - backoff * grasp_rot[:, 2]

    # Base: rigidly attached to the panel's frame during the swing (rotation about vertical N).
    sign = jnp.sign(plan.hinge_axis[2])
    yaw_offset = sign * door_angle
    Rz = _axis_rotation(jnp.array([0.0, 0.0, 1.0]), yaw_offset)[:2, :2]
    rel = plan.base_pose[:2] - plan.hinge_point[:2]
    base_xy = plan.hinge_point[:2] + Rz @ rel
    base_pose = jnp.concatenate([base_xy, plan.base_pose[2:] + yaw_offset])
    perp = jnp.array([-(base_xy - plan.hinge_point[:2])[1], (base_xy - plan.hinge_point[:2])[0]])
    base_velocity = jnp.concatenate([sign * door_rate * perp, (sign * door_rate)[None]])

    joint_space = t < e_reach
    q_joint = plan.q_start + _smooth(t / c.reach_s) * (plan.q_pregrasp - plan.q_start)
    return ExpertTargets(grasp_pos, grasp_rot, base_pose, base_velocity, gripper_open, joint_space, q_joint)


def world_to_frame0(pos_w, rot_w, frame0_pos, frame0_rot):
    """Expresses a world pose in the arm's D-H frame 0."""
    return frame0_rot.T @ (pos_w - frame0_pos), frame0_rot.T @ rot_w


def make_plan(scene_state: dict, q_start, config: ExpertConfig = ExpertConfig(), ik: IKConfig = IKConfig()) -> ExpertPlan:
    """Builds the plan from the scene at rest.

    `scene_state` holds world-frame quantities read from the simulator
    (`door_rl.robot.scene_model.scene_state` reads them): `handle_grasp` [3],
    `handle_pivot` [3], `handle_axis` [3], `hinge_point` [3], `hinge_axis` [3],
    `door_normal` [3] (the panel's outward normal), `base_pose` [3], `frame0_pos` [3],
    `frame0_rot` [3, 3] (the arm's frame 0 at the start).
    """
    plan = plan_without_pregrasp(scene_state, q_start)
    s = {k: jnp.asarray(v, dtype=jnp.float32) for k, v in scene_state.items()}
    pre_pos = plan.grasp_pos - config.pregrasp_backoff_m * plan.grasp_rot[:, 2]
    p0, r0 = world_to_frame0(pre_pos, plan.grasp_rot, s["frame0_pos"], s["frame0_rot"])
    result = multi_start_ik(p0, r0, plan.q_start, ik)
    return plan._replace(q_pregrasp=result.q, pregrasp_ok=result.success)


def plan_without_pregrasp(scene_state: dict, q_start) -> ExpertPlan:
    """`make_plan` without the pre-grasp IK: the pre-grasp pose is left at `q_start` (flagged ok).

    Enough for whatever reads only the handle, hinge and grasp geometry of the plan (placing a
    world on the plan after the reach, `door_rl.envs.curriculum`).
    """
    s = {k: jnp.asarray(v, dtype=jnp.float32) for k, v in scene_state.items()}
    q_start = jnp.asarray(q_start, dtype=jnp.float32)
    return ExpertPlan(
        grasp_pos=s["handle_grasp"],
        grasp_rot=grasp_orientation(s["door_normal"]),
        handle_pivot=s["handle_pivot"],
        handle_axis=s["handle_axis"] / jnp.linalg.norm(s["handle_axis"]),
        hinge_point=s["hinge_point"],
        hinge_axis=s["hinge_axis"] / jnp.linalg.norm(s["hinge_axis"]),
        base_pose=s["base_pose"],
        q_start=q_start,
        q_pregrasp=q_start,
        pregrasp_ok=jnp.asarray(True),
    )


def multi_start_ik(p0, r0, q_start, ik: IKConfig = IKConfig(),
                   polish: IKConfig | None = None) -> kinematics.IKResult:
    """IK of a gripper pose (frame 0) from `q_start`, keeping the wrist solution the expert wants.

    IK is local: solve from the start pose (with `ik`), then polish both wrist solutions of the
    result (with `polish`, default `ik`) and keep the one with wrist roll and rotate nearest the
    middle of their ranges, so the handle turn (about the approach axis) has room in either
    direction. The expert's pre-grasp pose (`make_plan`) and the curriculum's placed arm
    (`door_rl.envs.curriculum`) both come from here.
    """
    polish = ik if polish is None else polish
    first = kinematics.solve_ik(p0, r0, q_start, ARM_DH, ik)
    seeds = jnp.stack([first.q, kinematics.wrist_flip(first.q)])
    results = kinematics.batched_solve_ik(
        jnp.broadcast_to(p0, (2, 3)), jnp.broadcast_to(r0, (2, 3, 3)), seeds, ARM_DH, polish
    )
    wrist_spin = results.q[:, 3] ** 2 + results.q[:, 5] ** 2
    cost = jnp.where(results.success, 0.0, 1e3) + results.position_error_m + 0.1 * wrist_spin
    return kinematics.select_best_ik(results, cost)  # NaN-safe, unlike a bare argmin


class ArmCommand(NamedTuple):
    q_arm: jnp.ndarray  # [6] position-servo targets [rad]
    gripper_open: jnp.ndarray  # [] 1 open, 0 closed
    base_velocity: jnp.ndarray  # [3] base velocity command (x, y [m/s], yaw [rad/s])
    ik_ok: jnp.ndarray  # [] bool


def expert_command(
    plan: ExpertPlan,
    t,
    q_arm,
    base_pose,
    frame0_pos,
    frame0_rot,
    config: ExpertConfig = ExpertConfig(),
    ik: IKConfig = IKConfig(iterations=12),
) -> ArmCommand:
    """One control step of the expert: targets at `t`, then IK from the robot's current state.

    IK runs in the arm's frame 0 as it actually is (the base may lag its target), warm-started
    from the current joint angles, so a dozen iterations per step are enough.
    """
    tg = expert_targets(plan, t, config)
    p0, r0 = world_to_frame0(tg.grasp_pos, tg.grasp_rot, frame0_pos, frame0_rot)
    res = kinematics.solve_ik(p0, r0, q_arm, ARM_DH, ik)
    q_cmd = jnp.where(tg.joint_space, tg.q_joint, res.q)
    ok = tg.joint_space | (res.position_error_m < 5e-3)
    yaw_err = jnp.arctan2(jnp.sin(tg.base_pose[2] - base_pose[2]), jnp.cos(tg.base_pose[2] - base_pose[2]))
    err = jnp.concatenate([tg.base_pose[:2] - base_pose[:2], yaw_err[None]])
    base_cmd = tg.base_velocity + config.base_gain * err
    return ArmCommand(q_cmd, tg.gripper_open, base_cmd, ok)
