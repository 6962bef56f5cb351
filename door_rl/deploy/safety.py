"""The safety envelope every command of the runner passes: finite checks, e-stop latch, watchdog,
reach and workspace checks, joint position / velocity / acceleration limits on the targets, a
start-up blend, base velocity limits and the overrun count.

`SafetyConfig` holds the limits (checked on construction, a ValueError naming the field and its
range); `SafetyEnvelope` applies them and records every intervention as an `Intervention`
(step, kind, detail). It decides, the runner acts: the checks return a `Verdict` ("proceed",
"skip", "hold" or "stop", with the episode's end reason for a stop), and `limit_command` turns
the policy's decoded targets into the `RobotCommand` that is sent.

Intervention kinds (reason codes):
  non_finite_state, non_finite_action, non_finite_command   a NaN / Inf ⇒ controlled stop
  estop            the robot's e-stop or `SafetyEnvelope.estop()` ⇒ stop, latched until `clear_estop()`
  stale_state      no fresh state this period (None, a timestamp not newer than the last, or older
                   than `watchdog_hold_s`): no command this period
  watchdog_hold    no fresh state for `watchdog_hold_s` ⇒ hold
  watchdog_resume  a fresh state again before `watchdog_stop_s`: the limiter restarts at the measured pose
  watchdog_stop    no fresh state for `watchdog_stop_s` ⇒ stop
  out_of_reach     the task's target is beyond `max_reach_m` of the shoulder, nearer than `min_reach_m`,
                   or outside the workspace box ⇒ hold and stop, without moving
  joint_limit      a target clamped into [q_min + margin, q_max - margin]
  joint_velocity   a target's change per period clamped to joint_vel_limit · period
  joint_braking    a target's change per period reduced so the joint can stop (at the acceleration
                   limit) before its soft limit
  joint_acceleration  the change of that change clamped to joint_accel_limit · period²
  workspace        the commanded pose's grasp point leaves the workspace box: the previous target is kept
  gripper_limit    the gripper opening clamped into [0, 1]
  base_velocity, base_acceleration  a mobile base's velocity clamped
  overrun          a step's compute (observation + policy + safety) took longer than the period
  overrun_stop     `overrun_limit` consecutive overruns ⇒ hold and stop

Why the defaults (a UR5-sized arm at 50 Hz):
  The exported policies ask at most env.joint_step_rad per period: 0.04 rad on the first three
  joints and 0.08 rad on the wrist, i.e. 2 rad/s and 4 rad/s at 0.02 s, and the DoorReach policy
  is nearly bang-bang (its median command on the jib is the full 2 rad/s). A UR5's joints top
  out at about 3.1 rad/s. `joint_vel_limit_rad_s` = (2, 2, 2, 3, 3, 3) passes every command of
  the shoulder and elbow and caps the wrist under the hardware. `joint_accel_limit_rad_s2` = 40
  acts on the *target*, which the joint's servo low-passes; the policy flips its steps often.
  Measured with the runner on tests/test_runner_faults.py's first-order arm (24 DoorReach starts,
  reached = grasp point within 2 cm in 200 steps):
      no rate limits, no blend            19/24 reached, median 22 steps
      these defaults                      22/24, median 30 steps, 8 % of the joint steps clamped
      1.5 rad/s, 10 rad/s² on every joint 18/24, median 62 steps, 42 % clamped
      1.5 rad/s alone                      2/24
      (2, 2, 2, 3, 3, 3) rad/s, 10 rad/s² 11/24, median 87 steps; at 20 rad/s²: 20/24, 36 steps
  so the usual 1.5 rad/s / 10 rad/s² would block what this policy needs. A soft margin of
  0.02 rad keeps targets off the hard stops (and the targets brake at the acceleration limit to
  stop there). The watchdog holds after 0.1 s (5 periods) without a fresh state and stops after
  0.5 s. The start-up blend takes 0.2 s (10 periods): the first command is the measured pose.
  The base limits equal the policies' env.base_speed (0.5, 0.5 m/s, 1 rad/s), with 2 m/s² and
  4 rad/s² (full speed in a quarter of a second). The reach limit is 95 % of the arm's stretch
  from the shoulder (1.045 m for this arm's 1.1 m; the handles lie 0.45-0.9 m away), and the
  workspace box (frame 0, m) keeps the grasp point 8 cm above the floor (frame 0 is 0.38 m up)
  and within 1.2 m of the waist along each axis. Five overruns in a row (0.1 s) stop the robot.

Layer: deploy (numpy only; may import door_rl.validation).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from door_rl.deploy.observation import Kinematics
from door_rl.deploy.robot import RobotCommand, RobotState
from door_rl.validation import check_int, check_range

END_REASONS = ("done", "max_steps", "estop", "watchdog", "non_finite", "out_of_reach", "overrun", "driver_error")


def _check_vector(name: str, value, size: int, lo: float, hi: float) -> tuple:
    try:
        items = tuple(value)
    except TypeError:
        raise ValueError(f"{name} must be {size} numbers in [{lo:g}, {hi:g}], got {value!r}") from None
    if len(items) != size:
        raise ValueError(f"{name} must be {size} numbers in [{lo:g}, {hi:g}], got {len(items)}: {value!r}")
    for i, v in enumerate(items):
        check_range(f"{name}[{i}]", v, lo, hi)
    return tuple(float(v) for v in items)


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    """The envelope's limits (SI units; see the module docstring for why these defaults).

    Attributes:
      joint_margin_rad: soft margin inside the policy's joint limits; targets stay in
        [q_min + margin, q_max - margin].
      joint_vel_limit_rad_s: [6] the largest change of a joint target per second.
      joint_accel_limit_rad_s2: [6] the largest change of that rate per second.
      watchdog_hold_s: no fresh state for this long ⇒ hold.
      watchdog_stop_s: no fresh state for this long ⇒ stop (greater than watchdog_hold_s).
      workspace_min_m, workspace_max_m: [3] the box (frame 0) the commanded grasp point and the
        task's target must lie in.
      max_reach_m: the farthest target from the shoulder (frame 1's origin); None: 95 % of the
        arm's stretch read from policy.json's D-H table.
      min_reach_m: the nearest target to the shoulder.
      blend_s: the start-up blend from the measured pose to the policy's targets (0: none).
      base_vel_limit: [3] (x m/s, y m/s, yaw rad/s) of a mobile base, per component.
      base_accel_limit: [3] (m/s², m/s², rad/s²) of its change.
      overrun_limit: this many consecutive overruns ⇒ hold and stop.
    """

    joint_margin_rad: float = 0.02
    joint_vel_limit_rad_s: tuple = (2.0, 2.0, 2.0, 3.0, 3.0, 3.0)
    joint_accel_limit_rad_s2: tuple = (40.0,) * 6
    watchdog_hold_s: float = 0.1
    watchdog_stop_s: float = 0.5
    workspace_min_m: tuple = (-1.2, -1.2, -0.3)
    workspace_max_m: tuple = (1.2, 1.2, 1.4)
    max_reach_m: float | None = None
    min_reach_m: float = 0.1
    blend_s: float = 0.2
    base_vel_limit: tuple = (0.5, 0.5, 1.0)
    base_accel_limit: tuple = (2.0, 2.0, 4.0)
    overrun_limit: int = 5

    def __post_init__(self):
        check_range("joint_margin_rad", self.joint_margin_rad, 0.0, 0.5)
        set_ = lambda name, v: object.__setattr__(self, name, v)  # noqa: E731 (frozen: normalise to tuples of floats)
        set_("joint_vel_limit_rad_s", _check_vector("joint_vel_limit_rad_s", self.joint_vel_limit_rad_s, 6, 0.01, 10.0))
        set_("joint_accel_limit_rad_s2",
             _check_vector("joint_accel_limit_rad_s2", self.joint_accel_limit_rad_s2, 6, 0.1, 1000.0))
        check_range("watchdog_hold_s", self.watchdog_hold_s, 0.001, 10.0)
        check_range("watchdog_stop_s", self.watchdog_stop_s, self.watchdog_hold_s, 60.0)
        set_("workspace_min_m", _check_vector("workspace_min_m", self.workspace_min_m, 3, -10.0, 10.0))
        set_("workspace_max_m", _check_vector("workspace_max_m", self.workspace_max_m, 3, -10.0, 10.0))
        for i, (lo, hi) in enumerate(zip(self.workspace_min_m, self.workspace_max_m)):
            check_range(f"workspace_max_m[{i}]", hi, lo, 10.0)
        check_range("min_reach_m", self.min_reach_m, 0.0, 10.0)
        if self.max_reach_m is not None:
            check_range("max_reach_m", self.max_reach_m, self.min_reach_m, 10.0)
        check_range("blend_s", self.blend_s, 0.0, 10.0)
        set_("base_vel_limit", _check_vector("base_vel_limit", self.base_vel_limit, 3, 0.0, 5.0))
        set_("base_accel_limit", _check_vector("base_accel_limit", self.base_accel_limit, 3, 0.01, 100.0))
        check_int("overrun_limit", self.overrun_limit, 1, 1000)

    def to_dict(self) -> dict:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in dataclasses.fields(self)}


@dataclasses.dataclass(frozen=True)
class Intervention:
    """One intervention of the envelope: at control step `step`, of `kind` (a reason code), `detail` in words."""

    step: int
    kind: str
    detail: str

    def to_dict(self) -> dict:
        return {"step": self.step, "kind": self.kind, "detail": self.detail}


@dataclasses.dataclass(frozen=True)
class Verdict:
    """What the runner does: "proceed", "skip" (no command this period), "hold" or "stop";
    `reason` is the episode's end reason for a stop (one of END_REASONS)."""

    action: str
    reason: str | None = None


PROCEED, SKIP, HOLD = Verdict("proceed"), Verdict("skip"), Verdict("hold")


def _braking_step(room, A):
    """The largest step d with d + (d - A) + (d - 2A) + ... (positive terms) <= room, per joint.

    With d = m·A + r (0 <= r <= A) the sum is (m + 1)(r + m·A / 2); m is the largest integer with
    m(m + 1)A / 2 <= room, and r takes up the rest. Following it step by step brakes at exactly A.
    """
    m = np.floor((np.sqrt(1.0 + 8.0 * room / A) - 1.0) / 2.0)
    r = np.clip((room - A * m * (m + 1.0) / 2.0) / (m + 1.0), 0.0, A)
    return m * A + r


def _changed(a, b):
    """Where a limit changed a value by more than rounding (what is worth recording)."""
    return np.abs(a - b) > 1e-9


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in np.ravel(v)) + "]"


