"""The door opening with perception in the loop, batched in MJX: many randomized doors at once.

The same sequence as `door_rl.mission.run_mission` (align, look, locate, park, open), run over a
batch of worlds of the kept DoorOpen policy's own MJX env (impl="warp"), the physics jitted and
scanned for the whole batch, host numpy only for the per-world perception fits:

1. **reset** the worlds (`env.reset`, one key per door from the seed); the env's Randomization
   draws the door (hinge side, handle height, width, damping, handle stiffness) and the
   placement, the platform's yaw against the door widened to `BatchedConfig.yaw_error_rad`;
2. **align**: the base camera's depth image (`perception.robot_cameras.RobotCameras`), the door
   plane fitted per world (`perception.door_plane.fit_door_plane`), then a turn of the base with
   the env's base-yaw action (arm held) for the measured yaw, repeated until the fit says the
   camera looks along the normal within `MissionConfig.align_tolerance_rad`;
3. **look / locate**: the arm driven to `mission.look_pose` with proportional joint-target
   actions, the wrist camera's image and depth rendered, `mission.locate` per world (the camera's
   pose from the measured joint angles by forward kinematics); the search looks to the left and
   right for worlds that saw nothing, the centred nearer look(s) for those that did;
4. **park** the arm at its start pose;
5. **open**: the kept policy (deterministic, the mean action clipped, as `door-rl eval`) rolled
   out in the same env state for its episode length, the observed target being the estimate:
   the env's observation target offset (`info["target_offset"]`) is set per world to
   (estimate - true grasp point) and turned with the door every step (`rotate_offset`), so the
   policy sees the target the stand-in path's `mission.EstimatedTargetDriver` reports: the
   estimate moved by the sensed handle and door angles about the door model's axes;
6. **outcome**: the env's strict success (the door at its target, no violation over the whole
   sequence, the preparation phases included) and a failure's kind (`FAILURES`).

"Perturbations on" (`PERTURBED_ENV_FIELDS`, `perturbations_on`): the stand-in robot's default
magnitudes where the env has the same knob (one control period of observation delay, 5 mm of
noise on each target reading, 2 mrad / 0.02 rad/s of joint-reading noise; the kept policy's own
random command latency stays as trained), and for the perception the stand-in's joint encoder
calibration offsets (3 mrad std per joint and episode) and noise in the joint angles the camera
pose is computed from, and its localisation noise (5 mm, 5 mrad) on the frame-0 pose that carries
the estimate into the world. Not modelled here: servo gains and joint friction off nominal, the
stand-in's heavier doors, noise on the handle and door angles, per-reading localisation noise.

Layer: mission (the top: may import every layer but the command line).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from door_rl.envs.config import RANDOMIZATION_LIMITS
from door_rl.mission.failures import FAILURES, OPENING_OUTCOMES, MissionFacts, failure_kind
from door_rl.mission.sequence import (BASE_CAMERA, WRIST_CAMERA, MissionConfig, RobotGeometry, plane_in_frame0, wrap_angle,
                             far_handle, load_detector, locate, look_pose, measure_aim, search_aim)
from door_rl.validation import check_int, check_range

THROUGH = ("locate", "open")  # where run_batched stops
# The env's observation perturbations that "perturbations on" sets, from the stand-in robot's
# defaults (door_rl.sim.standin.StandInConfig): observation_latency_steps, target_noise_std_m,
# joint_pos_noise_std_rad, joint_vel_noise_std_rad_s.
PERTURBED_ENV_FIELDS = ("obs_latency_steps", "obs_target_noise_std_m", "obs_joint_pos_noise_std_rad",
                        "obs_joint_vel_noise_std_rad_s")
# The env's target offset exists only when EnvConfig.obs_target_error_std_m > 0; its per-episode
# draw is replaced by the estimate's error before the opening, so this size does not matter.
_OFFSET_ENABLING_STD_M = 1e-6


@dataclasses.dataclass(frozen=True)
class BatchedConfig:
    """How the batched sequence is run.

    Attributes:
      batch_worlds: worlds simulated and rendered together (the env's MuJoCo Warp buffers and the
        renderer are sized for it); the doors are processed in batches of this many.
      yaw_error_rad: (lo, hi) the platform's yaw against the door at the start [rad] (the env's
        Randomization.yaw_error_rad; its limits are +-0.5).
      align_rounds: render-fit-turn rounds before a world is "not_aligned".
      align_settle_steps: still control steps after each turn before the next image.
      move_max_steps: control steps a joint-space move may take before it stops where it is.
      move_tolerance_rad: a move ends when every joint target is this close to the goal.
      position_tolerance_m: a failed opening with the estimate farther than this from the true
        grasp point is a "position_error".
      calibration_offset_std_rad, joint_noise_std_rad: with perturbations on, the joint angles the
        wrist camera's pose is computed from carry a per-episode offset and per-image noise (std
        per joint) [rad] (the stand-in's defaults).
      localisation_noise_m, localisation_noise_rad: with perturbations on, the frame-0 pose that
        carries the estimate from frame 0 into the world (the door frame) is off by this (std per
        axis x, y and heading) [m, rad] (the stand-in's defaults).
      approach_from_m: None, or (lo, hi): the platform starts this far from the door (frame 0's
        origin to the door plane) and drives in first (the approach, `_approach`) [m].
      approach_lateral_m: with `approach_from_m`, the grasp point's offset from frame 0's axis
        at the start (lo, hi) [m].
    """

    batch_worlds: int = 128
    yaw_error_rad: tuple = (-0.4, 0.4)
    align_rounds: int = 8
    align_settle_steps: int = 10
    move_max_steps: int = 400
    move_tolerance_rad: float = 1e-3
    position_tolerance_m: float = 0.02
    calibration_offset_std_rad: float = 0.003
    joint_noise_std_rad: float = 0.002
    localisation_noise_m: float = 0.005
    localisation_noise_rad: float = 0.005
    approach_from_m: tuple | None = None
    approach_lateral_m: tuple = (-0.4, 0.4)

    def __post_init__(self):
        check_int("BatchedConfig.batch_worlds", self.batch_worlds, 1, 4096)
        check_int("BatchedConfig.align_rounds", self.align_rounds, 1, 100)
        check_int("BatchedConfig.align_settle_steps", self.align_settle_steps, 0, 1000)
        check_int("BatchedConfig.move_max_steps", self.move_max_steps, 1, 10_000)
        check_range("BatchedConfig.move_tolerance_rad", self.move_tolerance_rad, 1e-6, 0.1)
        check_range("BatchedConfig.position_tolerance_m", self.position_tolerance_m, 1e-4, 1.0)
        for name, hi in (("calibration_offset_std_rad", 0.1), ("joint_noise_std_rad", 0.1),
                         ("localisation_noise_m", 0.05), ("localisation_noise_rad", 0.1)):
            check_range(f"BatchedConfig.{name}", getattr(self, name), 0.0, hi)
        far = RANDOMIZATION_LIMITS["platform_distance_m"][1]  # scene_model.APPROACH_MAX_DISTANCE_M
        for name, lo_lim, hi_lim in (("approach_from_m", 1.0, far),
                                     ("approach_lateral_m", -0.4, 0.4)):
            v = getattr(self, name)
            if v is None and name == "approach_from_m":
                continue
            if not (isinstance(v, tuple) and len(v) == 2 and lo_lim <= v[0] <= v[1] <= hi_lim):
                raise ValueError(f"BatchedConfig.{name} must be a pair (lo, hi) with {lo_lim} <= lo <= hi <= "
                                 f"{hi_lim} m, got {v!r}")
        v = self.yaw_error_rad
        if not (isinstance(v, tuple) and len(v) == 2 and -0.5 <= v[0] <= v[1] <= 0.5):
            raise ValueError(f"BatchedConfig.yaw_error_rad must be a pair (lo, hi) with -0.5 <= lo <= hi <= 0.5 rad "
                             f"(the env's placement limits), got {v!r}")


def perturbations_on() -> dict:
    """The env fields "perturbations on" sets, from the stand-in's default magnitudes."""
    from door_rl.sim.standin import StandInConfig

    s = StandInConfig()
    return {"obs_latency_steps": s.observation_latency_steps, "obs_target_noise_std_m": s.target_noise_std_m,
            "obs_joint_pos_noise_std_rad": s.joint_pos_noise_std_rad,
            "obs_joint_vel_noise_std_rad_s": s.joint_vel_noise_std_rad_s}


# --------------------------------------------------------------------------- the rotating offset
def _axis_rotation(axis, angle):
    """The rotation matrix [3, 3] about the unit `axis` by `angle` (Rodrigues), jnp."""
    import jax.numpy as jnp

    k = jnp.asarray(axis)
    kx = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return jnp.eye(3) + jnp.sin(angle) * kx + (1.0 - jnp.cos(angle)) * (kx @ kx)


def _hinge_axis(right_hinged):
    import jax.numpy as jnp

    rh = jnp.asarray(right_hinged, jnp.float32) > 0.5
    return jnp.where(rh, jnp.array([0.0, 0.0, 1.0]), jnp.array([0.0, 0.0, -1.0]))


def rotate_offset(offset_door, door_angle, right_hinged):
    """The door-frame offset (estimated - true target) once the door has swung by `door_angle`
    [rad], exactly as the stand-in path moves its estimated target (mission.EstimatedTargetDriver).
    There the estimate turns with the handle about the pivot the robot infers from it (the
    estimate plus the catalogue's grasp-to-pivot offset, mission._door_axes), so the estimate and
    the truth turn about parallel axes M through pivots that differ by the offset itself: the
    handle's turn moves both by the same rotation of the same lever arm and leaves their
    difference as it was, so it takes no handle angle. The door's swing turns both about the one
    hinge axis N through the door frame's origin, which rotates the difference: offset(t) =
    R_N(door) offset(0) (N = (0, 0, -1) left-hinged, (0, 0, 1) right-hinged); a negative angle
    undoes it. Pure jnp; `right_hinged` a bool or 0/1."""
    import jax.numpy as jnp

    return _axis_rotation(_hinge_axis(right_hinged), door_angle) @ jnp.asarray(offset_door)


def _yaw_matrix(yaw):
    import jax.numpy as jnp

    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- the env and its programs
def build_env(policy_dir, worlds: int, perturbed: bool, yaw_error_rad=(-0.4, 0.4), approach_from_m=None,
              approach_lateral_m=(-0.4, 0.4)):
    """The kept policy's own DoorOpen env (its config.json's EnvConfig fields and training
    ranges), MuJoCo Warp's buffers sized for `worlds`, the platform's yaw range widened (and its
    distance and offset those of an approach's start with `approach_from_m`), the target offset
    enabled, and with `perturbed` the stand-in's observation perturbations."""
    from door_rl import envs
    from door_rl.training import env_spec
    from door_rl.training.run_dir import load_configs, run_env_fields

    name, fields = run_env_fields(policy_dir)
    if name != "DoorOpen":
        raise ValueError(f"the batched mission needs a DoorOpen policy, {policy_dir} is one for {name!r}")
    fields = dict(fields, impl="warp", max_worlds=int(worlds),
                  obs_target_error_std_m=max(float(fields.get("obs_target_error_std_m", 0.0)), _OFFSET_ENABLING_STD_M))
    if perturbed:
        fields.update(perturbations_on())
    config, _ = load_configs(policy_dir)
    ranges = {**env_spec.training_ranges(config), "yaw_error_rad": [float(v) for v in yaw_error_rad]}
    if approach_from_m is not None:
        ranges.update(platform_distance_m=[float(v) for v in approach_from_m],
                      lateral_offset_m=[float(v) for v in approach_lateral_m])
    return envs.make(name, config=envs.default_config(name, **fields), randomization=env_spec.randomization(ranges),
                     reward_scales=env_spec.reward_scales(name, getattr(config, "reward_overrides", ())))


class _Programs:
    """The jitted batched programs over one env: reset, the scripted moves, the policy's opening."""

    def __init__(self, env, policy, open_steps: int, move_max_steps: int, move_tolerance_rad: float):
        import jax
        import jax.numpy as jnp

        self.env = env
        js = jnp.asarray(env.config.joint_step_rad)
        arm = env.arm_qpos
        signals = jax.vmap(env.eval_signals)
        step = jax.vmap(env.step)
        swap = jax.vmap(env.swap_action_frame)
        self.reset = jax.jit(jax.vmap(env.reset))

        lat_max = env.config.act_latency_steps

        def pending_target(info):
            """The joint targets once the commands already sent have acted: with command latency the
            servos act on earlier commands, and a proportional step on the present targets alone
            would overshoot and never settle (gain 1 with one step of delay oscillates)."""
            if lat_max == 0:
                return info["q_target"]
            hist = info["action_history"][:, :, :6]  # [B, L, 6], oldest first, as sent (world frame)
            lat = info["act_latency"] if "act_latency" in info else jnp.full(hist.shape[0], lat_max)
            unapplied = jnp.arange(lat_max)[None, :] >= (lat_max - lat)[:, None]  # the newest `lat` commands
            return info["q_target"] + jnp.sum(hist * unapplied[:, :, None], axis=1) * js

        base_speed = jnp.asarray(env.config.base_speed)

        def scripted_action(state, q_goal, base_velocity):
            """Proportional joint-target actions toward q_goal, gripper open, the base at
            `base_velocity` [n, 3] (x, y [m/s] in its own frame, yaw rate [rad/s]); in the world's
            own frame, turned into the policy's frame here since the env mirrors every action it
            gets for a left-hinged door (observe_as_right_hinged)."""
            # Every joint at the same fraction of its way (the largest at its full step): a straight
            # line in joint space, as the stand-in path's moves; each joint at its own full step
            # would swing the elbow toward the door first when the platform stands near it.
            d_arm = (q_goal - pending_target(state.info)) / js
            d_arm = d_arm / jnp.maximum(1.0, jnp.max(jnp.abs(d_arm), axis=1, keepdims=True))
            n = d_arm.shape[0]
            a = jnp.concatenate([d_arm, jnp.ones((n, 1)), jnp.clip(base_velocity / base_speed, -1.0, 1.0)], axis=1)
            return swap(state.info, a)

        def turning(yaw_rate):
            return jnp.stack([jnp.zeros_like(yaw_rate), jnp.zeros_like(yaw_rate), yaw_rate], axis=1)

        def move(state, q_goal, yaw_rate, yaw_steps, settle_steps):
            """Arm toward q_goal (until there or move_max_steps), the base turning at yaw_rate for
            yaw_steps steps per world, then settle_steps still steps with the targets held."""
            def cond(c):
                k, s = c
                far = jnp.any(jnp.abs(q_goal - pending_target(s.info)) > move_tolerance_rad)
                return (k < move_max_steps) & (far | (k < jnp.max(yaw_steps)))

            def body(c):
                k, s = c
                return k + 1, step(s, scripted_action(s, q_goal, turning(jnp.where(k < yaw_steps, yaw_rate, 0.0))))

            k, state = jax.lax.while_loop(cond, body, (jnp.int32(0), state))
            zero = turning(jnp.zeros_like(yaw_rate))
            state = jax.lax.fori_loop(0, settle_steps, lambda _, s: step(s, scripted_action(s, q_goal, zero)),
                                      state)
            return state, k

        self.move = jax.jit(move)

        frame0 = env.frame0_site

        def drive(state, goal, use_goal, velocity, steps, speed_m_s, gain_per_s, yaw_gain_per_s, yaw_rate_max):
            """The base for `steps` control steps, the arm held where it is: each world with use_goal
            toward its goal [n, 3] (frame 0's world x, y [m] and heading [rad]) at gain_per_s x the
            remaining distance (at most speed_m_s) and yaw_gain_per_s x the heading error (at most
            yaw_rate_max), by the physics' frame-0 pose (the odometry's); the others at `velocity`
            [n, 3] (frame 0's x, y [m/s] and yaw rate [rad/s]; zero: standing)."""
            q_hold = state.info["q_target"]

            def body(_, s):
                d = s.pipeline_state
                p0 = d.site_xpos[:, frame0, :2]
                r0 = d.site_xmat[:, frame0].reshape(-1, 3, 3)
                heading = jnp.arctan2(r0[:, 1, 0], r0[:, 0, 0])
                err = goal[:, :2] - p0
                ch, sh = jnp.cos(heading), jnp.sin(heading)
                err_own = jnp.stack([ch * err[:, 0] + sh * err[:, 1], -sh * err[:, 0] + ch * err[:, 1]], axis=1)
                v = gain_per_s * err_own
                v = v * jnp.minimum(1.0, speed_m_s / jnp.maximum(jnp.linalg.norm(v, axis=1, keepdims=True), 1e-9))
                dh = jnp.mod(goal[:, 2] - heading + jnp.pi, 2.0 * jnp.pi) - jnp.pi
                rate = jnp.clip(yaw_gain_per_s * dh, -yaw_rate_max, yaw_rate_max)
                cmd = jnp.where(use_goal[:, None], jnp.concatenate([v, rate[:, None]], axis=1), velocity)
                return step(s, scripted_action(s, q_hold, cmd))

            return jax.lax.fori_loop(0, steps, body, state)

        self.drive = jax.jit(drive, static_argnums=(4,))

        def world_offset(info, data, offset_rest):
            """This world's target offset in the world frame at its present handle and door angles."""
            q_door = data.mocap_quat[env.door_mocap]
            rot = _yaw_matrix(2.0 * jnp.arctan2(q_door[3], q_door[0]))
            return rot @ rotate_offset(offset_rest, data.qpos[env.door_qpos], info["door_params"]["right_hinged"])

        def observe(info, data):
            obs = env.observe_for_policy(data, info)
            finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
            return jnp.where(finite, jnp.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0), jnp.zeros_like(obs))

        latency = env.config.obs_latency_steps

        def with_offset(prev_info, nxt, offset_rest):
            """`nxt` with the offset of its own angles and the observation remade with it (the env
            made this step's observation with the offset of the step before; the noise draw is the
            same, from the same key). With an observation delay the report line is rebuilt from the
            previous state's (corrected) line, as the env's `_delayed` does."""
            info = dict(nxt.info)
            info["target_offset"] = world_offset(info, nxt.pipeline_state, offset_rest)
            fresh = observe(info, nxt.pipeline_state)
            if latency > 0:
                entries = jnp.concatenate([prev_info["obs_history"], fresh[None]])
                lat = info.get("obs_latency")
                obs = entries[0] if lat is None else entries[latency - lat]
                info["obs_history"] = entries[1:]
            else:
                obs = fresh
            return nxt.replace(obs=obs, info=info)

        def start_opening(state, offset_rest):
            """The policy's episode starts here: offset set, the observation remade, a delayed
            report line filled with the present report (as at a reset)."""
            def one(s, off):
                info = dict(s.info)
                info["target_offset"] = world_offset(info, s.pipeline_state, off)
                obs = observe(info, s.pipeline_state)
                if latency > 0:
                    info["obs_history"] = jnp.tile(obs[None], (latency, 1))
                return s.replace(obs=obs, info=info)
            return jax.vmap(one)(state, offset_rest)

        def open_door(state, offset_rest, attempt):
            """The policy's rollout (deterministic) for open_steps or until every attempted world has
            ended; per world: success, its step, peak door speed, contact steps, latch and grasp
            records, as `training.evaluate` keeps them."""
            state = start_opening(state, offset_rest)
            sig0 = signals(state)
            n = attempt.shape[0]
            c0 = {"state": state, "alive": attempt, "success": jnp.zeros(n, bool),
                  "steps_to_success": jnp.full(n, -1, jnp.int32), "length": jnp.zeros(n, jnp.int32),
                  "peak_door_speed": jnp.zeros(n), "contact_steps": jnp.zeros(n, jnp.int32),
                  "released": sig0["latch_released"], "grasped": sig0["fingers_closed"] & ~sig0["latch_released"],
                  "grasp_broken": jnp.zeros(n, bool), "at_target": sig0["door_at_target"],
                  "peak_handle": state.pipeline_state.qpos[:, env.handle_qpos],
                  "peak_door": state.pipeline_state.qpos[:, env.door_qpos],
                  "violations": state.info["episode_violations"]}
            hold = jax.vmap(lambda info: env.swap_action_frame(info, jnp.zeros(10).at[6].set(1.0)))

            def body(tc):
                t, c = tc
                s, alive = c["state"], c["alive"]
                a = jnp.clip(jax.vmap(policy)(s.obs), -1.0, 1.0)
                a = jnp.where(attempt[:, None], a, hold(s.info))  # worlds not opening: the arm held, parked
                nxt = step(s, a)
                nxt = jax.vmap(with_offset)(s.info, nxt, offset_rest)
                sig = signals(nxt)
                won = alive & (nxt.metrics["reward/success"] > 0.5)
                before = alive & ~c["released"]
                let_go = before & c["grasped"] & ~sig["fingers_closed"] & ~sig["latch_released"]
                qp = nxt.pipeline_state.qpos
                out = {"state": nxt, "alive": alive & (nxt.done < 0.5), "success": c["success"] | won,
                       "steps_to_success": jnp.where(won & ~c["success"], t + 1, c["steps_to_success"]),
                       "length": c["length"] + alive,
                       "peak_door_speed": jnp.where(alive, jnp.maximum(c["peak_door_speed"], sig["door_speed"]),
                                                    c["peak_door_speed"]),
                       "contact_steps": c["contact_steps"] + (alive & sig["contact"]),
                       "released": c["released"] | (alive & sig["latch_released"]),
                       "grasped": c["grasped"] | (before & sig["fingers_closed"]),
                       "grasp_broken": c["grasp_broken"] | let_go,
                       "at_target": c["at_target"] | (alive & sig["door_at_target"]),
                       "peak_handle": jnp.where(alive, jnp.maximum(c["peak_handle"], qp[:, env.handle_qpos]),
                                                c["peak_handle"]),
                       "peak_door": jnp.where(alive, jnp.maximum(c["peak_door"], qp[:, env.door_qpos]),
                                              c["peak_door"]),
                       # The strict rule's flags as they stood when the world's episode ended: a world
                       # that succeeded is stepped on with the rest, and what it does then is no part
                       # of its episode.
                       "violations": {k: jnp.where(alive, v, c["violations"][k])
                                      for k, v in nxt.info["episode_violations"].items()}}
                return t + 1, out

            _, c = jax.lax.while_loop(lambda tc: (tc[0] < open_steps) & jnp.any(tc[1]["alive"]), body,
                                      (jnp.int32(0), c0))
            return c

        self.open_door = jax.jit(open_door)


# --------------------------------------------------------------------------- one batch
def _frame0_pose(data, env, i) -> tuple[np.ndarray, np.ndarray]:
    return (np.asarray(data.site_xpos[i, env.frame0_site], float),
            np.asarray(data.site_xmat[i, env.frame0_site], float).reshape(3, 3))


def _door_yaw(data, env, i) -> float:
    q = np.asarray(data.mocap_quat[i, env.door_mocap], float)
    return 2.0 * math.atan2(q[3], q[0])


def _true_residual_yaw(data, env, i) -> float:
    """The base's heading against the door's inward normal (0: facing it), from the physics state."""
    _, r0 = _frame0_pose(data, env, i)
    return wrap_angle(math.atan2(r0[1, 0], r0[0, 0]) - _door_yaw(data, env, i) - math.pi)


def _approach(programs, far_cams, state, geom, config: MissionConfig, rows: list[dict]):
    """`mission.approach` over the batch: each world's base camera depth (the door plane and the
    handle's pixels standing out of it, `far_handle`) gives its goal, frame 0 `approach_standoff_m`
    in front of the plane straight in front of the grasp point and facing the door, carried in the
    world frame by the physics' frame-0 pose (the odometry's) and replaced by a new look every
    `approach_relook_s` while the world is farther than `approach_relook_min_m` from the plane; a
    world that sees no handle at its first look faces the door and backs away until it does. The
    base drives as `mission.approach`'s (its speed capped also by the env's base speed). Sets the
    outcome of the worlds whose approach failed; returns (state, control steps taken)."""
    import jax.numpy as jnp

    from door_rl.perception.door_plane import NoDoorPlane, PlaneFitConfig, fit_door_plane

    env = programs.env
    n = len(rows)
    dt = float(env.dt)
    intr = far_cams.intrinsics[BASE_CAMERA]
    fit = PlaneFitConfig()
    right = np.asarray(state.info["door_params"]["right_hinged"]) > 0.5
    speed = min(config.approach_speed_m_s, float(min(env.config.base_speed[:2])))
    yaw_max = min(config.max_yaw_rate_rad_s, float(env.config.base_speed[2]))
    relook_steps = max(1, int(round(config.approach_relook_s / dt)))
    max_steps = int(round(config.approach_timeout_s / dt))
    goal = np.zeros((n, 3))
    has_goal = np.zeros(n, bool)
    velocity = np.zeros((n, 3))  # backing away (or standing)
    active = np.ones(n, bool)
    looks = [[] for _ in range(n)]
    steps = 0
    while active.any():
        d = state.pipeline_state
        p0 = np.asarray(d.site_xpos[:, env.frame0_site], float)
        r0 = np.asarray(d.site_xmat[:, env.frame0_site], float).reshape(n, 3, 3)
        heading = np.arctan2(r0[:, 1, 0], r0[:, 0, 0])
        err = goal[:, :2] - p0[:, :2]
        err_heading = np.array([wrap_angle(v) for v in goal[:, 2] - heading])
        arrived = has_goal & (np.linalg.norm(err, axis=1) <= config.approach_tolerance_m) & (
            np.abs(err_heading) <= config.approach_heading_tolerance_rad)
        for i in np.nonzero(active & arrived)[0]:
            active[i] = False
            rows[i].update(approach_ok=True, approach_time_s=steps * dt)
        if steps >= max_steps:
            for i in np.nonzero(active)[0]:
                rows[i]["outcome"] = "not_reached" if has_goal[i] else "handle_not_seen"
                rows[i].update(approach_ok=False, approach_time_s=steps * dt)
            active[:] = False
        if not active.any():
            break
        depth = far_cams.render(state)[BASE_CAMERA]["depth_m"]
        for i in np.nonzero(active)[0]:
            try:
                plane = fit_door_plane(intr, depth[i], fit)
            except NoDoorPlane:
                if not has_goal[i]:
                    rows[i]["outcome"] = "no_door_in_view"
                    rows[i]["approach_ok"] = False
                    active[i] = False
                continue
            nrm, c = plane_in_frame0(plane, geom)
            distance = -c  # frame 0's origin in front of the plane
            if has_goal[i] and distance <= config.approach_relook_min_m:
                continue
            grasp, count = far_handle(depth[i], intr, geom, config, nrm, c, bool(right[i]))
            looks[i].append({"time_s": steps * dt, "distance_m": distance, "points": count})
            if grasp is not None:
                rows[i]["approach_grasp_height_m"] = float(grasp[2]) + geom.frame0_height_m
                on_plane = grasp - (float(grasp @ nrm) - c) * nrm
                g = on_plane + config.approach_standoff_m * nrm
                goal[i, :2] = (p0[i] + r0[i] @ np.array([g[0], g[1], 0.0]))[:2]
                goal[i, 2] = heading[i] + math.atan2(-nrm[1], -nrm[0])
                has_goal[i], velocity[i] = True, 0.0
            elif not has_goal[i]:
                if distance > config.approach_max_distance_m:
                    rows[i].update(outcome="handle_not_seen", approach_ok=False)
                    active[i] = False
                    continue
                away = min(speed, 0.2) * nrm[:2]  # no handle in view yet: face the door, back away
                rate = float(np.clip(config.align_gain_per_s * plane.yaw_error_rad, -yaw_max, yaw_max))
                velocity[i] = (away[0], away[1], rate)
        use_goal = has_goal & active
        state = programs.drive(state, jnp.asarray(goal, jnp.float32), jnp.asarray(use_goal),
                               jnp.asarray(np.where(active[:, None], velocity, 0.0), jnp.float32), relook_steps,
                               speed, config.approach_gain_per_s, config.align_gain_per_s, yaw_max)
        steps += relook_steps
    d = state.pipeline_state
    for i in range(n):
        rows[i]["approach_looks"] = len(looks[i])
        rows[i]["approach_first_look"] = looks[i][0] if looks[i] else None
        # Where it ended, by the physics' truth: frame 0 from the panel's outer face, sideways from
        # the grasp point along the door, and its heading against facing the door.
        p0, _ = _frame0_pose(d, env, i)
        centre = np.asarray(d.geom_xpos[i, env.panel_geom], float)
        axes = np.asarray(d.geom_xmat[i, env.panel_geom], float).reshape(3, 3)
        half = np.asarray(state.info["door"]["geom_size"][i, env._panel_geom_row], float)
        grasp = np.asarray(d.site_xpos[i, env.handle_grasp_site], float)
        rows[i].update(approach_end_plane_m=float((p0 - centre) @ axes[:, 0] - half[0]),
                       approach_end_lateral_m=float((p0 - grasp) @ axes[:, 1]),
                       approach_end_heading_rad=_true_residual_yaw(d, env, i))
    return state, steps


def _run_batch(programs, cams, detector, keys, geom, config: MissionConfig, bc: BatchedConfig, perturbed: bool,
               rng: np.random.Generator, through: str = "open") -> list[dict]:
    import jax.numpy as jnp

    from door_rl.perception.camera import CameraIntrinsics
    from door_rl.perception.door_plane import NoDoorPlane, PlaneFitConfig, fit_door_plane

    env = programs.env
    n = len(keys)
    dt = float(env.dt)
    vmax = float(env.config.base_speed[2])
    base_cams, wrist_cams, far_cams = cams
    state = programs.reset(keys)
    q_park = np.asarray(state.info["q_target"], float)
    right = np.asarray(state.info["door_params"]["right_hinged"]) > 0.5
    rows = [{"right_hinged": bool(right[i]),
             "handle_height_m": float(state.info["door_params"]["handle_height_m"][i]),
             "yaw_error_start_rad": float(state.info["door_params"]["yaw_error_rad"][i]),
             "platform_distance_m": float(state.info["door_params"]["platform_distance_m"][i]),
             "lateral_offset_m": float(state.info["door_params"]["lateral_offset_m"][i]),
             "outcome": None, "steps": {}} for i in range(n)]
    contact_phase = [None] * n

    def note_contact(phase):
        """The phase in which each world's robot first touched the panel (the collision test)."""
        flags = np.asarray(state.info["episode_violations"]["contact"]) > 0.5
        for i in np.nonzero(flags)[0]:
            if contact_phase[i] is None:
                contact_phase[i] = phase

    calib = rng.normal(0.0, bc.calibration_offset_std_rad, (n, 6)) if perturbed else np.zeros((n, 6))

    # ---- approach
    rows_steps = {}
    if far_cams is not None:
        state, rows_steps["approach"] = _approach(programs, far_cams, state, geom, config, rows)
        note_contact("approach")

    # ---- align
    intr_b = base_cams.intrinsics[BASE_CAMERA]
    fit = PlaneFitConfig()
    planes = [None] * n
    pending = np.array([r["outcome"] is None for r in rows])  # an approach that failed ends the sequence
    align_steps = 0
    for rnd in range(bc.align_rounds + 1):
        depth = base_cams.render(state)[BASE_CAMERA]["depth_m"]
        yaw = np.zeros(n)
        for i in np.nonzero(pending)[0]:
            try:
                plane = fit_door_plane(intr_b, depth[i], fit)
            except NoDoorPlane:
                rows[i]["outcome"] = "no_door_in_view"
                pending[i] = False
                continue
            yaw[i] = plane.yaw_error_rad
            rows[i]["align_yaw_measured_rad"] = plane.yaw_error_rad
            rows[i]["align_rounds"] = rnd
            if abs(plane.yaw_error_rad) <= config.align_tolerance_rad:
                planes[i] = plane_in_frame0(plane, geom)
                pending[i] = False
        if not pending.any() or rnd == bc.align_rounds:
            break
        # One turn per round for the measured yaw, all worlds over the same number of steps (the
        # largest yaw at the base's full yaw speed): each world at its own constant rate.
        turn = np.where(pending, yaw, 0.0)
        steps = max(1, int(math.ceil(np.abs(turn).max() / (vmax * dt))))
        rate = turn / (steps * dt)
        state, k = programs.move(state, jnp.asarray(state.info["q_target"]), jnp.asarray(rate, jnp.float32),
                                 jnp.full(n, steps, jnp.int32), bc.align_settle_steps)
        align_steps += int(k) + bc.align_settle_steps
        note_contact("align")
    for i in np.nonzero(pending)[0]:
        rows[i]["outcome"] = "not_aligned"
    data = state.pipeline_state
    for i in range(n):
        rows[i]["align_residual_yaw_true_rad"] = _true_residual_yaw(data, env, i)
        rows[i]["aligned"] = planes[i] is not None
    rows_steps["align"] = align_steps

    # ---- look and locate
    intr_w = wrist_cams.intrinsics[WRIST_CAMERA]
    if intr_w != CameraIntrinsics.from_model(geom.mj_model, WRIST_CAMERA, config.image_width, config.image_height):
        raise ValueError("the wrist camera's rendered intrinsics differ from those mission.locate assumes")
    q_from = q_park.copy()
    found = [None] * n  # (reason, estimate, world pose of frame 0 at the image, true grasp point, angles)
    looked = np.zeros(n, bool)

    def look(name, aims, standoff, active):
        """One batched look: the active worlds' arms to their look poses, the others held; images;
        `locate` per active world. Returns {world: (reason, estimate, capture)}."""
        nonlocal state
        goals = np.asarray(state.info["q_target"], float).copy()
        reach = {}
        for i in np.nonzero(active)[0]:
            n_i, c_i = planes[i]
            q = look_pose(geom, config, n_i, c_i, q_from[i], aims[i], standoff)
            if q is None:
                reach[i] = False
            else:
                goals[i], reach[i] = q, True
        settle = int(round(config.settle_s / dt))
        state, k = programs.move(state, jnp.asarray(goals, jnp.float32), jnp.zeros(n, jnp.float32),
                                 jnp.zeros(n, jnp.int32), settle)
        rows_steps[name] = int(k) + settle
        note_contact(name)
        images = wrist_cams.render(state)[WRIST_CAMERA]
        d = state.pipeline_state
        out = {}
        for i, ok in reach.items():
            if not ok:
                out[i] = ("look_pose_unreachable", None, None)
                continue
            q_meas = np.asarray(d.qpos[i][env.arm_qpos], float)
            if perturbed:  # the encoders' offsets and noise enter the camera's pose, not the physics
                q_meas = q_meas + calib[i] + rng.normal(0.0, bc.joint_noise_std_rad, 6)
            n_i, c_i = planes[i]
            reason, est, rec = locate(detector, images["images"][i], images["depth_m"][i], q_meas, geom, config,
                                      n_i, c_i, bool(right[i]))
            q_from[i] = goals[i]
            p0, r0 = _frame0_pose(d, env, i)
            capture = {"frame0_pos": p0, "frame0_rot": r0, "truth": np.asarray(d.site_xpos[i, env.handle_grasp_site]),
                       "door": float(d.qpos[i][env.door_qpos]),
                       "record": rec}
            out[i] = (reason, est, capture)
        return out

    search_active = np.array([planes[i] is not None for i in range(n)])
    for j, shift in enumerate((0.0, config.search_shift_m, -config.search_shift_m)):
        if not search_active.any():
            break
        aims = {i: search_aim(geom, config, *planes[i], shift, bool(right[i]),
                              rows[i].get("approach_grasp_height_m") if j == 0 else None)
                for i in range(n) if planes[i] is not None}
        res = look(f"search{j + 1}", aims, None, search_active)
        for i, (reason, est, cap) in res.items():
            looked[i] |= reason != "look_pose_unreachable"
            if est is not None:
                found[i] = (reason, est, cap)
                rows[i]["found_at"] = f"search{j + 1}"
                search_active[i] = False
    measure_active = np.array([f is not None for f in found])
    for j in range(2):
        if not measure_active.any():
            break
        aims = {i: measure_aim(geom, config, found[i][1], planes[i][0], bool(right[i]))
                for i in np.nonzero(measure_active)[0]}
        res = look(f"measure{j + 1}", aims, config.second_look_standoff_m, measure_active)
        for i, (reason, est, cap) in res.items():
            measure_active[i] = False
            if est is None:  # lost at the centred look: the last estimate and its verdict stay
                continue
            moved = float(np.linalg.norm(est.grasp_point_m - found[i][1].grasp_point_m))
            found[i] = (reason, est, cap)
            rows[i]["used_look"] = f"measure{j + 1}"
            measure_active[i] = moved >= 0.01
    for i in range(n):
        if rows[i]["outcome"] is not None:
            continue
        if found[i] is None:
            rows[i]["outcome"] = "handle_not_found" if looked[i] else "look_pose_unreachable"
        elif found[i][0] is not None:
            rows[i]["outcome"] = found[i][0]

    # ---- the estimate's error and the offset at rest (the simulator's bookkeeping of the
    # estimate: the true grasp point is read here only to form estimate - truth, which the env
    # adds to the target the policy observes; the policy never sees the truth itself)
    offset_rest = np.zeros((n, 3))
    for i in range(n):
        if found[i] is None:
            continue
        _, est, cap = found[i]
        p0, r0 = cap["frame0_pos"], cap["frame0_rot"]
        if perturbed:  # localisation's error on the pose that takes the estimate into the door frame
            dx, dy = rng.normal(0.0, bc.localisation_noise_m, 2)
            dh = rng.normal(0.0, bc.localisation_noise_rad)
            ch, sh = math.cos(dh), math.sin(dh)
            r0 = np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]]) @ r0
            p0 = p0 + np.array([dx, dy, 0.0])
        est_world = p0 + r0 @ est.grasp_point_m
        err_world = est_world - cap["truth"]
        door_rot = np.asarray(_yaw_matrix(_door_yaw(state.pipeline_state, env, i)))
        err_door = door_rot.T @ err_world  # along the door's outward normal, along the door, up
        offset_rest[i] = np.asarray(rotate_offset(err_door, -cap["door"], right[i]))
        rows[i].update(estimate_error_m=err_door.tolist(), estimate_error_norm_m=float(np.linalg.norm(err_world)),
                       estimate_lever_length_m=est.lever_length_m, estimate_height_m=est.height_m,
                       estimate_standoff_m=est.standoff_m, detector_score=est.score, handle_points=est.points)
        rows[i].setdefault("used_look", rows[i].get("found_at"))

    if through == "locate":  # the phases up to the estimate only (a test of them; nothing opened)
        for i, row in enumerate(rows):
            row["steps"] = dict(rows_steps)
            row["contact_before_open"] = contact_phase[i] is not None
            row["contact_phase"] = contact_phase[i]
            row["violations"] = {k: bool(np.asarray(v[i]) > 0.5) for k, v in state.info["episode_violations"].items()}
            row["failure"] = row["outcome"]
            row["outcome"] = row["outcome"] or "located"
            row["success"] = False
        return rows

    # ---- park, then open
    settle = int(round(config.settle_s / dt))
    state, k = programs.move(state, jnp.asarray(q_park, jnp.float32), jnp.zeros(n, jnp.float32),
                             jnp.zeros(n, jnp.int32), settle)
    rows_steps["park"] = int(k) + settle
    note_contact("park")
    attempt = np.array([r["outcome"] is None for r in rows])
    c = programs.open_door(state, jnp.asarray(offset_rest, jnp.float32), jnp.asarray(attempt))
    violations = {k: np.asarray(v) > 0.5 for k, v in c["violations"].items()}
    door_final = np.asarray(c["state"].pipeline_state.qpos[:, env.door_qpos])
    c = {k: np.asarray(v) for k, v in c.items() if k not in ("state", "violations")}
    for i, row in enumerate(rows):
        row["steps"] = dict(rows_steps)
        row["contact_before_open"] = contact_phase[i] is not None
        row["contact_phase"] = contact_phase[i] if contact_phase[i] is not None else (
            "open" if violations["contact"][i] else None)
        row["violations"] = {k: bool(v[i]) for k, v in violations.items()}
        row["door_angle_final_rad"] = float(door_final[i])
        if not attempt[i]:
            continue
        row.update(success=bool(c["success"][i]), open_steps=int(c["length"][i]),
                   time_to_target_s=float(c["steps_to_success"][i] * dt) if c["steps_to_success"][i] >= 0 else None,
                   peak_door_vel_rad_s=float(c["peak_door_speed"][i]), contact_steps=int(c["contact_steps"][i]),
                   latch_released=bool(c["released"][i]), grasped_before_unlatch=bool(c["grasped"][i]),
                   grasp_let_go_before_unlatch=bool(c["grasp_broken"][i]), door_reached_target=bool(c["at_target"][i]),
                   peak_handle_angle_rad=float(c["peak_handle"][i]), peak_door_angle_rad=float(c["peak_door"][i]))
        row["outcome"] = "opened" if row["door_reached_target"] else "open_failed"
    for row in rows:
        row.setdefault("success", False)
        row["failure"] = failure_kind(row_facts(row), bc.position_tolerance_m)
        row["success"] = row["failure"] is None
    return rows


