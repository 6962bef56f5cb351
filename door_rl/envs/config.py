"""Configuration of the door environments.

Two kinds of settings:
- `EnvConfig` (a frozen dataclass): structure that shapes the compiled program (physics
  implementation, control rate, episode length, which reward mode). Changing it recompiles.
- `Randomization`, `RewardScales` and `StartCurriculum` (pytrees of arrays): quantities that can
  be changed between calls of a jitted function without recompiling (pass them as arguments; the
  auto-reset wrapper keeps the ranges and the start curriculum in `state.info`, so a curriculum
  can edit them in place).

Layer: envs (the MJX tasks; may import door_rl.robot, door_rl.expert, door_rl.validation (no learner, no training layer, no CPU scene)).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
from flax import struct

from door_rl.robot.door import DOOR_LIMITS, DOOR_RANGES, RIGHT_HINGE_PROBABILITY
from door_rl.robot.scene_model import APPROACH_MAX_DISTANCE_M, PLACEMENT_LIMITS, PLACEMENT_RANGES
from door_rl.validation import check_range

IMPLS = ("jax", "warp")
SUCCESS_RULES = ("strict", "door_angle")
REACH_SUCCESS_RULES = ("grasp", "position")
RESET_REFRESHES = ("iteration", "step")
# MuJoCo Warp's CUDA graph capture of its calls (mujoco.mjx.warp.types.GraphMode), by name.
WARP_GRAPH_MODES = ("auto", "none", "jax", "warp", "warp_staged")
# EnvConfig fields added after runs were saved, per environment, with the value that gives a
# saved run (whose config.json lacks the field) its old meaning: `training.run_dir.load_configs`
# fills them in. (DoorReach and PointReach ignore the success rule, so their runs need none.)
ENV_FIELDS_ADDED_LATER = {
    "DoorOpen": {"success_rule": "door_angle", "reset_refresh": "step", "collision_includes_base": False},
    "DoorReach": {"reset_refresh": "step", "collision_includes_base": False},
    "PointReach": {"reset_refresh": "step"},
}


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static settings of a door environment.

    Attributes:
      impl: MJX implementation, "warp" (MuJoCo Warp; much faster, and compiles quickly on CPU
        too) or "jax" (pure XLA).
      control_dt_s: seconds per environment step; a whole number of 4 ms physics steps.
      episode_length: environment steps per episode before truncation.
      sparse_reward: if True the reward is R_t (success bonus) minus R_c (collision penalty)
        only, the setting goal relabelling is meant for.
      success_distance_m: DoorReach succeeds when the grasp point is this close to the target
        (with the fingers closed on the handle under `reach_success` = "grasp").
      reach_success: DoorReach's success test, which its task term R_t, its termination, the
        evaluation's success rate and the goal interface's `success` and `reward` for a
        relabelled goal all use. "grasp" (the default, the only rule before this field): the
        grasp point within `success_distance_m` of the target AND the fingers closed on the
        lever. "position": within `success_distance_m` alone, the fingers not asked for: the
        paper's learners' task is reaching a target position, and a copy relabelled with a
        point the gripper merely passed through (improved PPO) can then succeed, which under
        "grasp" it almost never does (the fingers close on the lever only). DoorOpen has its own
        test (`success_rule`) and refuses "position"; PointReach has no fingers and always
        tests the distance alone, whatever this says.
      door_target_rad: DoorOpen succeeds when the door is open this far (and, under the "strict"
        rule, the episode was clean: see `success_rule`).
      success_rule: DoorOpen's success test. "strict" (the default of new configs): the door at
        or past `door_target_rad` AND, over the whole episode so far (its start included), no
        robot-panel contact (the collision test `info["collision"]`, see `collision_includes_base`), the door's
        angular speed |qvel| never above `success_max_door_vel_rad_s`, and the grasp point's
        world speed never above `success_max_grasp_speed_m_s` (`info["episode_violations"]`
        keeps the episode's flags). "door_angle": the door angle alone (the first definition;
        a saved run whose config has no `success_rule` is loaded with it, so old runs and kept
        policies keep their meaning). DoorReach ignores the rule and its two limits (its
        success is `reach_success`'s test).
      collision_includes_base: the collision test (`info["collision"]`: the collision term R_c
        and the strict rule's contact) also counts the base's chassis overlapping the panel (an
        exact box-box test), not only the arm's probe points. A pull door swings towards the
        platform: a policy that does not give way is hit by its own door, which the arm's probes
        never see. Off: the arm's probes alone (the paper's R_c; saved runs whose config has no
        such field load with it off).
      collision_palm_box: the collision test also checks the gripper's palm box (3 × 6 × 1.5 cm
        half sizes) against the panel's box exactly. The palm probe, a 5 cm sphere at the box's
        centre, misses the box's ends (6 cm from the centre): a hand held on the lever from the
        side can rest a palm edge on the panel unseen (a from-scratch DoorOpen policy did, in
        52 % of its stand-in episodes; docs/results.md). Off by default until the kept policies
        are retrained with it; the robot sweep files turn it on.
      success_max_door_vel_rad_s: the strict rule's limit on the door's angular speed [rad/s];
        also the limit of the `door_overspeed` reward term.
      success_max_grasp_speed_m_s: the strict rule's limit on the grasp point's speed [m/s]; also
        the limit of the `grasp_overspeed` reward term.
      joint_step_rad: the largest change of each arm joint's target per step (action ±1).
      base_speed: DoorOpen's base velocity at action ±1: x, y [m/s] (base frame), yaw [rad/s].
      base_accel_limit: the platform's acceleration limits x, y [m/s²], yaw [rad/s²] that
        `RewardScales.base_overaccel` measures the commanded velocity's change against; the
        default is the runner's (`door_rl.deploy.safety.SafetyConfig.base_accel_limit`).
      base_accel_clamp: clamp each base velocity command's change per control step to
        `base_accel_limit` · dt, against the previous clamped command, before the servos act on
        it: the runner's envelope does exactly this (`SafetyConfig.base_accel_limit`), so with it
        on a policy is trained on the base it will drive. Off: the base follows the policy's
        command at once (saved runs whose config has no such field load with it off). The
        `base_overaccel` term and `reward/base_overaccel` then count the commands the clamp
        changed.
      terminate_on_success: end the episode when the task succeeds.
      contacts_per_world: contact slots reserved per world for impl="warp".
      max_worlds: the largest batch the env will be vmapped over with impl="warp": MuJoCo
        Warp's contact buffer is shared by the whole batch and sized contacts_per_world x
        max_worlds (contacts beyond it are dropped with a printed warning).
      njmax: constraint rows per world for impl="warp".
      warp_graph_mode: how MuJoCo Warp's calls are captured as CUDA graphs on a GPU (impl="warp";
        the CPU has none and ignores it). "auto": MJX's default ("warp" on a GPU: Warp captures
        each call and replays the graph when the buffers' addresses match, recapturing when
        they do not). "jax": XLA would capture the Warp kernels inside its own command buffers
        with the rest of the step; on a GPU the door tasks refuse it (MuJoCo Warp's solver loop
        is a conditional graph node XLA cannot nest; docs/benchmarks.md). "warp_staged": Warp's graph on fixed staging buffers (always a
        replay, plus copies in and out). "none": every kernel launched one by one. The physics
        is the same in every mode; only the launch cost differs (docs/benchmarks.md).
      warp_fused_substeps: impl="warp": a control period's `n_substeps` physics steps and the
        latch torque before each run as one MuJoCo Warp call (`door_rl/envs/warp_substeps.py`)
        instead of one call per substep with the latch computed in JAX between them. Same
        physics, different speed: True (one call) measured the faster on a CPU, False (the
        loop) on a GPU (docs/benchmarks.md). "auto" (the default) picks by JAX's backend.
      expert_start_probability: DoorOpen only: the share of *training* episodes (those the
        auto-reset wrapper starts) that begin part-way along the scripted expert's plan, with the
        gripper at the handle, the handle turned or the door partly open (a start-state
        curriculum, docs/rewards.md). 0 (the default) compiles none of it. It is the initial
        value of `StartCurriculum.probability`, which the wrapper keeps in `state.info` (change it
        there without recompiling). `reset` (evaluation) always starts normally.
      expert_start_time_s: [lo, hi]: such a start is the expert's plan at a time drawn uniformly
        from this range [s] of `expert.ExpertConfig()`'s default schedule (reach 0-2, approach
        2-3.2, close 3.2-3.8, turn 3.8-5, swing 5-9 s; 7.6 s is the door at 52 deg).
      stages_done_when_door_open: DoorOpen's progress potential counts the grasp and turn stages
        as done once the panel is off the latch (opened past the latch's 3 deg catch zone), so
        losing the grasp while the door swings costs nothing (docs/rewards.md). False keeps the
        potential of the runs kept before this field existed.
      observe_as_right_hinged: show the policy every door as a right-hinged one: for a
        left-hinged door the observation and the action are those of its mirror-image twin
        (`door_rl.envs.symmetry`), so one behaviour serves both sides. Rewards, metrics and
        `info` stay in the world's own frame. False: the raw observation, with hinge_sign
        telling the sides apart.
      reset_refresh: when the training auto-reset (`wrappers.EpisodeAutoReset`, every task)
        computes the fresh randomized start a finished world continues from. "iteration" (the
        default of new configs): each world keeps its next start precomputed in the state, and
        the learner redraws it (a new door, a new key) once per training iteration, before the
        rollout. "step": a fresh start is computed for every world at every step and selected
        where a world finished (vmap computes both branches), the behaviour before this option;
        a saved run whose config has no `reset_refresh` is loaded with it, so old runs resume
        exactly. Why: the reset costs a door draw and an `mjx.forward`, and with
        `expert_start_probability` > 0 an expert start placed by IK; per step it took a third
        of DoorOpen's training throughput with the start curriculum. The consequence of
        "iteration": a world that finishes twice within one unroll starts both episodes from
        the same precomputed state (same door, same placement, same expert start), and edits
        of the randomization or start curriculum in `state.info` reach the starts at the next
        refresh. Evaluation (`env.reset`) is the same under both.
      obs_latency_steps, obs_target_noise_std_m, obs_target_error_std_m,
      obs_joint_pos_noise_std_rad, obs_joint_vel_noise_std_rad_s: domain randomisation of what
        the robot reads, as the stand-in robot perturbs it (`door_rl.sim.standin.StandInConfig`,
        same names and meanings): the policy sees the observation of `obs_latency_steps` control
        steps ago (0-3; the episode's first reports repeat the start's); the target it is shown
        is off by an error drawn once per episode (std per axis [0, 0.05] m) plus noise per
        reading (std per axis [0, 0.05] m); joint angles and velocities carry noise per reading
        (std [0, 0.1] rad, [0, 1] rad/s). Rewards, success and metrics use the true state. All 0
        (the default) is the exact observation, computed as before. Goal relabelling needs them
        at 0 (a relabelled observation is rebuilt from the true goal).
      obs_latency_random: draw each episode's observation latency uniformly from 0 ..
        `obs_latency_steps` instead of always that many, so that one policy is trained for a
        prompt report and a late one (a robot whose latency is not known to the step).
      act_latency_steps: the servos act on the command sent this many control steps earlier
        (0-3; until the first arrives they hold the start: joint targets kept, gripper as it
        was). The action's reward terms are on what the policy sent.
      act_latency_random: draw each episode's action latency uniformly from 0 ..
        `act_latency_steps` (as `obs_latency_random` does for the observation), so that one
        policy is trained for servos that act at once and for servos a step or more behind.
    """

    impl: str = "warp"
    control_dt_s: float = 0.02
    episode_length: int = 200
    sparse_reward: bool = False
    success_distance_m: float = 0.02
    reach_success: str = "grasp"
    door_target_rad: float = math.radians(60.0)
    success_rule: str = "strict"
    collision_includes_base: bool = True
    collision_palm_box: bool = False
    success_max_door_vel_rad_s: float = 1.0
    success_max_grasp_speed_m_s: float = 1.0
    joint_step_rad: tuple[float, ...] = (0.04, 0.04, 0.04, 0.08, 0.08, 0.08)
    base_speed: tuple[float, float, float] = (0.5, 0.5, 1.0)
    base_accel_limit: tuple[float, float, float] = (2.0, 2.0, 4.0)
    base_accel_clamp: bool = False
    terminate_on_success: bool = True
    contacts_per_world: int = 24
    max_worlds: int = 1024
    njmax: int = 96
    warp_graph_mode: str = "auto"
    warp_fused_substeps: bool | str = "auto"
    expert_start_probability: float = 0.0
    expert_start_time_s: tuple[float, float] = (3.0, 7.6)
    stages_done_when_door_open: bool = False
    observe_as_right_hinged: bool = False
    reset_refresh: str = "iteration"
    obs_latency_steps: int = 0
    obs_latency_random: bool = False
    act_latency_steps: int = 0
    act_latency_random: bool = False
    obs_target_noise_std_m: float = 0.0
    obs_target_error_std_m: float = 0.0
    obs_joint_pos_noise_std_rad: float = 0.0
    obs_joint_vel_noise_std_rad_s: float = 0.0

    def __post_init__(self):
        if self.impl not in IMPLS:
            raise ValueError(f"EnvConfig.impl must be one of {IMPLS}, got {self.impl!r}")
        check_range("EnvConfig.control_dt_s", self.control_dt_s, 0.004, 0.2)
        if abs(self.control_dt_s / 0.004 - round(self.control_dt_s / 0.004)) > 1e-6:
            raise ValueError(
                f"EnvConfig.control_dt_s must be a whole number of 0.004 s physics steps, got {self.control_dt_s:g}"
            )
        if not (isinstance(self.episode_length, int) and 1 <= self.episode_length <= 100_000):
            raise ValueError(f"EnvConfig.episode_length must be an integer in [1, 100000], got {self.episode_length!r}")
        check_range("EnvConfig.success_distance_m", self.success_distance_m, 1e-4, 0.2)
        check_range("EnvConfig.door_target_rad", self.door_target_rad, 0.05, math.radians(95.0))
        if self.success_rule not in SUCCESS_RULES:
            raise ValueError(f"EnvConfig.success_rule must be one of {SUCCESS_RULES}, got {self.success_rule!r}")
        if self.reach_success not in REACH_SUCCESS_RULES:
            raise ValueError(f"EnvConfig.reach_success must be one of {REACH_SUCCESS_RULES}, "
                             f"got {self.reach_success!r}")
        if self.warp_graph_mode not in WARP_GRAPH_MODES:
            raise ValueError(f"EnvConfig.warp_graph_mode must be one of {WARP_GRAPH_MODES}, got {self.warp_graph_mode!r}")
        if not (isinstance(self.warp_fused_substeps, bool) or self.warp_fused_substeps == "auto"):
            raise ValueError(f"EnvConfig.warp_fused_substeps must be true, false or \"auto\", "
                             f"got {self.warp_fused_substeps!r}")
        if self.reset_refresh not in RESET_REFRESHES:
            raise ValueError(f"EnvConfig.reset_refresh must be one of {RESET_REFRESHES}, got {self.reset_refresh!r}")
        check_range("EnvConfig.success_max_door_vel_rad_s", self.success_max_door_vel_rad_s, 1e-3, 100.0)
        check_range("EnvConfig.success_max_grasp_speed_m_s", self.success_max_grasp_speed_m_s, 1e-3, 100.0)
        if len(self.joint_step_rad) != 6:
            raise ValueError(f"EnvConfig.joint_step_rad must have 6 values, got {len(self.joint_step_rad)}")
        for i, v in enumerate(self.joint_step_rad):
            check_range(f"EnvConfig.joint_step_rad[{i}]", v, 1e-4, 0.5)
        for field in ("contacts_per_world", "max_worlds", "njmax"):
            value = getattr(self, field)
            if not (isinstance(value, int) and 1 <= value <= 10_000_000):
                raise ValueError(f"EnvConfig.{field} must be a positive integer, got {value!r}")
        if len(self.base_speed) != 3:
            raise ValueError(f"EnvConfig.base_speed must have 3 values, got {len(self.base_speed)}")
        for i, v in enumerate(self.base_speed):
            check_range(f"EnvConfig.base_speed[{i}]", v, 0.0, 2.0)
        if len(self.base_accel_limit) != 3:
            raise ValueError(f"EnvConfig.base_accel_limit must have 3 values, got {len(self.base_accel_limit)}")
        for i, v in enumerate(self.base_accel_limit):
            check_range(f"EnvConfig.base_accel_limit[{i}]", v, 0.01, 100.0)
        check_range("EnvConfig.expert_start_probability", self.expert_start_probability, 0.0, 1.0)
        for field in ("obs_latency_steps", "act_latency_steps"):
            value = getattr(self, field)
            if not (isinstance(value, int) and 0 <= value <= 3):
                raise ValueError(f"EnvConfig.{field} must be an integer in [0, 3], got {value!r}")
        check_range("EnvConfig.obs_target_noise_std_m", self.obs_target_noise_std_m, 0.0, 0.05)
        check_range("EnvConfig.obs_target_error_std_m", self.obs_target_error_std_m, 0.0, 0.05)
        check_range("EnvConfig.obs_joint_pos_noise_std_rad", self.obs_joint_pos_noise_std_rad, 0.0, 0.1)
        check_range("EnvConfig.obs_joint_vel_noise_std_rad_s", self.obs_joint_vel_noise_std_rad_s, 0.0, 1.0)
        check_start_times("EnvConfig.expert_start_time_s", self.expert_start_time_s)
        for name in ("obs_latency_random", "act_latency_random"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"EnvConfig.{name} must be true or false, got {getattr(self, name)!r}")
        for name in ("stages_done_when_door_open", "observe_as_right_hinged", "collision_includes_base",
                     "collision_palm_box", "base_accel_clamp"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"EnvConfig.{name} must be true or false, got {getattr(self, name)!r}")

    @property
    def naconmax(self) -> int:
        return self.contacts_per_world * self.max_worlds

    @property
    def n_substeps(self) -> int:
        return int(round(self.control_dt_s / 0.004))