class SafetyEnvelope:
    """Applies a `SafetyConfig` to one robot (its joint limits, its kinematics) at one control period.

    `reset(q_measured, now)` starts an episode; then, each period: `check_state` (e-stop, finite,
    watchdog), `check_target` (reach and box), `check_action` (finite), `limit_command`, and
    `note_latency`. `estop()` may be called from another thread at any time; the latch holds
    across episodes until `clear_estop()` (a deliberate act, never the runner's).
    """

    def __init__(self, config: SafetyConfig, q_min_rad, q_max_rad, period_s: float,
                 forward_position: Callable[[np.ndarray], np.ndarray] | None = None,
                 shoulder_m=(0.0, 0.0, 0.0), stretch_m: float | None = None, mobile_base: bool = False):
        if not isinstance(config, SafetyConfig):
            raise TypeError(f"config must be a SafetyConfig, got {type(config).__name__}")
        self.config = config
        self.period_s = float(period_s)
        self.q_min = np.asarray(q_min_rad, float) + config.joint_margin_rad
        self.q_max = np.asarray(q_max_rad, float) - config.joint_margin_rad
        if self.q_min.shape != (6,) or self.q_max.shape != (6,) or np.any(self.q_min >= self.q_max):
            raise ValueError(f"joint_margin_rad {config.joint_margin_rad} leaves no room inside the joint limits "
                             f"{_fmt(q_min_rad)} .. {_fmt(q_max_rad)}")
        self.forward_position = forward_position
        self.shoulder = np.asarray(shoulder_m, float)
        if config.max_reach_m is not None:
            self.max_reach = float(config.max_reach_m)
        elif stretch_m is not None:
            self.max_reach = 0.95 * float(stretch_m)
        else:
            self.max_reach = math.inf
        self.mobile_base = bool(mobile_base)
        dt = self.period_s
        self.max_step = np.asarray(config.joint_vel_limit_rad_s) * dt
        self.max_step_change = np.asarray(config.joint_accel_limit_rad_s2) * dt * dt
        self.box_lo, self.box_hi = np.asarray(config.workspace_min_m), np.asarray(config.workspace_max_m)
        self.interventions: list[Intervention] = []
        self._estop_latched = False
        self._estop_detail = ""
        self.reset(None, 0.0)

    @classmethod
    def from_spec(cls, spec: dict, config: SafetyConfig = SafetyConfig(), kinematics=None) -> "SafetyEnvelope":
        """The envelope for the robot and period of an exported policy's policy.json."""
        robot = spec["robot"]
        kin = kinematics if kinematics is not None else Kinematics(robot["dh"])
        # The shoulder: joint 1's axis at the height d_0 (frame 1's origin lies within |a_0| of it);
        # the stretch bounds the grasp point's distance from it (every link laid out in a line).
        shoulder = np.array([0.0, 0.0, float(kin.d[0])])
        stretch = float(abs(kin.a[0]) + np.sum(np.abs(kin.a[1:])) + np.sum(np.abs(kin.d[1:])))
        return cls(config, robot["q_min_rad"], robot["q_max_rad"], float(spec["control"]["period_s"]),
                   forward_position=lambda q: kin.pose(q)[0], shoulder_m=shoulder, stretch_m=stretch,
                   mobile_base=bool(robot.get("mobile_base", False)))

    # --- episode state -------------------------------------------------------------------
    def reset(self, q_measured, now: float) -> None:
        """A new episode: the limiter starts at rest at `q_measured`, the blend at `now`; the e-stop stays latched."""
        self._prev_cmd = None if q_measured is None else np.asarray(q_measured, float).copy()
        self._prev_step = np.zeros(6)
        self._prev_base = np.zeros(3)
        self._blend_start = float(now)
        self._last_state_time = -math.inf
        self._last_fresh_clock = float(now)
        self._holding = False
        self._overruns = 0
        self._started = q_measured is not None
        self.interventions = []  # this episode's

    def restart_from(self, q_measured, now: float) -> None:
        """The limiter and the blend restart at rest at the measured pose (after a hold)."""
        self._prev_cmd = np.asarray(q_measured, float).copy()
        self._prev_step = np.zeros(6)
        self._prev_base = np.zeros(3)
        self._blend_start = float(now)
        self._started = True

    def record(self, step: int, kind: str, detail: str) -> Intervention:
        rec = Intervention(int(step), kind, detail)
        self.interventions.append(rec)
        return rec

    # --- e-stop --------------------------------------------------------------------------
    def estop(self, detail: str = "estop() called") -> None:
        """Latches the e-stop: the runner stops and sends nothing more until `clear_estop()`."""
        if not self._estop_latched:
            self._estop_detail = detail
        self._estop_latched = True

    @property
    def estopped(self) -> bool:
        return self._estop_latched

    def clear_estop(self) -> None:
        """Releases the latch (a person's decision after checking the robot; the runner never calls it)."""
        self._estop_latched = False
        self._estop_detail = ""

    # --- checks --------------------------------------------------------------------------
    def check_estop(self, step: int) -> Verdict:
        if self._estop_latched:
            self.record(step, "estop", self._estop_detail or "e-stop latched")
            return Verdict("stop", "estop")
        return PROCEED

    def check_state(self, state: RobotState | None, step: int, now: float) -> Verdict:
        """E-stop, watchdog and finite check of one read. A "proceed" state is fresh and finite."""
        if state is not None and bool(getattr(state, "estop", False)):
            self.estop("the robot's e-stop is pressed (state.estop)")
        v = self.check_estop(step)
        if v.action == "stop":
            return v
        if state is not None:
            bad = [name for name, a in state.arrays().items() if not np.all(np.isfinite(a))]
            if bad:
                self.record(step, "non_finite_state", f"non-finite values in {bad}")
                return Verdict("stop", "non_finite")
        fresh, why = False, "read() returned no state"
        if state is not None:
            t = float(state.time_s)
            if t <= self._last_state_time:
                why = f"state timestamp {t:.6f} s is not newer than the last ({self._last_state_time:.6f} s)"
            elif now - t > self.config.watchdog_hold_s:
                why = f"state is {now - t:.3f} s old (watchdog_hold_s {self.config.watchdog_hold_s:g})"
            else:
                fresh = True
        if not fresh:
            gap = now - self._last_fresh_clock
            if gap >= self.config.watchdog_stop_s:
                self.record(step, "watchdog_stop", f"no fresh state for {gap:.3f} s "
                                                   f"(watchdog_stop_s {self.config.watchdog_stop_s:g}): {why}")
                return Verdict("stop", "watchdog")
            if gap >= self.config.watchdog_hold_s:
                if not self._holding:
                    self._holding = True
                    self.record(step, "watchdog_hold", f"no fresh state for {gap:.3f} s "
                                                       f"(watchdog_hold_s {self.config.watchdog_hold_s:g}): {why}")
                    return HOLD
                return SKIP
            self.record(step, "stale_state", why)
            return SKIP
        self._last_state_time = float(state.time_s)
        self._last_fresh_clock = float(now)
        if self._holding:
            self._holding = False
            self.record(step, "watchdog_resume", "a fresh state again: restarting from the measured pose")
            self.restart_from(state.joint_pos_rad, now)
        elif not self._started:
            self.restart_from(state.joint_pos_rad, now)
        return PROCEED

    def target_problem(self, target_m) -> str | None:
        """Why the task's target (frame 0) cannot be reached, or None."""
        t = np.asarray(target_m, float)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            return f"target {t.tolist()} is not 3 finite numbers"
        r = float(np.linalg.norm(t - self.shoulder))
        if r > self.max_reach:
            return f"target {_fmt(t)} m is {r:.3f} m from the shoulder, beyond max_reach {self.max_reach:.3f} m"
        if r < self.config.min_reach_m:
            return (f"target {_fmt(t)} m is {r:.3f} m from the shoulder, nearer than min_reach_m "
                    f"{self.config.min_reach_m:g}")
        if np.any(t < self.box_lo) or np.any(t > self.box_hi):
            return f"target {_fmt(t)} m is outside the workspace box {_fmt(self.box_lo)} .. {_fmt(self.box_hi)}"
        return None

    def check_target(self, state: RobotState, step: int) -> Verdict:
        why = self.target_problem(state.target_in_frame0_m)
        if why is not None:
            self.record(step, "out_of_reach", why)
            return Verdict("stop", "out_of_reach")
        return PROCEED

    def check_action(self, action, step: int) -> Verdict:
        a = np.asarray(action, float)
        if not np.all(np.isfinite(a)):
            self.record(step, "non_finite_action", f"the policy's action holds non-finite values: {_fmt(a)}")
            return Verdict("stop", "non_finite")
        return PROCEED

    def note_latency(self, latency_s: float, step: int) -> Verdict:
        """Counts overruns (compute longer than the period); `overrun_limit` in a row ⇒ stop."""
        if latency_s > self.period_s:
            self._overruns += 1
            self.record(step, "overrun", f"compute took {latency_s * 1e3:.2f} ms, the period is "
                                         f"{self.period_s * 1e3:.2f} ms ({self._overruns} in a row)")
            if self._overruns >= self.config.overrun_limit:
                self.record(step, "overrun_stop", f"{self._overruns} consecutive overruns "
                                                  f"(overrun_limit {self.config.overrun_limit})")
                return Verdict("stop", "overrun")
        else:
            self._overruns = 0
        return PROCEED

    # --- the command ---------------------------------------------------------------------
    def blend_alpha(self, now: float) -> float:
        if self.config.blend_s <= 0.0:
            return 1.0
        return float(np.clip((now - self._blend_start) / self.config.blend_s, 0.0, 1.0))

    def _outside(self, p) -> float:
        """How far `p` lies outside the workspace box (0 inside)."""
        return float(np.linalg.norm(np.maximum(self.box_lo - p, 0.0) + np.maximum(p - self.box_hi, 0.0)))

    def limit_joints(self, target_rad, q_measured, step: int, now: float) -> np.ndarray:
        """The joint targets to send: blended, clamped to the soft limits, rate-limited; updates the limiter."""
        target = np.asarray(target_rad, float)
        qm = np.asarray(q_measured, float)
        prev = qm.copy() if self._prev_cmd is None else self._prev_cmd
        alpha = self.blend_alpha(now)
        desired = (1.0 - alpha) * qm + alpha * target
        lo, hi = self.q_min, self.q_max
        clamped = np.clip(desired, lo, hi)
        if np.any(_changed(clamped, desired)):
            j = np.nonzero(_changed(clamped, desired))[0].tolist()
            self.record(step, "joint_limit", f"joints {j} clamped into the soft limits (margin "
                                             f"{self.config.joint_margin_rad:g} rad)")
        d = clamped - prev
        dv = np.clip(d, -self.max_step, self.max_step)
        if np.any(_changed(dv, d)):
            j = np.nonzero(_changed(dv, d))[0].tolist()
            self.record(step, "joint_velocity", f"joints {j}: change {_fmt(d[j])} rad per period clamped to "
                                                f"±{_fmt(self.max_step[j])}")
        # Braking: a step toward a soft limit no larger than lets the joint stop there at the
        # acceleration limit: the largest d whose steps d, d - A, d - 2A, ... (down to 0) sum to
        # at most the room left.
        A = self.max_step_change
        brake_up = _braking_step(np.maximum(hi - prev, 0.0), A)
        brake_down = _braking_step(np.maximum(prev - lo, 0.0), A)
        db = np.clip(dv, -brake_down, brake_up)
        if np.any(_changed(db, dv)):
            j = np.nonzero(_changed(db, dv))[0].tolist()
            self.record(step, "joint_braking", f"joints {j} slowed to stop before their soft limits")
        da = np.clip(db, self._prev_step - A, self._prev_step + A)
        if np.any(_changed(da, db)):
            j = np.nonzero(_changed(da, db))[0].tolist()
            self.record(step, "joint_acceleration", f"joints {j}: change of the step clamped to ±{_fmt(A[j])} rad")
        cmd = np.clip(prev + da, lo, hi)  # the hard part: within the soft limits whatever the rate says
        if self.forward_position is not None:
            p_new = np.asarray(self.forward_position(cmd), float)
            out_new = self._outside(p_new)
            if out_new > 0.0:
                out_prev = self._outside(np.asarray(self.forward_position(prev), float))
                if out_new >= out_prev:
                    self.record(step, "workspace", f"the grasp point would be at {_fmt(p_new)} m, "
                                                   f"{out_new:.3f} m outside the workspace box: target kept")
                    cmd = np.clip(prev, lo, hi)
        self._prev_step = cmd - prev
        self._prev_cmd = cmd.copy()
        return cmd

    def limit_base(self, base_velocity, step: int) -> np.ndarray:
        v = np.asarray(base_velocity, float)
        if not self.mobile_base:
            return np.zeros(3)
        lim = np.asarray(self.config.base_vel_limit)
        vc = np.clip(v, -lim, lim)
        if np.any(_changed(vc, v)):
            self.record(step, "base_velocity", f"base velocity {_fmt(v)} clamped to ±{_fmt(lim)}")
        dmax = np.asarray(self.config.base_accel_limit) * self.period_s
        va = np.clip(vc, self._prev_base - dmax, self._prev_base + dmax)
        if np.any(_changed(va, vc)):
            self.record(step, "base_acceleration", f"base velocity change clamped to ±{_fmt(dmax)} per period")
        self._prev_base = va
        return va

    def limit_command(self, target_rad, gripper_opening: float, base_velocity, q_measured, step: int,
                      now: float, gripper_measured: float | None = None, base_measured=None) -> RobotCommand | None:
        """The `RobotCommand` within the envelope; None (a "non_finite_command" recorded) if any of it is not finite.

        During the start-up blend the gripper and the base are blended from their measured
        opening and velocity too (when given), as the joints are from the measured pose.
        """
        joints = self.limit_joints(target_rad, q_measured, step, now)
        alpha = self.blend_alpha(now)
        g = float(gripper_opening)
        if gripper_measured is not None and alpha < 1.0:
            g = (1.0 - alpha) * float(gripper_measured) + alpha * g
        if base_measured is not None and alpha < 1.0:
            base_velocity = (1.0 - alpha) * np.asarray(base_measured, float) + alpha * np.asarray(base_velocity, float)
        gc = float(np.clip(g, 0.0, 1.0)) if np.isfinite(g) else g
        if gc != g and np.isfinite(g):
            self.record(step, "gripper_limit", f"gripper opening {g:.4g} clamped into [0, 1]")
        base = self.limit_base(base_velocity, step)
        if not (np.all(np.isfinite(joints)) and np.isfinite(gc) and np.all(np.isfinite(base))):
            self.record(step, "non_finite_command", f"command not finite: joints {_fmt(joints)}, gripper {gc}, "
                                                    f"base {_fmt(base)}")
            return None
        return RobotCommand(joint_target_rad=joints, gripper_opening=gc, base_velocity=base)

    @property
    def previous_target(self) -> np.ndarray | None:
        """The last joint targets the envelope let through (the runner's previous target)."""
        return None if self._prev_cmd is None else self._prev_cmd.copy()