def row_facts(row: dict) -> MissionFacts:
    """A batched world's facts for `failure_kind`, from the env's flags over the whole sequence:
    the strict rule's contact flag at any step, its success, the latch released, the grasp let go
    before it, and the door at its target (where the strict rule then failed, on speed)."""
    opening = row["outcome"] in OPENING_OUTCOMES
    return MissionFacts(outcome=row["outcome"], contact=bool(row["violations"].get("contact")),
                        success=bool(row["success"]), estimate_error_m=row.get("estimate_error_norm_m"),
                        latch_released=bool(row["latch_released"]) if opening else False,
                        grasp_let_go=bool(row["grasp_let_go_before_unlatch"]) if opening else None,
                        overspeed=bool(row["door_reached_target"]) if opening else False)


def _approach_summary(rows: list[dict]) -> dict:
    """Where the approaches that arrived ended (by the truth) and how long they took."""
    if not rows:
        return {}
    plane = np.array([r["approach_end_plane_m"] for r in rows])
    lateral = np.abs([r["approach_end_lateral_m"] for r in rows])
    heading = np.degrees(np.abs([r["approach_end_heading_rad"] for r in rows]))
    times = np.array([r["approach_time_s"] for r in rows])
    return {"end_plane_m_min": float(plane.min()), "end_plane_m_max": float(plane.max()),
            "end_lateral_mm_median": float(np.median(lateral) * 1000), "end_lateral_mm_max": float(lateral.max() * 1000),
            "end_heading_deg_max": float(heading.max()), "time_s_median": float(np.median(times)),
            "time_s_max": float(times.max())}