def _range(ranges: dict, name: str):
    return struct.field(default_factory=lambda: jnp.asarray(ranges[name]))


@struct.dataclass
class Randomization:
    """Per-episode ranges (uniform draws, [lo, hi]); a pytree, changeable without recompiling.

    Lengths in m, angles in rad, damping in N·m·s/rad, stiffness in N·m/rad. The door's and the
    placement's defaults are the family's (door_rl.robot.door.DOOR_RANGES,
    door_rl.robot.scene_model.PLACEMENT_RANGES); `right_hinge_probability` is the chance of a
    right-hinged door (`door_params["right_hinged"]` = 1).
    """

    right_hinge_probability: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(RIGHT_HINGE_PROBABILITY))
    handle_height_m: jnp.ndarray = _range(DOOR_RANGES, "handle_height_m")
    door_width_m: jnp.ndarray = _range(DOOR_RANGES, "door_width_m")
    platform_distance_m: jnp.ndarray = _range(PLACEMENT_RANGES, "platform_distance_m")
    lateral_offset_m: jnp.ndarray = _range(PLACEMENT_RANGES, "lateral_offset_m")
    yaw_error_rad: jnp.ndarray = _range(PLACEMENT_RANGES, "yaw_error_rad")
    door_damping: jnp.ndarray = _range(DOOR_RANGES, "door_damping")
    handle_stiffness: jnp.ndarray = _range(DOOR_RANGES, "handle_stiffness")
    grasp_friction: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray([1.0, 1.8]))
    # Half-width [rad] of the uniform noise on each arm joint's start angle about the home pose.
    arm_start_noise_rad: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.05))


