"""The scripted door opening (door_rl.expert) driving the MJX environments, batched over worlds.

`plan(env, data)` reads the handle's and the door's pose from one world's physics state and
builds the expert's plan; `action(env, plan, t, state)` turns the expert's command at time `t`
into the environment's normalized action (joint-target increments, gripper, base velocity),
so the expert runs through exactly the interface a policy uses.

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import jax.numpy as jnp

from door_rl import expert
from door_rl.robot import scene_model


def scene_state(env, data) -> dict:
    """The world-frame quantities `expert.make_plan` needs, read from one world's physics state."""
    return scene_model.scene_state(env.ids, data.site_xpos, data.xanchor, data.xaxis, data.xmat, data.qpos,
                                   data.site_xmat)


def plan(env, data, config: expert.ExpertConfig = expert.ExpertConfig()) -> expert.ExpertPlan:
    """The expert's plan for one world at rest (data right after reset)."""
    return expert.make_plan(scene_state(env, data), data.qpos[env.arm_qpos], config)


def action(env, p: expert.ExpertPlan, t, state, config: expert.ExpertConfig = expert.ExpertConfig()):
    """The normalized action [action_size] that makes the env follow the expert at time `t` [s]."""
    data = state.pipeline_state
    base_pose = data.qpos[env.base_qpos] if env.mobile_base else jnp.zeros(3)
    cmd = expert.expert_command(
        p, t, data.qpos[env.arm_qpos], base_pose,
        data.site_xpos[env.frame0_site], data.site_xmat[env.frame0_site].reshape(3, 3), config,
    )
    step = jnp.asarray(env.config.joint_step_rad)
    arm = jnp.clip((cmd.q_arm - state.info["q_target"]) / step, -1.0, 1.0)
    gripper = 2.0 * cmd.gripper_open - 1.0
    parts = [arm, gripper[None]]
    if env.mobile_base:
        v_body = scene_model.planar_from_world(cmd.base_velocity, base_pose[2], xp=jnp)  # actions: the base's frame
        parts.append(jnp.clip(v_body / jnp.asarray(env.config.base_speed), -1.0, 1.0))
    return env.swap_action_frame(state.info, jnp.concatenate(parts))  # in the frame the env reads actions in
