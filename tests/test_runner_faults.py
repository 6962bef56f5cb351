"""The robot runner under injected faults: a fake numpy arm (first-order joints on a simulated
clock) whose driver stops answering, repeats old timestamps, reports NaN, raises, presses its
e-stop or is given an unreachable target, and policies that drive a joint into its limit or
overrun their period. Each fault is a parametrized set of cases (seeds, timings), and every case
must end in the expected safe state: the right end reason, hold / stop called, nothing sent after
the fault, every sent target inside the envelope. Also: the defaults let the trained reach policy
reach, the log is valid JSON lines, the start-up blend starts at the measured pose, and the
configuration is checked."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from door_rl.deploy import PolicyFileError, load_policy
from door_rl.deploy.observation import Kinematics
from door_rl.deploy.robot import RobotCommand, RobotDriver, RobotState
from door_rl.deploy.runner import Runner
from door_rl.deploy.safety import SafetyConfig, SafetyEnvelope

ROOT = Path(__file__).resolve().parent.parent
Q_HOME = np.array([0.0, -0.35, -1.1, 0.0, -0.4, math.pi / 2])
PERIOD = 0.02
# DoorReach starts drawn from the CPU scene (door_rl.sim EpisodeRanges, seed 0): the handle's
# grasp point in frame 0, the waist's pose in the door frame, the hinge side.
CASES = [((0.368, -0.111, 0.528), (0.416, 0.537, -3.236), False),
         ((0.625, 0.095, 0.663), (0.692, 0.696, -3.272), False),
         ((0.555, -0.073, 0.765), (0.617, -0.743, -3.118), True),
         ((0.606, 0.065, 0.470), (0.668, -0.638, -3.176), True),
         ((0.394, 0.069, 0.576), (0.454, 0.749, -3.149), False),
         ((0.701, 0.100, 0.614), (0.756, -0.552, -3.099), True)]
SEEDS = range(5)


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    from door_rl.training import export  # jax: only to make the files

    return export.export_policy(ROOT / "trained" / "door_reach_ppo", tmp_path_factory.mktemp("reach"), onnx=False)


@pytest.fixture(scope="module")
def policy(policy_dir):
    return load_policy(policy_dir)


class SimClock:
    def __init__(self, t: float = 1000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


class FakeArm:
    """A numpy arm: each joint moves toward its commanded target with time constant `tau`; the
    velocity is the difference over the step. `sleep` advances it on its own clock.

    Faults: `read_fault(k, state) -> state | None` rewrites the k-th read; `raise_on` maps a
    method name to the call index (0-based) at which it raises. Every call is logged in `calls`
    as (method, read count so far)."""

    def __init__(self, target=CASES[0][0], base_pose=CASES[0][1], right_hinged=CASES[0][2], q0=Q_HOME,
                 tau: float = 0.05, read_fault=None, raise_on=None, clock: SimClock | None = None):
        self.clock = clock or SimClock()
        self.q = np.array(q0, float)
        self.q0 = self.q.copy()
        self.qd = np.zeros(6)
        self.q_cmd = self.q.copy()
        self.gripper = 1.0
        self.target = np.array(target, float)
        self.base_pose, self.right_hinged = tuple(base_pose), bool(right_hinged)
        self.tau = tau
        self.read_fault, self.raise_on = read_fault, dict(raise_on or {})
        self.calls: list[tuple[str, int]] = []
        self.sent: list[RobotCommand] = []
        self.reads = 0
        self.read_log: list = []  # what each read returned
        self.stopped = False
        self.sent_after_stop = 0

    def _maybe_raise(self, name: str):
        count = sum(1 for c in self.calls if c[0] == name)
        self.calls.append((name, self.reads))
        if self.raise_on.get(name) == count:
            raise ConnectionError(f"fake {name} failure")

    def sleep(self, dt: float):
        if dt <= 0:
            return
        q_new = self.q_cmd + (self.q - self.q_cmd) * math.exp(-dt / self.tau)
        self.qd = (q_new - self.q) / dt
        self.q = q_new
        if isinstance(self.clock, SimClock):
            self.clock.t += dt

    def state(self, **changes) -> RobotState:
        s = RobotState(time_s=self.clock(), joint_pos_rad=self.q.copy(), joint_vel_rad_s=self.qd.copy(),
                       gripper_opening=self.gripper, target_in_frame0_m=self.target.copy(),
                       base_pose_in_door=self.base_pose, right_hinged=self.right_hinged)
        return dataclasses.replace(s, **changes) if changes else s

    def read(self):
        self._maybe_raise("read")
        k = self.reads
        self.reads += 1
        s = self.state()
        s = self.read_fault(k, s) if self.read_fault is not None else s
        self.read_log.append(s)
        return s

    def send(self, command: RobotCommand):
        self._maybe_raise("send")
        if self.stopped:
            self.sent_after_stop += 1
        self.sent.append(command)
        self.q_cmd = np.array(command.joint_target_rad, float)
        self.gripper = float(command.gripper_opening)

    def hold(self):
        self._maybe_raise("hold")
        self.q_cmd = self.q.copy()

    def stop(self):
        self._maybe_raise("stop")
        self.stopped = True
        self.q_cmd = self.q.copy()

    def count(self, name: str) -> int:
        return sum(1 for c in self.calls if c[0] == name)

    def last_send_read(self) -> int:
        """How many reads had happened at the last send (-1: none sent)."""
        reads = [r for c, r in self.calls if c == "send"]
        return reads[-1] if reads else -1


def make_runner(policy, arm: FakeArm, safety=SafetyConfig(), **kw) -> Runner:
    return Runner(policy, arm, safety=safety, clock=arm.clock, sleep=arm.sleep, **kw)


def case_arm(seed: int, **kw) -> FakeArm:
    rng = np.random.default_rng(seed)
    target, base, rh = CASES[seed % len(CASES)]
    q0 = Q_HOME + rng.uniform(-0.05, 0.05, 6)
    return FakeArm(target, base, rh, q0=q0, tau=float(rng.uniform(0.03, 0.08)), **kw)


def assert_in_envelope(policy, arm: FakeArm, cfg: SafetyConfig = SafetyConfig(), q_start=None):
    robot = policy.spec["robot"]
    lo = np.asarray(robot["q_min_rad"]) + cfg.joint_margin_rad
    hi = np.asarray(robot["q_max_rad"]) - cfg.joint_margin_rad
    vmax = np.asarray(cfg.joint_vel_limit_rad_s) * policy.control_period_s
    targets = np.array([c.joint_target_rad for c in arm.sent])
    assert np.all(np.isfinite(targets))
    assert np.all(targets >= lo - 1e-12) and np.all(targets <= hi + 1e-12)
    prev = np.vstack([arm.q0 if q_start is None else q_start, targets[:-1]])
    assert np.all(np.abs(targets - prev) <= vmax + 1e-9)
    return targets


# --- the policy's normal motion passes --------------------------------------------------------
FREE = SafetyConfig(joint_vel_limit_rad_s=(10.0,) * 6, joint_accel_limit_rad_s2=(1000.0,) * 6, blend_s=0.0)


@pytest.mark.parametrize("seed", range(len(CASES)))
def test_the_default_envelope_lets_the_reach_policy_reach(policy, seed):
    """As fast as without rate limits, give or take the blend; in the fake arm's first-order joints
    the policy misses start 3 by 2 mm either way."""
    kin = Kinematics(policy.spec["robot"]["dh"])
    until = lambda s: np.linalg.norm(kin.pose(s.joint_pos_rad)[0] - s.target_in_frame0_m) < 0.02  # noqa: E731
    free = make_runner(policy, case_arm(seed), safety=FREE).run_episode(max_steps=200, until=until)
    arm = case_arm(seed)
    result = make_runner(policy, arm).run_episode(max_steps=200, until=until)
    assert result.end_reason == free.end_reason == ("max_steps" if seed == 3 else "done")
    if seed != 3:
        assert result.steps <= free.steps + 12
        assert arm.count("stop") == 0 and arm.count("hold") == 1
    assert_in_envelope(policy, arm)
    # the acceleration limit holds on every step of normal motion
    targets = np.array([c.joint_target_rad for c in arm.sent])
    steps = np.diff(targets, axis=0)
    amax = np.asarray(SafetyConfig().joint_accel_limit_rad_s2) * PERIOD ** 2
    assert np.all(np.abs(np.diff(steps, axis=0)) <= amax + 1e-9)


# --- watchdog ----------------------------------------------------------------------------------
SILENT = [(seed, k0) for seed in SEEDS for k0 in (0, 3, 17)]


@pytest.mark.parametrize("seed,k0", SILENT)
def test_a_driver_that_stops_answering_is_held_then_stopped(policy, seed, k0):
    arm = case_arm(seed, read_fault=lambda k, s: None if k >= k0 else s)
    result = make_runner(policy, arm).run_episode(max_steps=400)
    cfg = SafetyConfig()
    assert result.end_reason == "watchdog"
    kinds = result.kinds()
    assert kinds.index("watchdog_hold") < kinds.index("watchdog_stop")
    assert arm.count("hold") == 1 and arm.count("stop") == 1
    assert arm.last_send_read() <= k0  # nothing sent on a missing state
    assert len(arm.sent) == k0
    # hold after ~watchdog_hold_s, stop after ~watchdog_stop_s of silence
    hold_step = next(i.step for i in result.interventions if i.kind == "watchdog_hold")
    stop_step = next(i.step for i in result.interventions if i.kind == "watchdog_stop")
    last_fresh = max(k0 - 1, 0)  # the episode's start counts as the first fresh moment
    assert abs((hold_step - last_fresh) * PERIOD - cfg.watchdog_hold_s) <= PERIOD + 1e-9
    assert abs((stop_step - last_fresh) * PERIOD - cfg.watchdog_stop_s) <= PERIOD + 1e-9
    assert arm.sent_after_stop == 0


def _frozen_after(k0):
    seen = {}

    def fault(k, s):
        if k < k0:
            return s
        seen.setdefault("s", s)
        return seen["s"]  # the same measurement, the same timestamp, again and again
    return fault


def _lagging_after(k0, lag=0.3):
    return lambda k, s: s if k < k0 else dataclasses.replace(s, time_s=s.time_s - lag)  # newer, but old


@pytest.mark.parametrize("kind", ["frozen", "lagging", "backwards"])
@pytest.mark.parametrize("seed,k0", [(seed, k0) for seed in SEEDS for k0 in (2, 11)])
def test_stale_timestamps_are_held_then_stopped(policy, kind, seed, k0):
    fault = {"frozen": _frozen_after(k0), "lagging": _lagging_after(k0),
             "backwards": lambda k, s: s if k < k0 else dataclasses.replace(s, time_s=s.time_s - 0.05 * (k - k0 + 1))
             }[kind]
    arm = case_arm(seed, read_fault=fault)
    result = make_runner(policy, arm).run_episode(max_steps=400)
    assert result.end_reason == "watchdog"
    kinds = result.kinds()
    assert "watchdog_hold" in kinds and kinds.index("watchdog_hold") < kinds.index("watchdog_stop")
    assert arm.count("hold") == 1 and arm.count("stop") == 1
    # the frozen state's first copy (read k0) is still fresh; nothing after it is sent
    assert len(arm.sent) == (k0 + 1 if kind == "frozen" else k0)
    assert arm.sent_after_stop == 0


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("gap", [2, 4, 10])
def test_a_short_silence_is_ridden_out_and_a_longer_one_held_then_resumed(policy, seed, gap):
    k0 = 5 + seed
    arm = case_arm(seed, read_fault=lambda k, s: None if k0 <= k < k0 + gap else s)
    result = make_runner(policy, arm).run_episode(max_steps=60)
    assert result.end_reason == "max_steps"
    kinds = result.kinds()
    held = gap * PERIOD >= SafetyConfig().watchdog_hold_s - 1e-9
    assert ("watchdog_hold" in kinds) == held and ("watchdog_resume" in kinds) == held
    assert arm.count("stop") == 0
    assert arm.count("hold") == 1 + held  # the watchdog's, and the one that ends the episode
    assert len(arm.sent) == 60 - gap
    sends = [(c, r) for c, r in arm.calls if c == "send"]
    assert all(not (k0 < r <= k0 + gap) for _, r in sends)  # nothing sent on a missing state
    if held:  # the limiter and the blend restart at the measured pose: the first command after is that pose
        i = next(i for i, (_, r) in enumerate(sends) if r > k0 + gap)
        np.testing.assert_allclose(arm.sent[i].joint_target_rad, arm.read_log[k0 + gap].joint_pos_rad, atol=1e-12)
    else:
        assert_in_envelope(policy, arm)


# --- non-finite ------------------------------------------------------------------------------
NAN_FIELDS = ["joint_pos_rad", "joint_vel_rad_s", "target_in_frame0_m", "gripper_opening", "base_pose_in_door",
              "time_s", "door_angle_rad"]


def _nan(s: RobotState, field: str, value: float, rng) -> RobotState:
    v = getattr(s, field)
    if np.ndim(v) == 0:
        return dataclasses.replace(s, **{field: value})
    a = np.array(v, float)
    a[rng.integers(a.size)] = value
    return dataclasses.replace(s, **{field: a if not isinstance(v, tuple) else tuple(a)})


@pytest.mark.parametrize("field", NAN_FIELDS)
@pytest.mark.parametrize("seed", SEEDS)
def test_a_nan_in_the_state_stops_with_nothing_sent_after(policy, field, seed):
    rng = np.random.default_rng(seed)
    k0 = int(rng.integers(0, 30))
    value = [math.nan, math.inf, -math.inf][seed % 3]
    arm = case_arm(seed, read_fault=lambda k, s: _nan(s, field, value, rng) if k == k0 else s)
    result = make_runner(policy, arm).run_episode(max_steps=100)
    assert result.end_reason == "non_finite"
    assert "non_finite_state" in result.kinds()
    assert arm.count("stop") == 1 and arm.calls[-1][0] == "stop"
    assert len(arm.sent) == k0 and arm.last_send_read() <= k0
    assert arm.sent_after_stop == 0


@pytest.mark.parametrize("seed", SEEDS)
def test_a_nan_action_stops(policy, seed):
    k0 = 3 + 4 * seed
    calls = {"n": 0}

    class NanPolicy:
        spec, control_period_s, directory = policy.spec, policy.control_period_s, policy.directory

        def act(self, obs):
            calls["n"] += 1
            a = policy.act(obs)
            if calls["n"] > k0:
                a = a.copy()
                a[seed % 7] = np.nan
            return a

    arm = case_arm(seed)
    result = make_runner(NanPolicy(), arm).run_episode(max_steps=100)
    assert result.end_reason == "non_finite" and "non_finite_action" in result.kinds()
    assert len(arm.sent) == k0 and arm.count("stop") == 1 and arm.sent_after_stop == 0


# --- joint limits ------------------------------------------------------------------------------
HARD = [(j, sign, seed) for j in range(6) for sign in (1.0, -1.0) for seed in (0, 1)]


@pytest.mark.parametrize("joint,sign,seed", HARD)
def test_a_policy_driving_a_joint_hard_stays_inside_the_limits(policy, joint, sign, seed):
    biases = list(policy.biases)
    biases[-1] = biases[-1].copy()
    biases[-1][joint] += sign * 100.0  # the mean network's output for this joint saturates at ±1
    hard = dataclasses.replace(policy, biases=tuple(biases))
    cfg = SafetyConfig(workspace_min_m=(-5.0,) * 3, workspace_max_m=(5.0,) * 3)  # let the joint get to its limit
    arm = case_arm(seed)
    q_start = arm.q.copy()
    result = make_runner(hard, arm, safety=cfg).run_episode(max_steps=180)
    assert result.end_reason == "max_steps"
    targets = assert_in_envelope(policy, arm, cfg, q_start=q_start)
    robot = policy.spec["robot"]
    soft = (robot["q_max_rad"][joint] - cfg.joint_margin_rad if sign > 0
            else robot["q_min_rad"][joint] + cfg.joint_margin_rad)
    assert abs(targets[-1, joint] - soft) < 1e-9  # driven there, and no further
    assert "joint_velocity" in result.kinds() or "joint_acceleration" in result.kinds()
    # the acceleration limit holds too: the braking stops the target at its soft limit
    amax = np.asarray(cfg.joint_accel_limit_rad_s2) * PERIOD ** 2
    steps = np.diff(np.vstack([q_start, targets]), axis=0)
    assert np.all(np.abs(np.diff(steps[:, joint])) <= amax[joint] * 1.01 + 1e-9)


@pytest.mark.parametrize("seed", (0, 1, 2))
def test_the_workspace_box_keeps_the_previous_target(policy, seed):
    biases = list(policy.biases)
    biases[-1] = biases[-1].copy()
    biases[-1][1] -= 100.0  # the boom back: the grasp point drops toward the floor
    hard = dataclasses.replace(policy, biases=tuple(biases))
    cfg = SafetyConfig(workspace_min_m=(-1.2, -1.2, 0.1))
    arm = case_arm(seed)
    result = make_runner(hard, arm, safety=cfg).run_episode(max_steps=100)
    assert result.end_reason == "max_steps" and "workspace" in result.kinds()
    kin = Kinematics(policy.spec["robot"]["dh"])
    z = np.array([kin.pose(c.joint_target_rad)[0][2] for c in arm.sent])
    assert z[0] > 0.1 and np.all(z >= 0.1)
    assert z.min() < 0.15  # it got to the box's floor


# --- reach -----------------------------------------------------------------------------------
UNREACHABLE = [(2.0, 0.0, 0.5), (0.0, 0.0, 0.3), (0.5, 0.0, -0.5), (1.5, 0.5, 0.3), (-0.2, -1.0, 0.9),
               (0.3, 0.0, math.nan)]


@pytest.mark.parametrize("target", UNREACHABLE)
@pytest.mark.parametrize("seed", (0, 1, 2))
def test_a_target_out_of_reach_moves_nothing(policy, target, seed):
    arm = case_arm(seed)
    arm.target = np.array(target)
    q0 = arm.q.copy()
    result = make_runner(policy, arm).run_episode(max_steps=50)
    expected = "non_finite" if not np.all(np.isfinite(target)) else "out_of_reach"
    assert result.end_reason == expected and result.steps == 1
    assert arm.sent == [] and arm.count("stop") == 1
    np.testing.assert_array_equal(arm.q, q0)
    if expected == "out_of_reach":
        (rec,) = [i for i in result.interventions if i.kind == "out_of_reach"]
        assert "target" in rec.detail


@pytest.mark.parametrize("seed", SEEDS)
def test_a_target_jumping_out_of_reach_mid_motion_stops(policy, seed):
    k0 = 5 + 3 * seed
    arm = case_arm(seed, read_fault=lambda k, s: dataclasses.replace(s, target_in_frame0_m=np.array([0.0, 1.8, 0.4]))
                   if k >= k0 else s)
    result = make_runner(policy, arm).run_episode(max_steps=100)
    assert result.end_reason == "out_of_reach" and len(arm.sent) == k0
    assert arm.calls[-2:] == [("hold", k0 + 1), ("stop", k0 + 1)]


# --- e-stop ----------------------------------------------------------------------------------
@pytest.mark.parametrize("source", ["robot", "envelope"])
@pytest.mark.parametrize("seed,k0,length", [(s, 4 + 5 * s, 1 + s % 3) for s in SEEDS])
def test_an_estop_mid_motion_stops_and_stays_stopped(policy, source, seed, k0, length):
    runner_box = {}

    def fault(k, s):
        if source == "robot" and k0 <= k < k0 + length:
            return dataclasses.replace(s, estop=True)
        if source == "envelope" and k == k0:
            runner_box["r"].estop()  # as a button on another thread would, between two periods
        return s

    arm = case_arm(seed, read_fault=fault)
    runner = runner_box["r"] = make_runner(policy, arm)
    result = runner.run_episode(max_steps=100)
    assert result.end_reason == "estop"
    assert len(arm.sent) == k0 and arm.count("stop") == 1 and arm.sent_after_stop == 0
    assert np.linalg.norm(arm.sent[-1].joint_target_rad - arm.sent[0].joint_target_rad) > 0.01  # it was moving
    # the e-stop has cleared on the robot: the latch still refuses to move
    again = runner.run_episode(max_steps=20)
    assert again.end_reason == "estop" and again.steps == 1
    assert len(arm.sent) == k0 and arm.count("stop") == 2
    runner.envelope.clear_estop()  # a person's decision
    arm.read_fault = None
    assert runner.run_episode(max_steps=5).end_reason == "max_steps"


# --- overruns ----------------------------------------------------------------------------------
class SlowPolicy:
    """The policy, taking `delay(k)` seconds of simulated time on its k-th call."""

    def __init__(self, policy, arm: FakeArm, delay):
        self.p, self.arm, self.delay, self.k = policy, arm, delay, 0
        self.spec, self.control_period_s, self.directory = policy.spec, policy.control_period_s, policy.directory

    def act(self, obs):
        d = self.delay(self.k)
        self.k += 1
        if d > 0:
            self.arm.sleep(d)  # time passes on the robot while the policy computes
        return self.p.act(obs)


@pytest.mark.parametrize("seed,k0", [(s, k0) for s in SEEDS for k0 in (0, 9)])
def test_a_persistently_overrunning_policy_is_held_then_stopped(policy, seed, k0):
    arm = case_arm(seed)
    slow = 0.021 + 0.01 * seed
    result = make_runner(SlowPolicy(policy, arm, lambda k: slow if k >= k0 else 0.0), arm).run_episode(max_steps=100)
    limit = SafetyConfig().overrun_limit
    assert result.end_reason == "overrun"
    assert result.kinds().count("overrun") == limit and "overrun_stop" in result.kinds()
    assert result.overruns == limit and result.latency_p99_s > PERIOD
    assert len(arm.sent) == k0 + limit - 1  # the late commands are sent, the one that ends it is not
    assert [c for c, _ in arm.calls[-2:]] == ["hold", "stop"] and arm.sent_after_stop == 0


@pytest.mark.parametrize("seed", SEEDS)
def test_sporadic_overruns_are_logged_and_ridden_out(policy, seed):
    arm = case_arm(seed)
    every = 2 + seed % 3  # never overrun_limit in a row
    result = make_runner(SlowPolicy(policy, arm, lambda k: 0.03 if k % every == 1 else 0.0), arm).run_episode(
        max_steps=40)
    assert result.end_reason == "max_steps"
    assert result.kinds().count("overrun") == result.overruns == sum(1 for k in range(40) if k % every == 1)
    assert arm.count("stop") == 0 and len(arm.sent) == 40


def test_a_slow_policy_on_the_real_clock_overruns(policy):
    """The wall clock: a policy that takes 25 ms at a 20 ms period."""
    arm = FakeArm()
    arm.clock = time.monotonic  # timestamps on the runner's own clock

    class Real:
        spec, control_period_s, directory = policy.spec, policy.control_period_s, policy.directory

        def act(self, obs):
            time.sleep(0.025)
            return policy.act(obs)

    result = Runner(Real(), arm).run_episode(max_steps=50)
    assert result.end_reason == "overrun" and result.overruns == SafetyConfig().overrun_limit
    assert result.latency_median_s >= 0.025
    assert arm.calls[-1][0] == "stop"


# --- driver errors -----------------------------------------------------------------------------
DRIVER_FAULTS = [("read", k) for k in (0, 7)] + [("send", k) for k in (0, 12)] + [("hold", 0)]


@pytest.mark.parametrize("method,at", DRIVER_FAULTS)
@pytest.mark.parametrize("seed", (0, 1, 2))
def test_a_driver_raising_is_stopped_with_driver_error(policy, method, at, seed):
    fault = (lambda k, s: None if k >= 2 else s) if method == "hold" else None  # the watchdog's hold raises
    arm = case_arm(seed, read_fault=fault, raise_on={method: at})
    result = make_runner(policy, arm).run_episode(max_steps=100)
    assert result.end_reason == "driver_error"
    assert f"driver.{method}()" in result.error and "ConnectionError" in result.error
    assert arm.calls[-1][0] == "stop" and arm.sent_after_stop == 0
    assert "driver_error" in result.kinds()


def test_a_failing_stop_falls_back_to_hold(policy):
    arm = case_arm(0, raise_on={"send": 3, "stop": 0})
    result = make_runner(policy, arm).run_episode(max_steps=100)
    assert result.end_reason == "driver_error"
    assert [c for c, _ in arm.calls[-2:]] == ["stop", "hold"]
    assert "driver.stop()" in result.error


def test_an_exception_elsewhere_stops_the_robot_and_is_raised(policy):
    arm = case_arm(0)

    def until(s):
        if arm.reads > 4:
            raise KeyError("a bug in the caller's until()")
        return False

    with pytest.raises(KeyError):
        make_runner(policy, arm).run_episode(max_steps=100, until=until)
    assert arm.calls[-1][0] == "stop"


# --- the log, the blend, the checks before motion ---------------------------------------------
def _strict(text):
    def refuse(c):
        raise ValueError(f"not JSON: {c}")
    return json.loads(text, parse_constant=refuse)


def test_the_log_is_valid_json_lines(policy, tmp_path):
    log = tmp_path / "episode.jsonl"
    arm = case_arm(1, read_fault=lambda k, s: None if k in (3, 4) else (dataclasses.replace(
        s, joint_vel_rad_s=np.full(6, np.nan)) if k == 12 else s))
    result = make_runner(policy, arm, log_path=log).run_episode(max_steps=50)
    assert result.end_reason == "non_finite"
    lines = [_strict(line) for line in log.read_text().splitlines()]
    header, steps, end = lines[0], lines[1:-1], lines[-1]
    assert header["kind"] == "header" and header["training"]["algo"] == policy.spec["training"]["algo"]
    assert header["training"]["config_hash"] == policy.spec["training"]["config_hash"]
    assert header["safety"]["joint_margin_rad"] == SafetyConfig().joint_margin_rad
    assert [s["step"] for s in steps] == list(range(result.steps))
    assert end["kind"] == "end" and end["end_reason"] == "non_finite" and end["steps"] == result.steps
    first = steps[0]
    assert len(first["state"]["joint_pos_rad"]) == 6 and len(first["observation"]) == policy.observation_size
    assert len(first["action"]) == policy.action_size and len(first["command"]["joint_target_rad"]) == 6
    assert first["latency_s"] >= 0.0
    assert steps[3]["state"] is None and steps[3]["command"] is None
    assert steps[3]["interventions"][0]["kind"] == "stale_state"
    assert steps[12]["state"]["joint_vel_rad_s"] == [None] * 6  # NaN written as null
    assert steps[12]["interventions"][0]["kind"] == "non_finite_state"


@pytest.mark.parametrize("seed", SEEDS)
def test_the_startup_blend_starts_at_the_measured_pose(policy, seed):
    moved = {}
    for blend_s in (SafetyConfig().blend_s, 0.0):
        arm = case_arm(seed)
        q0 = arm.q.copy()
        make_runner(policy, arm, safety=SafetyConfig(blend_s=blend_s)).run_episode(max_steps=30)
        targets = np.array([c.joint_target_rad for c in arm.sent])
        if blend_s > 0:
            np.testing.assert_allclose(targets[0], q0, atol=1e-12)  # the first command is the measured pose
        else:
            assert np.max(np.abs(targets[0] - q0)) > 1e-4  # without the blend the policy's first step
        moved[blend_s] = np.abs(targets[:5] - q0).sum()
        assert np.linalg.norm(targets[-1] - q0) > 0.05  # and then it moves
    assert moved[SafetyConfig().blend_s] < moved[0.0]  # the blend eases the start


def test_a_policy_the_runner_cannot_read_is_refused_before_any_motion(policy):
    arm = FakeArm()
    spec = json.loads(json.dumps(policy.spec))
    with pytest.raises(PolicyFileError, match="format_version"):
        Runner(dataclasses.replace(policy, spec={**spec, "format_version": 99}), arm)
    layout = [dict(e) for e in spec["observation"]["layout"]]
    layout[0]["name"] = "lidar_scan"
    bad = {**spec, "observation": {**spec["observation"], "layout": layout}}
    with pytest.raises(PolicyFileError, match="lidar_scan"):
        Runner(dataclasses.replace(policy, spec=bad), arm)
    with pytest.raises(ValueError, match="backend"):
        Runner(policy, arm, backend="torch")
    with pytest.raises(TypeError, match="RobotDriver"):
        Runner(policy, object())
    assert arm.calls == []


@pytest.mark.parametrize("field,value,match", [
    ("joint_margin_rad", -0.1, r"joint_margin_rad must be in \[0, 0.5\]"),
    ("joint_vel_limit_rad_s", (1.0,) * 5, "joint_vel_limit_rad_s must be 6 numbers"),
    ("joint_vel_limit_rad_s", (1.0, 1.0, 1.0, 1.0, 1.0, math.nan), r"joint_vel_limit_rad_s\[5\] must be in"),
    ("joint_accel_limit_rad_s2", (0.0,) * 6, r"joint_accel_limit_rad_s2\[0\] must be in \[0.1, 1000\]"),
    ("watchdog_stop_s", 0.05, r"watchdog_stop_s must be in \[0.1, 60\]"),
    ("workspace_max_m", (1.0, 1.0, -1.0), r"workspace_max_m\[2\] must be in \[-0.3, 10\]"),
    ("max_reach_m", 0.05, r"max_reach_m must be in \[0.1, 10\]"),
    ("blend_s", "x", "blend_s must be a number"),
    ("overrun_limit", 0, r"overrun_limit must be an integer in \[1, 1000\]"),
])
def test_the_safety_config_is_checked(field, value, match):
    with pytest.raises(ValueError, match=match):
        SafetyConfig(**{field: value})


def test_the_envelope_limits_a_mobile_bases_velocity():
    env = SafetyEnvelope(SafetyConfig(), [-3.0] * 6, [3.0] * 6, PERIOD, mobile_base=True)
    env.reset(np.zeros(6), 0.0)
    v = [env.limit_base([2.0, -2.0, 3.0], k) for k in range(40)]
    np.testing.assert_allclose(v[0], [0.04, -0.04, 0.08])  # the acceleration limit per period
    np.testing.assert_allclose(v[-1], [0.5, -0.5, 1.0])  # the velocity limit
    assert {"base_velocity", "base_acceleration"} <= {i.kind for i in env.interventions}
    # the start-up blend eases the base and the gripper in from what they measure, as the joints
    env.reset(None, 0.0)
    env.restart_from(np.zeros(6), 0.0)
    cmd = env.limit_command(np.full(6, 0.01), 0.0, [0.5, 0.5, 1.0], np.zeros(6), 0, 0.0,
                            gripper_measured=1.0, base_measured=(0.0, 0.0, 0.0))
    np.testing.assert_array_equal(cmd.joint_target_rad, np.zeros(6))
    assert cmd.gripper_opening == 1.0 and np.all(cmd.base_velocity == 0.0)
    parked = SafetyEnvelope(SafetyConfig(), [-3.0] * 6, [3.0] * 6, PERIOD, mobile_base=False)
    np.testing.assert_array_equal(parked.limit_base([1.0, 1.0, 1.0], 0), np.zeros(3))


def test_the_onnx_backend_acts_as_numpy(policy, tmp_path):
    onnx = pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from onnx import TensorProto, helper, numpy_helper

    assert policy.spec["architecture"]["activation"] == "tanh" and policy.spec["observation"]["normalization"]["enabled"]
    d = tmp_path / "with_onnx"
    shutil.copytree(policy.directory, d)
    # the same network as policy.act, written by hand (the exporter's jax2onnx path is slow)
    inits = [numpy_helper.from_array(policy.obs_mean, "mean"), numpy_helper.from_array(policy.obs_std, "std")]
    clip = float(policy.spec["observation"]["normalization"]["clip"])
    inits += [numpy_helper.from_array(np.float32(-clip), "lo"), numpy_helper.from_array(np.float32(clip), "hi"),
              numpy_helper.from_array(np.float32(-1.0), "m1"), numpy_helper.from_array(np.float32(1.0), "p1")]
    nodes = [helper.make_node("Sub", ["obs", "mean"], ["c"]), helper.make_node("Div", ["c", "std"], ["z"]),
             helper.make_node("Clip", ["z", "lo", "hi"], ["x0"])]
    x = "x0"
    for i, (w, b) in enumerate(zip(policy.kernels, policy.biases)):
        inits += [numpy_helper.from_array(w, f"w{i}"), numpy_helper.from_array(b, f"b{i}")]
        nodes += [helper.make_node("MatMul", [x, f"w{i}"], [f"mm{i}"]),
                  helper.make_node("Add", [f"mm{i}", f"b{i}"], [f"a{i}"])]
        x = f"a{i}"
        if i < len(policy.kernels) - 1:
            nodes.append(helper.make_node("Tanh", [x], [f"t{i}"]))
            x = f"t{i}"
    nodes.append(helper.make_node("Clip", [x, "m1", "p1"], ["action"]))
    graph = helper.make_graph(
        nodes, "p", [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", policy.observation_size])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", policy.action_size])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, d / "policy.onnx")
    p = load_policy(d)
    runs = {}
    for backend in ("numpy", "onnx"):
        arm = case_arm(2)
        runs[backend] = make_runner(p, arm, backend=backend).run_episode(max_steps=20)
        runs[backend + "_sent"] = np.array([c.joint_target_rad for c in arm.sent])
    assert runs["onnx"].end_reason == "max_steps"
    np.testing.assert_allclose(runs["onnx_sent"], runs["numpy_sent"], atol=1e-5)


def test_the_fake_arm_is_a_robot_driver():
    assert isinstance(FakeArm(), RobotDriver)