# Limits each range must stay inside (what the models and the placement geometry support): the
# door's and the placement's are what `DoorParams` and `Placement` accept.
RANDOMIZATION_LIMITS = {
    **DOOR_LIMITS,
    **PLACEMENT_LIMITS,
    # Farther than a parked placement for the batched mission's approach (door_rl.mission.batched):
    # the platform drives in to the working area before anything is trained on.
    "platform_distance_m": (PLACEMENT_LIMITS["platform_distance_m"][0], APPROACH_MAX_DISTANCE_M),
    "grasp_friction": (0.1, 3.0),
}


def check_randomization(r: Randomization) -> None:
    """Raises ValueError naming the field if a range is malformed or outside what is supported."""
    import numpy as np

    p = float(np.asarray(r.right_hinge_probability))
    check_range("Randomization.right_hinge_probability", p, 0.0, 1.0)
    check_range("Randomization.arm_start_noise_rad", float(np.asarray(r.arm_start_noise_rad)), 0.0, 0.3)
    for name, (lo_lim, hi_lim) in RANDOMIZATION_LIMITS.items():
        value = np.asarray(getattr(r, name), dtype=np.float64)
        if value.shape != (2,):
            raise ValueError(f"Randomization.{name} must be a [lo, hi] pair, got shape {value.shape}")
        lo, hi = value
        if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
            raise ValueError(f"Randomization.{name} must satisfy lo <= hi (finite), got [{lo:g}, {hi:g}]")
        # The ranges are float32 (a limit such as -0.4 itself rounds outside the float64 limit).
        if np.float32(lo) < np.float32(lo_lim) or np.float32(hi) > np.float32(hi_lim):
            raise ValueError(
                f"Randomization.{name} must lie within [{lo_lim:g}, {hi_lim:g}], got [{lo:g}, {hi:g}]"
            )


