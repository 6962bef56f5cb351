"""Start-state curriculum for DoorOpen: training episodes that begin part-way along the expert's plan.

PPO on DoorOpen learned to grasp the handle and turn it past the latch, then held it there for
the rest of every episode: it never saw the door swing, so nothing told it that swinging pays
(docs/rewards.md has the numbers). Starting some training episodes where the scripted expert
(`door_rl.expert`) would be at a random time of its plan (gripper at the grasp point, fingers
closed, handle turned, door partly open with the base following it) shows the learner the later
stages and the success bonus from the first iteration on, while the rest of the episodes start
normally; the same idea as "reference state initialisation" (Peng et al., DeepMimic, 2018) and
resets to demonstration states (Nair et al., 2018; Salimans and Chen, 2018).

Such a state is *placed*, not simulated: the expert's plan gives, for a time t, the gripper's
pose, the handle and door angles and the base pose (which follows the panel rigidly while the
door swings); the arm's joints come from damped-least-squares IK of that pose from the arm's
frame 0 at the moved base. Rolling the expert inside `reset` would be too dear: the auto-reset
wrapper computes a fresh reset for every world (selected with `where`), once per training
iteration (`EnvConfig.reset_refresh` = "iteration") or at every step ("step", the older runs),
so a k-step expert rollout there would cost k physics steps per world and reset. Placing costs
one more `mjx.forward` and 24 small IK iterations (6 joints) per world and reset. The placed
state has zero velocities; the fingers touch the lever where the expert has closed them.

Everything here is a pure function of one world (vmap it); the reset in `door_env.DoorEnv`
calls `expert_start` and keeps the normal state wherever the coin says no or the IK fails.

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from door_rl import expert
from door_rl.envs import scripted
from door_rl.robot.kinematics import IKConfig

# The schedule whose times `StartCurriculum.plan_time_s` refers to (the expert's default).
SCHEDULE = expert.ExpertConfig()
# IK from the start pose to the placed pose, then both wrist solutions polished (as the expert
# chooses its pre-grasp configuration). On 64 randomized doors, 16 iterations from the home pose
# reached every grasp pose (handle at rest, half turned, turned) to 1e-4 m and 1e-3 rad, and 8
# more polish the flipped wrist; 24 + 16 did no better.
_FIRST_IK = IKConfig(iterations=16)
_POLISH_IK = IKConfig(iterations=8)


class ExpertStart(NamedTuple):
    """One world's placed start (what the reset overwrites), all [float32]."""

    qpos: jnp.ndarray  # [nq] with arm, fingers, handle, door and base set
    ctrl: jnp.ndarray  # [nu] arm targets = the placed joints, gripper as the expert commands it
    q_arm: jnp.ndarray  # [6] the placed arm joints (the new joint targets)
    ok: jnp.ndarray  # [] bool: the IK reached the pose (else keep the normal start)
    handle_angle_rad: jnp.ndarray  # []
    door_angle_rad: jnp.ndarray  # []


def plan_angles(t, schedule: expert.ExpertConfig = SCHEDULE):
    """(handle angle, door angle, gripper opening fraction) the expert commands at time `t` [s]
    (`expert.plan_angles`, the profiles `expert.expert_targets` follows)."""
    return expert.plan_angles(t, schedule)


def plan_at_rest(env, data, q_arm) -> expert.ExpertPlan:
    """The expert's plan read from a world at rest, without the pre-grasp IK (not needed to place)."""
    return expert.plan_without_pregrasp(scripted.scene_state(env, data), q_arm)


def _frame0_at(data, env, base_pose, rest_base_pose):
    """The arm's frame 0 (world position [3], rotation [3, 3]) with the base moved to `base_pose`.

    The base's planar joints move it rigidly: a translation in x, y and a turn about the yaw
    joint's axis (vertical, through its anchor).
    """
    anchor = data.xanchor[env.base_yaw_jnt]
    d_yaw = base_pose[2] - rest_base_pose[2]
    c, s = jnp.cos(d_yaw), jnp.sin(d_yaw)
    Rz = jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    shift = jnp.concatenate([base_pose[:2] - rest_base_pose[:2], jnp.zeros(1)])
    pos = anchor + shift + Rz @ (data.site_xpos[env.frame0_site] - anchor)
    rot = Rz @ data.site_xmat[env.frame0_site].reshape(3, 3)
    return pos, rot


def expert_start(env, data, q_arm, t, schedule: expert.ExpertConfig = SCHEDULE) -> ExpertStart:
    """The state the expert's plan prescribes at time `t` [s], for one DoorOpen world at rest.

    `data`: the world right after the normal reset (forwarded), `q_arm` [6] its arm joints.
    """
    plan = plan_at_rest(env, data, q_arm)
    tg = expert.expert_targets(plan, t, schedule)
    handle, door, gripper_open = plan_angles(t, schedule)
    f0_pos, f0_rot = _frame0_at(data, env, tg.base_pose, plan.base_pose)
    p0, r0 = expert.world_to_frame0(tg.grasp_pos, tg.grasp_rot, f0_pos, f0_rot)
    ik = expert.multi_start_ik(p0, r0, q_arm, _FIRST_IK, _POLISH_IK)  # the wrist solution the expert would keep
    # Fingers where the expert's command puts them, but not inside the lever: once the gripper
    # closes on it they rest on its surface (opening = the lever's radius).
    opening = jnp.maximum(gripper_open * env.finger_travel_m, env.lever_radius_m)
    qpos = data.qpos.at[env.arm_qpos].set(ik.q).at[env.finger_qpos].set(opening)
    qpos = qpos.at[env.handle_qpos].set(handle).at[env.door_qpos].set(door).at[env.base_qpos].set(tg.base_pose)
    ctrl = data.ctrl.at[env.arm_act].set(ik.q).at[env.gripper_act].set(gripper_open * env.finger_travel_m)
    ctrl = ctrl.at[env.base_act].set(0.0)
    return ExpertStart(qpos=qpos, ctrl=ctrl, q_arm=ik.q, ok=ik.success, handle_angle_rad=handle,
                       door_angle_rad=door)