def summarize(rows: list[dict], control_dt_s: float) -> dict:
    """Success, per-phase counts, failures by kind, the estimate's errors and the motion figures
    of `run_batched`'s rows."""
    n = len(rows)
    attempted = [r for r in rows if r["outcome"] in ("opened", "open_failed")]
    wins = [r for r in rows if r["success"]]
    errs = np.array([r["estimate_error_norm_m"] for r in rows if r.get("estimate_error_norm_m") is not None])
    axes = np.array([r["estimate_error_m"] for r in rows if r.get("estimate_error_m") is not None])
    located = [r for r in attempted if r.get("estimate_error_norm_m") is not None]
    res_meas = np.array([abs(r["align_yaw_measured_rad"]) for r in rows if r["aligned"]])
    res_true = np.array([abs(r["align_residual_yaw_true_rad"]) for r in rows if r["aligned"]])
    t60 = np.array([r["time_to_target_s"] for r in wins if r.get("time_to_target_s") is not None])
    peak = np.array([r["peak_door_vel_rad_s"] for r in attempted])
    approached = any("approach_ok" in r for r in rows)
    pct = lambda a, q: float(np.percentile(a, q)) if len(a) else None  # noqa: E731
    mm = lambda a, q: None if not len(a) else float(np.percentile(a, q) * 1000)  # noqa: E731
    return {
        "doors": n, "success_rate": len(wins) / n if n else math.nan,
        "phase_counts": {**({"approached": sum(bool(r.get("approach_ok")) for r in rows)} if approached else {}),
                         "aligned": sum(r["aligned"] for r in rows),
                         "handle_seen": sum(r.get("found_at") is not None for r in rows),
                         "located": len(located) + sum(r["outcome"] == "located" for r in rows),
                         "door_reached_target": sum(r["outcome"] == "opened" for r in rows),
                         "success": len(wins)},
        **({"approach": _approach_summary([r for r in rows if r.get("approach_ok")])} if approached else {}),
        "found_at": {k: sum(r.get("found_at") == k for r in rows) for k in ("search1", "search2", "search3")},
        "failures": {k: v for k in FAILURES if (v := sum(r["failure"] == k for r in rows))},
        "estimate_error_median_mm": mm(errs, 50), "estimate_error_p90_mm": mm(errs, 90),
        "estimate_error_max_mm": None if not len(errs) else float(errs.max() * 1000),
        "estimate_bias_mm": (axes.mean(axis=0) * 1000).tolist() if len(axes) else None,
        "align_residual_yaw_measured_deg_max": float(np.degrees(res_meas.max())) if len(res_meas) else None,
        "align_residual_yaw_true_deg_max": float(np.degrees(res_true.max())) if len(res_true) else None,
        "align_rounds_max": max((r.get("align_rounds", 0) for r in rows), default=0),
        "contact_episodes": sum(bool(r["violations"].get("contact")) for r in rows),
        "contact_before_open": sum(r["contact_before_open"] for r in rows),
        "contact_steps_total": int(sum(r.get("contact_steps", 0) for r in attempted)),
        "peak_door_vel_rad_s_median": pct(peak, 50), "peak_door_vel_rad_s_max": float(peak.max()) if len(peak) else None,
        "time_to_target_s_median": pct(t60, 50), "time_to_target_s_max": float(t60.max()) if len(t60) else None,
        "control_dt_s": control_dt_s,
    }