@struct.dataclass
class RewardScales:
    """Weights of the named reward terms (a pytree, changeable without recompiling).

    reward = distance·R_d + action·R_a + motion·R_m + task·R_t - collision·R_c
             - door_overspeed·R_dv - grasp_overspeed·R_gv - action_rate·R_ar
             - base_overaccel·R_ba - ungrasped_turn·R_ut - off_axis_turn·R_oa; see docs/rewards.md.
    The last six are DoorOpen's (DoorReach has no such terms) and weigh 0 by default, so a
    config that does not set them rewards as before; docs/rewards.md gives the weights for a
    new DoorOpen run. Sparse mode uses only the task and collision terms.
    """

    distance: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(-1.0))  # ω of eq. (7) [1/m]
    action: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.1))
    motion: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.05))
    task: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(10.0))
    collision: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(1.0))
    # max(0, |door angular velocity| - EnvConfig.success_max_door_vel_rad_s) [rad/s], a penalty
    door_overspeed: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.0))
    # max(0, grasp-point speed - EnvConfig.success_max_grasp_speed_m_s) [m/s], a penalty
    grasp_overspeed: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.0))
    # ||a_t - a_{t-1}||² of the clipped actions (a_{-1} = 0), a penalty
    action_rate: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.0))
    # Σ max(0, |commanded base acceleration| - EnvConfig.base_accel_limit) [m/s², rad/s²], a penalty
    base_overaccel: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.0))
    # handle turned (0-1 of the unlatch angle) without the fingers closed on it, on the latch, a penalty
    ungrasped_turn: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.0))
    # the grasp point's drift (0-1) from the lever's radius to the grasp test's bound while the
    # handle turns (0-1 of the unlatch angle) on the latch, a penalty
    off_axis_turn: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.0))


