"""A stand-in robot for the numpy policy runner: the scene in plain MuJoCo on the CPU behind the
runner's driver protocol (`door_rl.deploy.robot.RobotDriver`), with the usual sim-to-real
perturbations switched on by default.

`StandInDriver(config, seed)` is one robot in front of one door. `reset()` draws a door and a
placement as the MJX tasks' `Randomization` defaults do (and the episode's perturbations),
parks the arm at the home pose as `DoorEnv.reset` does and builds the model as the task's
(base welded for DoorReach, mobile for DoorOpen). `read()` is what a real robot would report
(noise, calibration offsets, latency, the perception's target error); `send()` applies a
command and advances the physics by one control period (`n_substeps` 4 ms steps, the latch
torque every step), exactly as `DoorEnv.step` applies an action. `status()` is the ground
truth for scoring, never seen by the runner.

The stand-in is synchronous: simulated time advances by one control period in each `send()` and
`hold()`, and otherwise only in `sleep()`. `clock()` is the simulated time; `sleep(dt)` lets dt of
it pass without a command (in whole control periods), so it is a no-op in a runner loop that
sends every period (the wait to the period's end is then 0) and keeps time moving in a period
where the runner sends nothing. A runner given `clock=driver.clock, sleep=driver.sleep` runs as
fast as the physics, with the timing it would see on a robot.

Layer: sim (plain MuJoCo on the CPU). May import door_rl.robot, door_rl.expert, door_rl.deploy,
door_rl.validation; no jax of its own (door_rl.robot.kinematics, reached through
door_rl.robot.scene_model, imports it), nothing of the MJX tasks (door_rl.envs).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import weakref

import mujoco
import numpy as np

from door_rl.deploy.robot import RobotCommand, RobotState
from door_rl.robot import assets, door
from door_rl.robot.arm_mjcf import PALM_CENTER_Z_M
from door_rl.robot.kinematics import ARM_DH
from door_rl.robot.scene_model import (APPROACH_MAX_DISTANCE_M, PLACEMENT_LIMITS, PLACEMENT_RANGES, Q_HOME, SceneIds,
                                       door_root_pose, planar_from_world, planar_to_world)
from door_rl.validation import check_int, check_range

TASKS = ("DoorReach", "DoorOpen")
# DoorReach's success rules, as `door_rl.envs.config.REACH_SUCCESS_RULES` (sim imports no jax, so
# not from there; tests/test_standin.py holds the two equal).
REACH_SUCCESS_RULES = ("grasp", "position")
PHYSICS_DT_S = 0.004  # xml/scene.xml's timestep; the control period is a whole number of them

# The perception module's measured error (docs/perception.md, "Results: the positioning
# protocol", kept detector's boxes at 320x240): the 3-D error of the handle's position at 50 cm
# is 7.0 mm (median). An isotropic Gaussian error with per-axis std s has a median norm of
# 1.538 s (chi, 3 dof), so s = 7.0 / 1.538 = 4.55 mm gives that median.
PERCEPTION_MEDIAN_3D_ERROR_M = 0.0070
_CHI3_MEDIAN = 1.5382
PERCEPTION_TARGET_ERROR_STD_M = PERCEPTION_MEDIAN_3D_ERROR_M / _CHI3_MEDIAN

# The stand-in's doors are heavier and stiffer (and lighter and softer) than the tasks train on
# (door.DOOR_RANGES: damping 1-6 N·m·s/rad, handle stiffness 1-2.5 N·m/rad), inside what the
# door family supports (door.DOOR_LIMITS).
STANDIN_DOOR_DAMPING = (0.5, 12.0)
STANDIN_MAX_DISTANCE_M = APPROACH_MAX_DISTANCE_M  # the farthest platform start (the tasks' own placements end at 1 m)
STANDIN_HANDLE_STIFFNESS = (0.7, 4.0)

# The env's collision probes (door_rl.envs.rewards.ARM_PROBES, repeated here: this layer imports
# no env; tests/test_standin.py checks the two agree): (name, body, offset in the body's frame).
ARM_PROBES = (
    ("elbow", "link3", (0.0, 0.0, 0.0)),
    ("forearm_mid", "link4", (0.0, 0.0, 0.5 * ARM_DH.d_m[3])),
    ("wrist_centre", "link5", (0.0, 0.0, 0.0)),
    ("palm", "gripper", (0.0, 0.0, PALM_CENTER_Z_M)),
)
ARM_PROBE_RADIUS_M = 0.05
GRASP_FRICTION = (1.0, 1.8)  # the env's Randomization.grasp_friction
ARM_START_NOISE_RAD = 0.05  # the env's Randomization.arm_start_noise_rad


class StandInStopped(RuntimeError):
    """A command sent to a stand-in robot after `stop()` (until the next `reset()`)."""


class StandInRenderError(RuntimeError):
    """`StandInDriver.render` could not make an image (no OpenGL context, e.g. on a headless machine)."""


def _pair(name: str, value, lo: float, hi: float) -> None:
    v = tuple(value)
    if len(v) != 2:
        raise ValueError(f"StandInConfig.{name} must be a (lo, hi) pair, got {value!r}")
    check_range(f"StandInConfig.{name}[0]", v[0], lo, hi)
    check_range(f"StandInConfig.{name}[1]", v[1], lo, hi)
    if v[0] > v[1]:
        raise ValueError(f"StandInConfig.{name} must satisfy lo <= hi, got ({v[0]:g}, {v[1]:g})")


@dataclasses.dataclass(frozen=True)
class StandInConfig:
    """The stand-in robot's task, control period, episode draws and perturbations.

    Defaults are the usual sim-to-real ranges: joint friction (damping) x0.7-1.3 and servo gains
    x0.8-1.2 per joint and episode, one control step of delay on what the robot reports, 5 mm
    (per axis) of noise on each target reading on top of a per-episode target error of the size
    the perception module measured (median 7.0 mm in 3-D, docs/perception.md), joint encoders
    with 2 mrad of noise and 3 mrad (std) of calibration offset, and doors outside the training
    range. `perturbations_off()` is the same config with all of it off: the robot of the
    training env (same draws of door and placement, training's door ranges, no noise or delay).

    Attributes:
      task: "DoorReach" (base welded, 7 action entries) or "DoorOpen" (mobile base, door sensing).
      control_dt_s: seconds per `send()`; a whole number of 4 ms physics steps in [0.004, 0.2].
      joint_pos_noise_std_rad: std of the noise on each reported joint angle, per reading [0, 0.1].
      joint_vel_noise_std_rad_s: std of the noise on each reported joint velocity [0, 1].
      target_noise_std_m: std (per axis) of the noise on each target reading [0, 0.05] (default 5 mm).
      target_error_std_m: std (per axis) of the target's estimate error, drawn once per episode
        [0, 0.05]; default 4.55 mm, a median 3-D error of 7.0 mm (perception's, at 50 cm).
      base_pose_noise_std_m, base_heading_noise_std_rad: std of the localisation noise on the
        reported base pose in the door frame, per reading ([0, 0.05] m, [0, 0.1] rad).
      door_angle_noise_std_rad: std of the noise on the reported handle and door angles (DoorOpen) [0, 0.1].
      observation_latency_steps: control periods between a measurement and its report, 0-3
        (default 1): `read()` after the n-th `send()` returns the state after send n - latency.
      command_latency_steps: control periods between `send()` and the servos acting on it, 0-3
        (default 0): the n-th command is applied in the period of send n + latency; until then
        the servos keep their previous targets.
      actuator_gain_scale: (lo, hi), each arm servo's gains (kp, kv) scaled by a factor drawn
        uniformly per joint and episode, within [0.3, 3].
      joint_damping_scale: (lo, hi), each arm joint's damping (friction) scaled likewise, [0.1, 5].
      calibration_offset_std_rad: std of each joint's encoder offset, drawn per episode [0, 0.1]:
        the robot reports q + offset and servos a target t to t - offset.
      door_damping, handle_stiffness: (lo, hi) of the doors drawn (uniformly), within the door
        family's limits (door.DOOR_LIMITS); the default reaches beyond training's door.DOOR_RANGES.
      handle_height_m, door_width_m, platform_distance_m, lateral_offset_m, yaw_error_rad,
        right_hinge_probability, grasp_friction, arm_start_noise_rad: the episode draws of the
        env's `Randomization` (its defaults); not perturbations. platform_distance_m may reach
        STANDIN_MAX_DISTANCE_M, beyond the tasks' 1 m: a start for the full opening's approach.
      success_distance_m: DoorReach succeeds within this distance with the fingers closed on the lever.
      reach_success: DoorReach's rule, as the env's `EnvConfig.reach_success`: "grasp" (within
        success_distance_m with the fingers closed on the lever) or "position" (within it, the
        fingers not asked).
      door_target_rad: DoorOpen succeeds when the door is open this far.
    """

    task: str = "DoorReach"
    control_dt_s: float = 0.02
    joint_pos_noise_std_rad: float = 0.002
    joint_vel_noise_std_rad_s: float = 0.02
    target_noise_std_m: float = 0.005
    target_error_std_m: float = PERCEPTION_TARGET_ERROR_STD_M
    base_pose_noise_std_m: float = 0.005
    base_heading_noise_std_rad: float = 0.005
    door_angle_noise_std_rad: float = 0.005
    observation_latency_steps: int = 1
    command_latency_steps: int = 0
    actuator_gain_scale: tuple = (0.8, 1.2)
    joint_damping_scale: tuple = (0.7, 1.3)
    calibration_offset_std_rad: float = 0.003
    door_damping: tuple = STANDIN_DOOR_DAMPING
    handle_stiffness: tuple = STANDIN_HANDLE_STIFFNESS
    handle_height_m: tuple = door.DOOR_RANGES["handle_height_m"]
    door_width_m: tuple = door.DOOR_RANGES["door_width_m"]
    platform_distance_m: tuple = PLACEMENT_RANGES["platform_distance_m"]
    lateral_offset_m: tuple = PLACEMENT_RANGES["lateral_offset_m"]
    yaw_error_rad: tuple = PLACEMENT_RANGES["yaw_error_rad"]
    right_hinge_probability: float = door.RIGHT_HINGE_PROBABILITY
    grasp_friction: tuple = GRASP_FRICTION
    arm_start_noise_rad: float = ARM_START_NOISE_RAD
    success_distance_m: float = 0.02
    reach_success: str = "grasp"
    door_target_rad: float = math.radians(60.0)

    def __post_init__(self):
        if self.task not in TASKS:
            raise ValueError(f"StandInConfig.task must be one of {TASKS}, got {self.task!r}")
        check_range("StandInConfig.control_dt_s", self.control_dt_s, PHYSICS_DT_S, 0.2)
        if abs(self.control_dt_s / PHYSICS_DT_S - round(self.control_dt_s / PHYSICS_DT_S)) > 1e-6:
            raise ValueError(f"StandInConfig.control_dt_s must be a whole number of {PHYSICS_DT_S:g} s physics "
                             f"steps, got {self.control_dt_s:g}")
        for name, hi in (("joint_pos_noise_std_rad", 0.1), ("joint_vel_noise_std_rad_s", 1.0),
                         ("target_noise_std_m", 0.05), ("target_error_std_m", 0.05),
                         ("base_pose_noise_std_m", 0.05), ("base_heading_noise_std_rad", 0.1),
                         ("door_angle_noise_std_rad", 0.1), ("calibration_offset_std_rad", 0.1),
                         ("arm_start_noise_rad", 0.3)):
            check_range(f"StandInConfig.{name}", getattr(self, name), 0.0, hi)
        check_int("StandInConfig.observation_latency_steps", self.observation_latency_steps, 0, 3)
        check_int("StandInConfig.command_latency_steps", self.command_latency_steps, 0, 3)
        _pair("actuator_gain_scale", self.actuator_gain_scale, 0.3, 3.0)
        _pair("joint_damping_scale", self.joint_damping_scale, 0.1, 5.0)
        for name in ("door_damping", "handle_stiffness", "handle_height_m", "door_width_m"):
            _pair(name, getattr(self, name), *door.DOOR_LIMITS[name])
        for name in ("platform_distance_m", "lateral_offset_m", "yaw_error_rad"):
            # The stand-in may start the platform farther than the tasks place it (up to
            # STANDIN_MAX_DISTANCE_M): the full opening's approach drives in from there.
            lo, hi = PLACEMENT_LIMITS[name]
            _pair(name, getattr(self, name), lo, STANDIN_MAX_DISTANCE_M if name == "platform_distance_m" else hi)
        _pair("grasp_friction", self.grasp_friction, 0.1, 3.0)
        check_range("StandInConfig.right_hinge_probability", self.right_hinge_probability, 0.0, 1.0)
        check_range("StandInConfig.success_distance_m", self.success_distance_m, 1e-4, 0.2)
        if self.reach_success not in REACH_SUCCESS_RULES:
            raise ValueError(f"StandInConfig.reach_success must be one of {REACH_SUCCESS_RULES}, got {self.reach_success!r}")
        check_range("StandInConfig.door_target_rad", self.door_target_rad, 0.05, math.radians(95.0))

    @property
    def n_substeps(self) -> int:
        """Physics steps per control period."""
        return int(round(self.control_dt_s / PHYSICS_DT_S))

    @property
    def mobile_base(self) -> bool:
        return self.task == "DoorOpen"

    def perturbations_off(self) -> "StandInConfig":
        """This config with every perturbation off: no noise, no latency, nominal gains, damping
        and calibration, no target error, and training's door ranges (door.DOOR_RANGES)."""
        return dataclasses.replace(
            self, joint_pos_noise_std_rad=0.0, joint_vel_noise_std_rad_s=0.0, target_noise_std_m=0.0,
            target_error_std_m=0.0, base_pose_noise_std_m=0.0, base_heading_noise_std_rad=0.0,
            door_angle_noise_std_rad=0.0, observation_latency_steps=0, command_latency_steps=0,
            actuator_gain_scale=(1.0, 1.0), joint_damping_scale=(1.0, 1.0), calibration_offset_std_rad=0.0,
            door_damping=door.DOOR_RANGES["door_damping"], handle_stiffness=door.DOOR_RANGES["handle_stiffness"])

    @classmethod
    def unperturbed(cls, **fields) -> "StandInConfig":
        """`StandInConfig(**fields).perturbations_off()`: the training env's robot."""
        return cls(**fields).perturbations_off()


def perturbations_off(config: StandInConfig | None = None) -> StandInConfig:
    """`config` (default: `StandInConfig()`) with every perturbation off."""
    return (config if config is not None else StandInConfig()).perturbations_off()


@dataclasses.dataclass(frozen=True)
class EpisodeDraws:
    """What `reset()` drew for one episode (ground truth; the runner never sees it)."""

    episode_seed: int
    door_params: door.DoorParams
    placement_distance_m: float
    placement_lateral_m: float
    placement_yaw_rad: float
    grasp_friction: float
    q_start_rad: np.ndarray
    gain_scale: np.ndarray  # [6]
    damping_scale: np.ndarray  # [6]
    calibration_offset_rad: np.ndarray  # [6]
    target_error_m: np.ndarray  # [3], in frame 0


def _close_renderers(renderers: dict) -> None:
    while renderers:
        renderers.popitem()[1].close()


def _uniform(u: float, r) -> float:
    return float(r[0] + u * (r[1] - r[0]))


class StandInDriver:
    """A simulated robot with the `RobotDriver` interface (read / send / hold / stop), plus
    `reset`, `clock`, `sleep`, `status` (ground truth) and `render`.

    Seeding: episode k of `StandInDriver(config, seed)` is a pure function of (seed, k) where k
    counts `reset()` calls (the constructor makes episode 0) unless `reset(episode_seed=k)`
    names it. The draws come from three independent streams (door and placement; the episode's
    perturbations; the per-reading noise) and their count never depends on the config, so a
    config and its `perturbations_off()` see the same doors, placements and start poses.

    What `read()` reports: joint angles (+ calibration offset + noise) and velocities (+ noise),
    the gripper opening, the handle's grasp point in frame 0 (+ the episode's estimate error +
    noise), frame 0's pose in the door frame (+ localisation noise), the hinge side; for DoorOpen
    also the base velocity in its own frame and the handle and door angles (+ noise) and rates
    (a DoorReach robot senses no door: those stay 0). Every report is `observation_latency_steps`
    periods old and newer than the one before (the runner's watchdog wants fresh stamps).

    Use with the runner: `Runner(policy, driver, clock=driver.clock, sleep=driver.sleep)`.

    After `stop()` the robot keeps its pose: `send()` raises `StandInStopped` until the next
    `reset()`; `hold()` and `stop()` are still accepted (hold advances time with the arm held).
    `send()` raises ValueError for a command that is not finite or not shaped [6], scalar, [3].
    """

    def __init__(self, config: StandInConfig = StandInConfig(), seed: int = 0):
        if not isinstance(config, StandInConfig):
            raise ValueError(f"StandInDriver config must be a StandInConfig, got {type(config).__name__}")
        seed = int(seed) if isinstance(seed, np.integer) else seed
        check_int("StandInDriver seed", seed, 0, 2**63 - 1)
        self.config, self.seed = config, int(seed)
        m = self.model = assets.build_model(config.mobile_base)
        if abs(m.opt.timestep - PHYSICS_DT_S) > 1e-12:
            raise ValueError(f"the scene's timestep is {m.opt.timestep:g} s, the stand-in expects {PHYSICS_DT_S:g} s")
        self.data = mujoco.MjData(m)
        self.layout = door.DoorLayout.from_model(m)
        self.ids = ids = SceneIds.from_model(m)
        self.latch = door.LatchParams()
        self.finger_travel_m = float(m.actuator_ctrlrange[ids.gripper_act, 1])
        self.lever_radius_m = float(m.geom_size[ids.lever_geom, 0])
        self.lever_half_length_m = float(m.geom_size[ids.lever_geom, 1])
        self.waist_xy = np.array(m.body_pos[ids.arm_mount_body, :2])
        self._gainprm0 = m.actuator_gainprm[ids.arm_act, 0].copy()
        self._biasprm0 = m.actuator_biasprm[ids.arm_act, 1:3].copy()
        self._damping0 = m.dof_damping[ids.arm_dof].copy()
        self._arm_ctrl_lo = m.actuator_ctrlrange[ids.arm_act, 0].copy()
        self._arm_ctrl_hi = m.actuator_ctrlrange[ids.arm_act, 1].copy()
        self._probe_bodies = np.array([m.body(body).id for _, body, _ in ARM_PROBES])
        self._probe_offsets = np.array([offset for _, _, offset in ARM_PROBES], float)
        # Geoms of the robot (the base's subtree) and the panel, for contact checks.
        base_root = int(m.body_rootid[m.body("link1").id])
        self._robot_geoms = np.nonzero(m.body_rootid[m.geom_bodyid] == base_root)[0]
        if not config.mobile_base:  # the welded base's geoms hang on the world body
            self._robot_geoms = np.union1d(self._robot_geoms, [m.geom("base_chassis").id])
        self._clock_offset = 0.0  # clock() starts at 0 (the reports of before the start are stamped earlier)
        self._episodes = 0
        self.reset()

    # ------------------------------------------------------------------ episode
    def reset(self, episode_seed: int | None = None, scene_seed: int | None = None) -> RobotState:
        """A new episode: a door and placement drawn, the episode's perturbations drawn, the arm
        parked at the home pose (± arm_start_noise_rad, uniform per joint) with the gripper
        open, as `DoorEnv.reset` does. Returns the first reported state.

        `scene_seed`: take the door, placement and start pose of episode `scene_seed` instead,
        the perturbations and noise still those of `episode_seed` (repeated trials at one target,
        as the paper's Figure 17 protocol runs them)."""
        c, m, ids = self.config, self.model, self.ids
        if episode_seed is None:
            episode_seed = self._episodes
        episode_seed = int(episode_seed) if isinstance(episode_seed, np.integer) else episode_seed
        check_int("StandInDriver.reset episode_seed", episode_seed, 0, 2**63 - 1)
        self._episodes = int(episode_seed) + 1
        if hasattr(self, "episode"):  # a later episode starts after the last one's reports (a fresh history)
            self._clock_offset += float(self.data.time) + (c.observation_latency_steps + 1) * c.control_dt_s
        k_door, k_pert, k_noise = np.random.SeedSequence([self.seed, int(episode_seed)]).spawn(3)
        if scene_seed is not None:
            check_int("StandInDriver.reset scene_seed", int(scene_seed), 0, 2**63 - 1)
            k_door = np.random.SeedSequence([self.seed, int(scene_seed)]).spawn(3)[0]
        rd, rp = np.random.default_rng(k_door), np.random.default_rng(k_pert)
        self._noise_rng = np.random.default_rng(k_noise)

        u = rd.uniform(size=10)
        params = door.DoorParams(
            hinge_side="right" if u[0] < c.right_hinge_probability else "left",
            handle_height_m=_uniform(u[1], c.handle_height_m), door_width_m=_uniform(u[2], c.door_width_m),
            door_damping=_uniform(u[6], c.door_damping), handle_stiffness=_uniform(u[7], c.handle_stiffness))
        distance, lateral, yaw = (_uniform(u[3], c.platform_distance_m), _uniform(u[4], c.lateral_offset_m),
                                  _uniform(u[5], c.yaw_error_rad))
        mu = _uniform(u[8], c.grasp_friction)
        q_start = Q_HOME + c.arm_start_noise_rad * rd.uniform(-1.0, 1.0, size=6)

        gain = rp.uniform(size=6)
        gain = c.actuator_gain_scale[0] + gain * (c.actuator_gain_scale[1] - c.actuator_gain_scale[0])
        damp = rp.uniform(size=6)
        damp = c.joint_damping_scale[0] + damp * (c.joint_damping_scale[1] - c.joint_damping_scale[0])
        calib = c.calibration_offset_std_rad * rp.standard_normal(6)
        target_error = c.target_error_std_m * rp.standard_normal(3)
        self.episode = EpisodeDraws(int(episode_seed), params, distance, lateral, yaw, mu, q_start, gain, damp,
                                    calib, target_error)

        # The model: the door, the grasp friction (the env writes it per world), the servos and joints.
        door.apply_door_params(m, self.layout, params)
        m.pair_friction[ids.grasp_pairs] = np.array([mu, mu, 0.005, 1e-4, 1e-4])
        m.actuator_gainprm[ids.arm_act, 0] = self._gainprm0 * gain
        m.actuator_biasprm[ids.arm_act, 1:3] = self._biasprm0 * gain[:, None]
        m.dof_damping[ids.arm_dof] = self._damping0 * damp

        d = self.data
        mujoco.mj_resetData(m, d)
        d.qpos[ids.arm_qpos] = q_start
        d.qpos[ids.finger_qpos] = self.finger_travel_m
        d.ctrl[ids.arm_act] = q_start
        d.ctrl[ids.gripper_act] = self.finger_travel_m
        grasp_local_y = float(m.body_pos[self.layout.handle_body_id, 1] + m.site_pos[ids.handle_grasp_site, 1])
        pos, quat = door_root_pose(self.waist_xy, grasp_local_y, distance, lateral, yaw)
        d.mocap_pos[ids.door_mocap] = pos
        d.mocap_quat[ids.door_mocap] = quat
        mujoco.mj_forward(m, d)

        self._stopped = False
        self._diverged = False
        self._steps = 0
        self._success_ever = False
        # (robot geom names, door angle [rad], handle angle [rad]) at the first robot-panel contact; None before one
        self._panel_contact_first = None
        self._probe_collision_ever = False
        self._max_door_vel = 0.0
        self._commands = collections.deque()  # (control step at which it takes effect, command)
        self._sleep_s = 0.0
        # The robot stood still at the start pose before the episode: the reports still in the
        # latency pipe are of the same state, each taken a period earlier (so each is fresh).
        self._history = collections.deque(maxlen=c.observation_latency_steps + 1)
        for k in range(c.observation_latency_steps, -1, -1):
            self._history.append(self._measure(age_s=k * c.control_dt_s))
        self._update_scores()
        return self.read()

    # ------------------------------------------------------------------ RobotDriver
    def read(self) -> RobotState:
        """The robot's report: the measurement taken `observation_latency_steps` periods ago
        (the same object until the next period is run by `send()`, `hold()` or `sleep()`); its
        `time_s` is when it was taken (right after reset with latency L: L periods before the
        start, the robot standing at the start pose)."""
        return self._history[0]

    def send(self, command: RobotCommand) -> None:
        """Queues `command` for the servos (`command_latency_steps` periods of delay), then
        advances the physics by one control period with the servos' current targets."""
        if self._stopped:
            raise StandInStopped("StandInDriver.send after stop(): the robot is stopped until reset()")
        target = np.asarray(command.joint_target_rad, float)
        base = np.asarray(command.base_velocity, float)
        opening = float(command.gripper_opening)
        if target.shape != (6,) or not np.all(np.isfinite(target)):
            raise ValueError(f"RobotCommand.joint_target_rad must be 6 finite angles, got {target.tolist()}")
        if base.shape != (3,) or not np.all(np.isfinite(base)):
            raise ValueError(f"RobotCommand.base_velocity must be 3 finite numbers, got {base.tolist()}")
        if not math.isfinite(opening):
            raise ValueError(f"RobotCommand.gripper_opening must be finite, got {opening}")
        self._commands.append((self._steps + self.config.command_latency_steps, (target, opening, base)))
        self._advance()

    def hold(self) -> None:
        """Keeps the current pose for one period: the servos' targets at the joints' present
        angles, zero base velocity, the gripper's target unchanged. The robot's own hold, so it
        acts at once (no command latency) and drops the commands still queued."""
        m, d, ids = self.model, self.data, self.ids
        self._commands.clear()
        d.ctrl[ids.arm_act] = np.clip(d.qpos[ids.arm_qpos], self._arm_ctrl_lo, self._arm_ctrl_hi)
        if self.config.mobile_base:
            d.ctrl[ids.base_act] = 0.0
        self._advance()

    def stop(self) -> None:
        """A controlled stop: targets at the present angles, base velocity zero, queued commands
        dropped; no time passes. `send()` raises `StandInStopped` until `reset()`."""
        d, ids = self.data, self.ids
        self._commands.clear()
        d.ctrl[ids.arm_act] = np.clip(d.qpos[ids.arm_qpos], self._arm_ctrl_lo, self._arm_ctrl_hi)
        if self.config.mobile_base:
            d.ctrl[ids.base_act] = 0.0
        self._stopped = True

    # ------------------------------------------------------------------ simulated time
    def clock(self) -> float:
        """Simulated time [s], monotonic over the driver's episodes."""
        return self._clock_offset + float(self.data.time)

    def sleep(self, dt: float) -> None:
        """Lets `dt` seconds of simulated time pass with no new command (the servos keep their
        targets; queued commands fall due as usual), in whole control periods: sleeps add up and
        each full period (to 1 µs) is run. A runner sleeping to the end of a period it sent in
        sleeps ~0 s, so this is a no-op in a loop that sends or holds every period."""
        dt = float(dt)
        if not dt > 0.0:  # 0, negative or NaN: nothing to wait for
            return
        self._sleep_s += dt
        period = self.config.control_dt_s
        while self._sleep_s >= period - 1e-6:
            self._sleep_s = max(0.0, self._sleep_s - period)
            self._advance()

    @property
    def stopped(self) -> bool:
        return self._stopped

    # ------------------------------------------------------------------ ground truth
    def status(self) -> dict:
        """Ground truth for scoring (plain Python numbers):

        success: the env's success reached at some control step so far (DoorReach: grasp point
          within success_distance_m of the handle's grasp point with the fingers closed on the
          lever; DoorOpen: door angle >= door_target_rad); success_now: the same for this state.
        distance_m: grasp point to the handle's grasp point (true, world frame).
        fingers_closed: the env's `_fingers_closed_on_handle` for this state.
        door_angle_rad, handle_angle_rad: now. max_door_vel_rad_s: the largest |door angular
          velocity| over every physics step so far.
        panel_contact: a MuJoCo contact between a robot geom and the door panel so far;
          panel_contact_geoms: the robot geoms of the first such contact (names; empty without one),
          panel_contact_door_angle_rad / panel_contact_handle_angle_rad: the door's and the
          handle's angles then (None without one);
          probe_collision: the env's collision test (R_c's probes within 5 cm of the panel's
          box) at some control step so far; collision: either.
        steps, time_s, stopped, diverged (a non-finite physics state was met; the state is then frozen).
        """
        d, ids = self.data, self.ids
        first = self._panel_contact_first
        return {
            "success": bool(self._success_ever),
            "success_now": bool(self.success_now()),
            "distance_m": float(self._distance()),
            "fingers_closed": bool(self._fingers_closed()),
            "door_angle_rad": float(d.qpos[ids.door_qpos]),
            "handle_angle_rad": float(d.qpos[ids.handle_qpos]),
            "max_door_vel_rad_s": float(self._max_door_vel),
            "panel_contact": first is not None,
            "panel_contact_geoms": list(first[0]) if first else [],
            "panel_contact_door_angle_rad": first[1] if first else None,
            "panel_contact_handle_angle_rad": first[2] if first else None,
            "probe_collision": bool(self._probe_collision_ever),
            "collision": bool(first is not None or self._probe_collision_ever),
            "steps": int(self._steps),
            "time_s": self.clock(),
            "stopped": bool(self._stopped),
            "diverged": bool(self._diverged),
            "right_hinged": self.episode.door_params.hinge_side == "right",
        }

    def render(self, width: int = 640, height: int = 480, camera: str | int = -1, depth: bool = False) -> np.ndarray:
        """An RGB image [height, width, 3] uint8 of the scene (MuJoCo's free camera by default), or
        with `depth` the depth image [height, width] float32: metres along the camera's optical
        axis, 0 where nothing was hit (the robot's own cameras: "base_camera", "wrist_camera").

        Raises:
          StandInRenderError: no OpenGL context could be made (a headless machine without
            MUJOCO_GL=egl or osmesa working), or the size exceeds the model's offscreen buffer
            (640x480, xml/scene.xml); the message carries MuJoCo's reason.
        """
        check_int("StandInDriver.render width", width, 1, 640)
        check_int("StandInDriver.render height", height, 1, 480)
        # One renderer per image size, kept: making one (a GL context) costs more than a frame,
        # and the full door opening renders every control period while it aligns.
        renderers = self.__dict__.get("_renderers")
        if renderers is None:
            renderers = self._renderers = {}
            # Closed when the driver goes or at exit, before the interpreter's teardown (a renderer
            # left to its own __del__ then fails noisily).
            weakref.finalize(self, _close_renderers, renderers)
        renderer = renderers.get((width, height))
        if renderer is None:
            try:
                renderer = renderers[(width, height)] = mujoco.Renderer(self.model, height=height, width=width)
            except Exception as err:  # noqa: BLE001 (which error depends on the GL backend)
                raise StandInRenderError(f"cannot render the stand-in's scene: {type(err).__name__}: {err}") from err
        try:
            if depth:
                renderer.enable_depth_rendering()
            else:
                renderer.disable_depth_rendering()
            renderer.update_scene(self.data, camera=camera)
            image = renderer.render().copy()
            if depth:  # MuJoCo writes the far plane's distance where no geom was hit
                image = np.where(image >= 0.999 * self.model.vis.map.zfar * self.model.stat.extent, 0.0, image)
                image = image.astype(np.float32)
            return image
        except Exception as err:  # noqa: BLE001
            renderers.pop((width, height), None).close()
            raise StandInRenderError(f"cannot render the stand-in's scene: {type(err).__name__}: {err}") from err

    def close(self) -> None:
        """Frees the renderers `render` kept (their GL contexts); the driver stays usable."""
        _close_renderers(self.__dict__.get("_renderers", {}))

    # ------------------------------------------------------------------ internals
    def _apply(self, target, opening, base) -> None:
        """A command into the servos as `DoorEnv.step` writes an action into ctrl."""
        d, ids = self.data, self.ids
        true_target = target - self.episode.calibration_offset_rad  # the encoders read q + offset
        d.ctrl[ids.arm_act] = np.clip(true_target, self._arm_ctrl_lo, self._arm_ctrl_hi)
        d.ctrl[ids.gripper_act] = float(np.clip(opening, 0.0, 1.0)) * self.finger_travel_m
        if self.config.mobile_base:  # base frame -> the world-frame servos, at the period's start
            yaw = float(d.qpos[ids.base_qpos[2]])
            d.ctrl[ids.base_act] = planar_to_world(base, yaw)

    def _advance(self) -> None:
        """One control period: the commands due now applied, then n_substeps physics steps with
        the latch torque every step, then the period's measurement."""
        m, d, ids = self.model, self.data, self.ids
        while self._commands and self._commands[0][0] <= self._steps:
            self._apply(*self._commands.popleft()[1])
        if not self._diverged:
            for _ in range(self.config.n_substeps):
                d.qfrc_applied[ids.door_dof] = door.latch_torque(d.qpos[ids.door_qpos], d.qvel[ids.door_dof],
                                                                 d.qpos[ids.handle_qpos], self.latch)
                mujoco.mj_step(m, d)
                if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
                    self._diverged = True
                    break
                self._max_door_vel = max(self._max_door_vel, abs(float(d.qvel[ids.door_dof])))
                if self._panel_contact_first is None:
                    geoms = self._robot_geoms_touching_panel()
                    if geoms:
                        self._panel_contact_first = (geoms, float(d.qpos[ids.door_qpos]), float(d.qpos[ids.handle_qpos]))
            if not self._diverged:
                mujoco.mj_forward(m, d)  # positions, sites and velocities of the state reached
        if self._diverged:  # the last finite report stays the newest; no physics any more
            return
        self._steps += 1
        self._update_scores()
        self._history.append(self._measure())

    def _update_scores(self) -> None:
        if self._diverged:
            return
        self._success_ever |= self.success_now()
        self._probe_collision_ever |= self._probes_touch_panel()

    def _frame0(self):
        d = self.data
        return d.site_xpos[self.ids.frame0_site].copy(), d.site_xmat[self.ids.frame0_site].reshape(3, 3).copy()

    def _measure(self, age_s: float = 0.0) -> RobotState:
        """The robot's report of the present state (with this reading's noise), stamped `age_s` ago."""
        c, d, ids, ep = self.config, self.data, self.ids, self.episode
        rng = self._noise_rng
        n_q, n_qd, n_t = rng.standard_normal(6), rng.standard_normal(6), rng.standard_normal(3)
        n_base, n_door = rng.standard_normal(3), rng.standard_normal(2)
        f0_pos, f0_rot = self._frame0()
        target = f0_rot.T @ (d.site_xpos[ids.handle_grasp_site] - f0_pos)
        target = target + ep.target_error_m + c.target_noise_std_m * n_t
        root_pos = d.mocap_pos[ids.door_mocap]
        q = d.mocap_quat[ids.door_mocap]
        root_yaw = 2.0 * math.atan2(q[3], q[0])
        xy = planar_from_world(f0_pos[:2] - root_pos[:2], root_yaw)
        heading = math.atan2(f0_rot[1, 0], f0_rot[0, 0]) - root_yaw
        heading = math.atan2(math.sin(heading), math.cos(heading))
        base_pose = (float(xy[0] + c.base_pose_noise_std_m * n_base[0]),
                     float(xy[1] + c.base_pose_noise_std_m * n_base[1]),
                     float(heading + c.base_heading_noise_std_rad * n_base[2]))
        fields = {}
        if c.mobile_base:
            bv = planar_from_world(d.qvel[ids.base_dof], float(d.qpos[ids.base_qpos[2]]))
            fields = {
                "base_vel": tuple(float(v) for v in bv),
                "handle_angle_rad": float(d.qpos[ids.handle_qpos] + c.door_angle_noise_std_rad * n_door[0]),
                "door_angle_rad": float(d.qpos[ids.door_qpos] + c.door_angle_noise_std_rad * n_door[1]),
                "handle_vel_rad_s": float(d.qvel[ids.handle_dof]),
                "door_vel_rad_s": float(d.qvel[ids.door_dof]),
            }
        return RobotState(
            time_s=self.clock() - age_s,
            joint_pos_rad=d.qpos[ids.arm_qpos] + ep.calibration_offset_rad + c.joint_pos_noise_std_rad * n_q,
            joint_vel_rad_s=d.qvel[ids.arm_dof] + c.joint_vel_noise_std_rad_s * n_qd,
            gripper_opening=float(d.qpos[ids.finger_qpos[0]] / self.finger_travel_m),
            target_in_frame0_m=target,
            base_pose_in_door=base_pose,
            right_hinged=ep.door_params.hinge_side == "right",
            **fields,
        )

    def _distance(self) -> float:
        d, ids = self.data, self.ids
        return float(np.linalg.norm(d.site_xpos[ids.grasp_site] - d.site_xpos[ids.handle_grasp_site]))

    def _fingers_closed(self) -> bool:
        """`DoorEnv._fingers_closed_on_handle`: gripper commanded shut, fingers stopped by the
        lever, grasp point on the lever's axis."""
        d, ids = self.data, self.ids
        opening = float(d.qpos[ids.finger_qpos[0]])
        commanded_closed = d.ctrl[ids.gripper_act] < 0.5 * self.finger_travel_m
        stopped_by_bar = 0.5 * self.lever_radius_m < opening < self.lever_radius_m + 0.004
        c = d.geom_xpos[ids.lever_geom]
        axis = d.geom_xmat[ids.lever_geom].reshape(3, 3)[:, 2]
        p = d.site_xpos[ids.grasp_site] - c
        t = float(np.clip(p @ axis, -self.lever_half_length_m, self.lever_half_length_m))
        on_axis = np.linalg.norm(p - t * axis) < self.lever_radius_m + 0.006
        return bool(commanded_closed and stopped_by_bar and on_axis)

    def success_now(self) -> bool:
        """The env's success test for this state (what `status()["success_now"]` reports, without
        the rest of the status: cheap enough to ask every control step)."""
        if self.config.task == "DoorReach":
            near = self._distance() < self.config.success_distance_m
            return near if self.config.reach_success == "position" else near and self._fingers_closed()
        return float(self.data.qpos[self.ids.door_qpos]) >= self.config.door_target_rad

    def _probes_touch_panel(self) -> bool:
        """R_c's test (door_rl.envs.rewards.arm_touches_panel) on this state."""
        d, ids = self.data, self.ids
        rot = d.xmat[self._probe_bodies].reshape(-1, 3, 3)
        points = d.xpos[self._probe_bodies] + np.einsum("pij,pj->pi", rot, self._probe_offsets)
        local = (points - d.geom_xpos[ids.panel_geom]) @ d.geom_xmat[ids.panel_geom].reshape(3, 3)
        half = self.model.geom_size[ids.panel_geom]
        return bool(np.any(np.all(np.abs(local) < half + ARM_PROBE_RADIUS_M, axis=-1)))

    def _robot_geoms_touching_panel(self) -> tuple[str, ...]:
        """Names of the robot geoms in contact (penetrating) with the door panel now, sorted."""
        d, panel = self.data, self.ids.panel_geom
        if d.ncon == 0:
            return ()
        con = d.contact
        g1, g2 = np.asarray(con.geom1), np.asarray(con.geom2)
        pen = np.asarray(con.dist) < 0
        other = np.concatenate([g2[(g1 == panel) & pen], g1[(g2 == panel) & pen]])
        touching = other[np.isin(other, self._robot_geoms)]
        return tuple(sorted({self.model.geom(int(g)).name or f"geom{int(g)}" for g in touching}))