def run_batched(policy_dir="trained/door_open_ppo", detector_dir="trained/handle_detector", doors: int = 16,
                seed: int = 0, perturbed: bool = False, config: MissionConfig = MissionConfig(),
                batched: BatchedConfig = BatchedConfig(), log=lambda line: None, on_batch=None,
                through: str = "open", door_ids=None) -> dict:
    """The sequence over `doors` randomized doors (door k drawn from the key fold_in(seed, k), so a
    door is the same whatever the batch size), `batched.batch_worlds` at a time; returns the
    settings, the summary and one row per door (its draws, phases' numbers, estimate, outcome and
    failure's kind). `on_batch(result so far)`, if given, is called after each batch (a long run
    keeps what it has measured if it is stopped). `through` "locate" stops after the handle's
    estimate (nothing parked or opened; a door that got that far has the outcome "located").
    `door_ids`: run these doors (by their number k) instead of 0 .. doors - 1."""
    import jax

    from door_rl.deploy.runner import jsonable  # NaN / Inf as null, numpy as lists
    from door_rl.io import bundled

    # The defaults found outside the repository root too (door_rl/io/bundled.py).
    policy_dir, detector_dir = bundled.resolve(policy_dir), bundled.resolve(detector_dir)
    from door_rl.perception.robot_cameras import RobotCameras
    from door_rl.training.kept import policy_functions

    check_int("run_batched doors", doors, 1, 1_000_000)
    all_ids = list(range(doors)) if door_ids is None else [int(k) for k in door_ids]
    if not all_ids or min(all_ids) < 0:
        raise ValueError(f"run_batched door_ids must be door numbers >= 0, got {door_ids!r}")
    doors = len(all_ids)
    if through not in THROUGH:
        raise ValueError(f"run_batched through must be one of {THROUGH}, got {through!r}")
    if not isinstance(config, MissionConfig):
        raise ValueError(f"run_batched config must be a MissionConfig, got {type(config).__name__}")
    if not isinstance(batched, BatchedConfig):
        raise ValueError(f"run_batched batched must be a BatchedConfig, got {type(batched).__name__}")
    t_start = time.perf_counter()
    worlds = min(batched.batch_worlds, doors)
    env = build_env(policy_dir, worlds, perturbed, batched.yaw_error_rad, batched.approach_from_m,
                    batched.approach_lateral_m)
    deterministic, _, policy_info = policy_functions(policy_dir, env)
    open_steps = config.open_timeout_steps or int(env.config.episode_length)
    programs = _Programs(env, deterministic, open_steps, batched.move_max_steps, batched.move_tolerance_rad)
    cams = (RobotCameras(env, worlds, config.depth_width, config.depth_height, cameras=(BASE_CAMERA,)),
            RobotCameras(env, worlds, config.image_width, config.image_height, cameras=(WRIST_CAMERA,)),
            RobotCameras(env, worlds, config.approach_depth_width, config.approach_depth_height,
                         cameras=(BASE_CAMERA,)) if batched.approach_from_m is not None else None)
    geom = RobotGeometry.from_model(env.mj_model)
    detector = load_detector(detector_dir)
    rng = np.random.default_rng(seed + (1 << 20 if perturbed else 0))
    root = jax.random.PRNGKey(seed)
    def result(rows):
        return {"policy": str(policy_dir), "detector": str(detector_dir), "perturbed": perturbed, "seed": seed,
                "doors": len(rows), "doors_asked": doors, "batch_worlds": worlds, "policy_checkpoint": policy_info["checkpoint"],
                "env_config": jsonable(dataclasses.asdict(env.config)),
                "perturbations_on": perturbations_on() if perturbed else None,
                "config": jsonable(dataclasses.asdict(config)), "batched": jsonable(dataclasses.asdict(batched)),
                "summary": summarize(rows, float(env.dt)), "wall_s": time.perf_counter() - t_start,
                "rows": rows}

    rows = []
    for start in range(0, doors, worlds):
        t0 = time.perf_counter()
        ids = all_ids[start:start + worlds]
        spare = max(all_ids) + 1
        padded = ids + [spare + j for j in range(worlds - len(ids))]  # a short last batch filled with spare doors
        keys = jax.vmap(lambda k: jax.random.fold_in(root, k))(np.asarray(padded, np.uint32))
        batch = _run_batch(programs, cams, detector, keys, geom, config, batched, perturbed, rng, through)
        wall = time.perf_counter() - t0
        for k, row in zip(ids, batch):
            row.update(door=k, batch_wall_s=wall)
            rows.append(jsonable(row))
        done = sum(r["success"] for r in rows)
        log(f"doors {ids[0]}-{ids[-1]}: {wall:.1f} s ({wall / len(ids):.2f} s a door), success so far {done}/{len(rows)}")
        if on_batch is not None:
            on_batch(result(rows))
    return result(rows)

