"""The scripted door opening (the paper's §2.4 trajectory) run in plain MuJoCo on the CPU.

Layer: sim. May import door_rl.robot, door_rl.expert, door_rl.sim, door_rl.validation.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from door_rl.expert.plan import ExpertConfig, expert_command, make_plan
from door_rl.robot import scene_model
from door_rl.robot.door import DoorParams
from door_rl.robot.scene_model import Placement
from door_rl.sim.scene import DoorScene


@dataclasses.dataclass
class EpisodeSummary:
    """What one scripted episode did (angles in degrees)."""

    door_params: DoorParams
    placement: Placement
    success: bool
    final_door_angle_deg: float
    max_door_angle_deg: float
    max_handle_angle_deg: float
    sim_time_s: float
    wall_time_s: float
    grasp_contact_steps: int
    collision_contact_steps: int
    ik_failures: int
    pregrasp_ok: bool
    frames: list | None = None

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("frames")
        return d


def scene_state(scene: DoorScene) -> dict:
    """The world-frame quantities `make_plan` needs, read from a CPU scene (copies, not views)."""
    d = scene.data
    state = scene_model.scene_state(scene.ids, d.site_xpos, d.xanchor, d.xaxis, d.xmat, d.qpos, d.site_xmat)
    return {k: np.array(v) for k, v in state.items()}


_jit_plan = jax.jit(make_plan, static_argnames=("config", "ik"))
_jit_command = jax.jit(expert_command, static_argnames=("config", "ik"))


def run_scripted_opening(
    scene: DoorScene,
    door_params: DoorParams = DoorParams(),
    placement: Placement = Placement(),
    config: ExpertConfig = ExpertConfig(),
    target_angle_rad: float = math.radians(60.0),
    render_fn=None,
    render_every: int = 5,
) -> EpisodeSummary:
    """Runs one scripted episode in plain MuJoCo and summarizes it.

    `render_fn(scene) -> frame`, if given, is called every `render_every` control steps.
    """
    t0 = time.perf_counter()
    scene.reset(door_params, placement)
    m, d, ids = scene.model, scene.data, scene.ids
    plan = _jit_plan(scene_state(scene), d.qpos[ids.arm_qpos].copy(), config=config)
    substeps = max(1, int(round(config.control_dt / m.opt.timestep)))
    n_control = int(math.ceil(config.duration_s / (substeps * m.opt.timestep)))
    travel = m.actuator_ctrlrange[ids.gripper_act, 1]
    max_door = max_handle = 0.0
    grasp_steps = collision_steps = ik_failures = 0
    frames = [] if render_fn is not None else None
    for k in range(n_control):
        t = k * substeps * m.opt.timestep
        cmd = _jit_command(
            plan,
            jnp.float32(t),
            d.qpos[ids.arm_qpos].astype(np.float32),
            d.qpos[ids.base_qpos].astype(np.float32),
            d.site_xpos[ids.frame0_site].astype(np.float32),
            d.site_xmat[ids.frame0_site].reshape(3, 3).astype(np.float32),
            config=config,
        )
        d.ctrl[ids.arm_act] = np.asarray(cmd.q_arm)
        d.ctrl[ids.gripper_act] = float(cmd.gripper_open) * travel
        d.ctrl[ids.base_act] = np.asarray(cmd.base_velocity)
        ik_failures += int(not bool(cmd.ik_ok))
        scene.step(substeps)
        max_door = max(max_door, scene.door_angle)
        max_handle = max(max_handle, scene.handle_angle)
        grasp_steps += int(scene.pair_contacts(ids.grasp_pairs) > 0)
        collision_steps += int(scene.pair_contacts(ids.collision_pairs) > 0)
        if frames is not None and k % render_every == 0:
            frames.append(render_fn(scene))
    final = scene.door_angle
    return EpisodeSummary(
        door_params=door_params,
        placement=placement,
        success=bool(final >= target_angle_rad),
        final_door_angle_deg=math.degrees(final),
        max_door_angle_deg=math.degrees(max_door),
        max_handle_angle_deg=math.degrees(max_handle),
        sim_time_s=n_control * substeps * float(m.opt.timestep),
        wall_time_s=time.perf_counter() - t0,
        grasp_contact_steps=grasp_steps,
        collision_contact_steps=collision_steps,
        ik_failures=ik_failures,
        pregrasp_ok=bool(plan.pregrasp_ok),
        frames=frames,
    )
