"""A runner log played back as a robot (`ReplayDriver`), and the JSON forms of `RobotState` and
`RobotCommand` the runner writes its log with (`state_to_json` / `state_from_json`,
`command_to_json` / `command_from_json`).

The log is JSON lines: first a header line, `{"header": {...}}` or `{"kind": "header", ...}`
(door_rl.deploy.runner writes the second); then one object per control period with the keys
"t" or "time_s" (the runner's clock when it read, s), "state" (`state_to_json` of what `read()`
gave, or null when it gave nothing), "observation", "action" (lists), "command"
(`command_to_json` of what was sent, or null when the period sent none), "interventions" (what
the safety envelope changed) and "latency_s"; the runner's lines also say "kind": "step".
Other lines (the runner's `{"kind": "end", ...}`, say) are kept in `ReplayDriver.extra_lines`
and are not steps. NaN and infinities are logged as null.

Playing a log back through the runner with the same policy must send the logged commands again:
`ReplayDriver.mismatches()` lists the steps where it did not.

Layer: deploy (numpy only; may import door_rl.validation).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from door_rl.deploy.robot import RobotCommand, RobotState

_ARRAY_FIELDS = ("joint_pos_rad", "joint_vel_rad_s", "target_in_frame0_m")  # numpy arrays in RobotState
_TUPLE_FIELDS = ("base_pose_in_door", "base_vel")  # tuples of floats
_BOOL_FIELDS = ("right_hinged", "estop")
_SIZES = {"joint_pos_rad": 6, "joint_vel_rad_s": 6, "target_in_frame0_m": 3, "base_pose_in_door": 3, "base_vel": 3}
STATE_FIELDS = tuple(f.name for f in dataclasses.fields(RobotState))
_REQUIRED = tuple(f.name for f in dataclasses.fields(RobotState) if f.default is dataclasses.MISSING)


class ReplayLogError(ValueError):
    """A runner log that cannot be played back; the message names the file and line."""


def _floats(value, name: str, size: int) -> list[float]:
    out = [float(v) for v in np.asarray(value, dtype=np.float64).reshape(-1)]
    if len(out) != size:
        raise ValueError(f"RobotState.{name} must have {size} entries, got {len(out)}")
    return out


def state_to_json(state: RobotState) -> dict:
    """`state` as a JSON-ready dict: every RobotState field, arrays and tuples as lists of floats."""
    out = {}
    for name in STATE_FIELDS:
        value = getattr(state, name)
        if name in _SIZES:
            out[name] = _floats(value, name, _SIZES[name])
        elif name in _BOOL_FIELDS:
            out[name] = bool(value)
        else:
            out[name] = float(value)
    return out


def state_from_json(d: dict) -> RobotState:
    """The RobotState of a `state_to_json` dict (arrays as float64 numpy arrays, pose and base
    velocity as tuples); optional fields missing take RobotState's defaults.

    Raises:
      ValueError: not a dict, a required field missing, an unknown field, or a wrong size.
    """
    if not isinstance(d, dict):
        raise ValueError(f"a logged state must be a JSON object, got {type(d).__name__}")
    unknown = sorted(set(d) - set(STATE_FIELDS))
    if unknown:
        raise ValueError(f"logged state has unknown fields {unknown} (RobotState has {list(STATE_FIELDS)})")
    missing = [n for n in _REQUIRED if n not in d]
    if missing:
        raise ValueError(f"logged state misses the fields {missing}")
    kwargs = {}
    for name, value in d.items():
        if name in _ARRAY_FIELDS:
            kwargs[name] = np.asarray(_floats(value, name, _SIZES[name]), dtype=np.float64)
        elif name in _TUPLE_FIELDS:
            kwargs[name] = tuple(_floats(value, name, _SIZES[name]))
        elif name in _BOOL_FIELDS:
            kwargs[name] = bool(value)
        else:
            kwargs[name] = float(value)
    return RobotState(**kwargs)


def command_to_json(command: RobotCommand) -> dict:
    """`command` as a JSON-ready dict: joint_target_rad [6], gripper_opening, base_velocity [3]."""
    return {"joint_target_rad": [float(v) for v in np.asarray(command.joint_target_rad, np.float64).reshape(-1)],
            "gripper_opening": float(command.gripper_opening),
            "base_velocity": [float(v) for v in np.asarray(command.base_velocity, np.float64).reshape(-1)]}


def command_from_json(d: dict) -> RobotCommand:
    """The RobotCommand of a `command_to_json` dict (base_velocity optional: zeros)."""
    if not isinstance(d, dict):
        raise ValueError(f"a logged command must be a JSON object, got {type(d).__name__}")
    unknown = sorted(set(d) - {"joint_target_rad", "gripper_opening", "base_velocity"})
    if unknown:
        raise ValueError(f"logged command has unknown fields {unknown}")
    for name in ("joint_target_rad", "gripper_opening"):
        if name not in d:
            raise ValueError(f"logged command misses the field {name!r}")
    target = np.asarray(d["joint_target_rad"], np.float64).reshape(-1)
    base = np.asarray(d.get("base_velocity", (0.0, 0.0, 0.0)), np.float64).reshape(-1)
    if target.shape != (6,) or base.shape != (3,):
        raise ValueError(f"logged command: joint_target_rad needs 6 entries and base_velocity 3, "
                         f"got {target.size} and {base.size}")
    return RobotCommand(joint_target_rad=target, gripper_opening=float(d["gripper_opening"]), base_velocity=base)


def commands_equal(a: RobotCommand, b: RobotCommand, atol: float = 1e-9) -> bool:
    """Whether two commands agree to `atol` in every entry."""
    return (np.allclose(np.asarray(a.joint_target_rad, float), np.asarray(b.joint_target_rad, float), rtol=0, atol=atol)
            and math.isclose(float(a.gripper_opening), float(b.gripper_opening), rel_tol=0, abs_tol=atol)
            and np.allclose(np.asarray(a.base_velocity, float), np.asarray(b.base_velocity, float), rtol=0, atol=atol))


@dataclasses.dataclass(frozen=True)
class LoggedStep:
    """One step line of a runner log."""

    index: int
    t: float | None
    state: RobotState | None
    command: RobotCommand | None
    raw: dict


def _is_step(obj: dict) -> bool:
    kind = obj.get("kind")
    return kind == "step" if kind is not None else "state" in obj


def read_log(log_path) -> tuple[dict, list[LoggedStep], list[dict]]:
    """(header, steps, extra lines) of a runner log. Raises ReplayLogError naming the file and line."""
    path = Path(log_path)
    if not path.is_file():
        raise ReplayLogError(f"runner log {path}: no such file")
    header, steps, extra = None, [], []
    with path.open() as f:
        for lineno, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
            except json.JSONDecodeError as err:
                raise ReplayLogError(f"runner log {path}, line {lineno}: invalid JSON ({err.msg})") from None
            if not isinstance(obj, dict):
                raise ReplayLogError(f"runner log {path}, line {lineno}: expected a JSON object")
            if header is None:
                if "header" in obj:
                    header = obj["header"]
                elif obj.get("kind") == "header":
                    header = obj
                else:
                    raise ReplayLogError(f"runner log {path}, line {lineno}: the first line must be the header "
                                         f'({{"header": {{...}}}} or {{"kind": "header", ...}}), got the keys '
                                         f"{sorted(obj)}")
                continue
            if not _is_step(obj):
                extra.append(obj)
                continue
            if "state" not in obj:
                raise ReplayLogError(f"runner log {path}, line {lineno}: a step line without a \"state\"")
            try:
                state = None if obj["state"] is None else state_from_json(obj["state"])
                cmd = obj.get("command")
                command = None if cmd is None else command_from_json(cmd)
            except (TypeError, ValueError) as err:
                raise ReplayLogError(f"runner log {path}, line {lineno}: {err}") from None
            t = obj.get("t", obj.get("time_s"))
            steps.append(LoggedStep(len(steps), None if t is None else float(t), state, command, obj))
    if header is None:
        raise ReplayLogError(f"runner log {path}: empty (no header line)")
    return header, steps, extra


class ReplayDriver:
    """A runner log as a `RobotDriver`: `read()` returns the logged states in order, one step per
    call (the runner reads once per control period), and what the runner does after each read is
    recorded against that step, for comparison with the log.

    `read()` returns step k's logged state (None if step k logged none) and makes step k the
    current one; past the last step it returns None (exhausted). `send()` and `hold()` are
    recorded as the current step's (-1 before the first read); so is `stop()`.

    Attributes:
      header: the log's header object.
      steps: the logged steps (`LoggedStep`).
      sent: [(step index, "send" | "hold", RobotCommand | None)] in the order received.
      stops: step indices at which stop() came.
      reads_past_end: read() calls after the log was exhausted.
    """

    def __init__(self, log_path):
        self.path = Path(log_path)
        self.header, self.steps, self.extra_lines = read_log(self.path)
        self.position = 0  # steps read so far
        self.sent: list[tuple[int, str, RobotCommand | None]] = []
        self.stops: list[int] = []
        self.reads_past_end = 0

    def __len__(self) -> int:
        return len(self.steps)

    @property
    def exhausted(self) -> bool:
        return self.position >= len(self.steps)

    @property
    def current(self) -> int:
        """Index of the step last read (-1 before the first read; len(steps) - 1 at most)."""
        return min(self.position, len(self.steps)) - 1

    def read(self) -> RobotState | None:
        if self.exhausted:
            self.reads_past_end += 1
            return None
        state = self.steps[self.position].state
        self.position += 1
        return state

    def send(self, command: RobotCommand) -> None:
        self.sent.append((self.current, "send", command))

    def hold(self) -> None:
        self.sent.append((self.current, "hold", None))

    def stop(self) -> None:
        self.stops.append(self.current)

    def _logged_time(self, index: int) -> float | None:
        step = self.steps[index]
        if step.t is not None:
            return step.t
        return step.state.time_s if step.state is not None else None

    @property
    def period_s(self) -> float:
        """The control period: the header's control_period_s, else the median step of the logged clock."""
        p = self.header.get("control_period_s") if isinstance(self.header, dict) else None
        if p is not None:
            return float(p)
        times = np.array([t for t in (self._logged_time(i) for i in range(len(self.steps))) if t is not None])
        return float(np.median(np.diff(times))) if times.size > 1 else 0.0

    def clock(self) -> float:
        """The logged clock of the step last read ("t" / "time_s", else its state's time_s); before
        the first read, the first step's. Past the end it runs on by one period per read, so a
        runner's watchdog sees the states stop coming (it holds, then stops)."""
        if not self.steps:
            return 0.0
        index = max(self.current, 0)
        t = self._logged_time(index)
        while t is None and index > 0:
            index -= 1
            t = self._logged_time(index)
        t = 0.0 if t is None else t
        return t + self.reads_past_end * self.period_s

    def sleep(self, dt: float) -> None:
        """Does nothing: a replay runs as fast as the runner."""

    @property
    def logged_commands(self) -> list[RobotCommand | None]:
        return [s.command for s in self.steps]

    def sent_commands(self) -> list[RobotCommand | None]:
        """What the runner did, in order: its commands, None for a hold."""
        return [c for _, _, c in self.sent]

    def mismatches(self, atol: float = 1e-6) -> list[int]:
        """Steps read where the commands sent differ from the log: a logged command not sent
        again (or sent differently, by more than `atol` in an entry), a command sent where the
        log has none, or more than one command sent in a step. Holds are not compared."""
        sent_at: dict[int, list[RobotCommand]] = {}
        for index, kind, command in self.sent:
            if kind == "send":
                sent_at.setdefault(index, []).append(command)
        bad = []
        for index in range(-1, self.current + 1):
            got = sent_at.get(index, [])
            logged = self.steps[index].command if index >= 0 else None
            if logged is None:
                ok = not got
            else:
                ok = len(got) == 1 and commands_equal(got[0], logged, atol)
            if not ok:
                bad.append(index)
        return bad