# The expert's default schedule lasts 9.6 s (door_rl.expert.ExpertConfig); a start time is a point of it.
EXPERT_PLAN_DURATION_S = 9.6


def check_start_times(name: str, times) -> None:
    """Raises ValueError naming `name` unless `times` is a [lo, hi] pair inside the expert's plan."""
    import numpy as np

    value = np.asarray(times, dtype=np.float64)
    if value.shape != (2,):
        raise ValueError(f"{name} must be a [lo, hi] pair of seconds, got shape {value.shape}")
    lo, hi = value
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo <= hi <= EXPERT_PLAN_DURATION_S):
        raise ValueError(f"{name} must satisfy 0 <= lo <= hi <= {EXPERT_PLAN_DURATION_S:g} s "
                         f"(the expert's plan), got [{lo:g}, {hi:g}]")


@struct.dataclass
class StartCurriculum:
    """Where DoorOpen's training episodes start (a pytree, changeable without recompiling).

    With `probability` an episode starts on the scripted expert's plan at a time drawn uniformly
    from `plan_time_s` [s] (see `EnvConfig.expert_start_time_s`), otherwise from the normal
    reset. The auto-reset wrapper keeps it in `state.info["start_curriculum"]` (one copy per
    world), so a schedule can lower the probability between jitted calls.
    """

    probability: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.0))
    plan_time_s: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray([3.0, 7.6]))
