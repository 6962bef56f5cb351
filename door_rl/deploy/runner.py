"""The control loop: an exported policy driving a robot through the safety envelope.

Each control period (policy.json control.period_s) the `Runner` reads the robot's state, lets
the envelope check it (e-stop, finite, watchdog, the target's reach), builds the observation,
evaluates the policy (numpy, or onnxruntime with backend="onnx"), decodes the action from the
previous targets (starting at the measured pose), passes it through the envelope and sends it;
then it sleeps to the period's end. Compute latency (observation + policy + safety) is measured
with the runner's clock; a step longer than the period is an overrun, `overrun_limit` in a row
hold and stop the robot. Whatever ends the episode, the robot is left held (done, max_steps) or
stopped (every other reason); an exception from the driver stops it (driver_error), any other
exception stops it and is raised again.

The clock and the sleep are arguments: a real robot uses time.monotonic and time.sleep (its
state timestamps on the same clock); a simulated driver passes its own clock and a sleep that
advances the simulation.

Layer: deploy (numpy only; may import door_rl.validation).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np

from door_rl.deploy.observation import ActionDecoder, ObservationBuilder
from door_rl.deploy.policy_file import FORMAT, FORMAT_VERSION, ExportedPolicy, PolicyFileError
from door_rl.deploy.robot import RobotCommand, RobotDriver, RobotState
from door_rl.deploy.safety import END_REASONS, Intervention, SafetyConfig, SafetyEnvelope, Verdict

BACKENDS = ("numpy", "onnx")


class DriverError(RuntimeError):
    """An exception raised by the robot driver (kept as __cause__)."""


@dataclasses.dataclass
class EpisodeResult:
    """How an episode went.

    Attributes:
      steps: control periods run.
      commands_sent: commands sent to the driver.
      end_reason: one of "done", "max_steps", "estop", "watchdog", "non_finite", "out_of_reach",
        "overrun", "driver_error".
      interventions: every intervention of the envelope, in order.
      latency_median_s, latency_p99_s: compute latency per step (observation + policy + safety),
        NaN when no step computed.
      overruns: steps whose compute took longer than the period.
      final_state: the last state read (None if none was).
      error: the driver's exception in words (driver_error), else None.
    """

    steps: int
    commands_sent: int
    end_reason: str
    interventions: list
    latency_median_s: float
    latency_p99_s: float
    overruns: int
    final_state: RobotState | None
    error: str | None = None

    def kinds(self) -> list[str]:
        return [i.kind for i in self.interventions]


def jsonable(x):
    """Lists of floats with NaN / Inf as null (the log must stay valid JSON).

    door_rl.io.records.to_jsonable(x, nan_to_null=True) is the package's converter; deploy keeps
    this copy because it may import door_rl.validation only (tests/test_architecture.py). The two
    agree on numbers, numpy arrays, lists, tuples and str-keyed dicts (tests/test_records.py);
    this one keeps non-str dict keys as they are and writes a dataclass as its str.
    """
    if x is None or isinstance(x, (bool, str)):
        return x
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    a = np.asarray(x)
    if a.dtype == bool:
        return a.tolist()
    if a.dtype.kind in "iu":
        return a.tolist()
    if a.dtype.kind == "f":
        if a.ndim == 0:
            v = float(a)
            return v if math.isfinite(v) else None
        return [jsonable(v) for v in a.tolist()]
    return str(x)


def _state_dict(s: RobotState | None):
    if s is None:
        return None
    return {f.name: jsonable(getattr(s, f.name)) for f in dataclasses.fields(s)}


def _command_dict(c: RobotCommand | None):
    if c is None:
        return None
    return {"joint_target_rad": jsonable(c.joint_target_rad), "gripper_opening": jsonable(c.gripper_opening),
            "base_velocity": jsonable(c.base_velocity)}


class Runner:
    """Runs `policy` (an ExportedPolicy) on `driver` (a RobotDriver) within `safety`.

    Args:
      policy: the loaded policy (door_rl.deploy.load_policy).
      driver: the robot (read / send / hold / stop).
      safety: the envelope's limits.
      backend: "numpy" (policy.act) or "onnx" (policy.onnx_session(); needs policy.onnx and onnxruntime).
      clock: monotonic seconds; the watchdog compares the states' time_s with it.
      sleep: sleeps (or advances a simulation by) the given seconds.
      log_path: JSON lines written here if given: a header, one line per control period, an end line.

    Raises PolicyFileError before any motion if the policy's format version or its observation
    layout is not one this runner reads.
    """

    def __init__(self, policy: ExportedPolicy, driver: RobotDriver, safety: SafetyConfig = SafetyConfig(),
                 backend: str = "numpy", clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, log_path=None):
        spec = getattr(policy, "spec", None)
        if not isinstance(spec, dict):
            raise PolicyFileError(f"policy must be an ExportedPolicy (door_rl.deploy.load_policy), got "
                                  f"{type(policy).__name__}")
        if spec.get("format") != FORMAT:
            raise PolicyFileError(f"policy.json format must be {FORMAT!r}, got {spec.get('format')!r}")
        if spec.get("format_version") != FORMAT_VERSION:
            raise PolicyFileError(f"policy.json format_version {spec.get('format_version')!r} is not the one this "
                                  f"runner reads ({FORMAT_VERSION}); export the policy again")
        try:
            self.builder = ObservationBuilder(spec)
            self.decoder = ActionDecoder(spec)
            self.envelope = SafetyEnvelope.from_spec(spec, safety, kinematics=self.builder.kin)
            self.period_s = float(policy.control_period_s)
        except KeyError as err:
            raise PolicyFileError(f"policy.json: missing key {err.args[0]!r}") from None
        if self.builder.size != int(spec["observation"]["size"]) or self.decoder.size < 7:
            raise PolicyFileError(f"policy.json: observation size {self.builder.size} / action size "
                                  f"{self.decoder.size} not runnable (the action needs 6 joints and the gripper)")
        for name in ("read", "send", "hold", "stop"):
            if not callable(getattr(driver, name, None)):
                raise TypeError(f"driver must implement RobotDriver (read, send, hold, stop); it has no {name}()")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
        self.policy, self.driver, self.safety, self.backend = policy, driver, safety, backend
        self.clock, self.sleep = clock, sleep
        self.log_path = None if log_path is None else Path(log_path)
        if backend == "onnx":
            session = policy.onnx_session()
            name = session.get_inputs()[0].name
            self._act = lambda obs: np.asarray(session.run(None, {name: np.asarray(obs, np.float32)[None]})[0][0],
                                               np.float32)
        else:
            self._act = policy.act

    # --- the robot, guarded ----------------------------------------------------------------
    def _call(self, name: str, *args):
        try:
            return getattr(self.driver, name)(*args)
        except Exception as err:  # noqa: BLE001 (every driver failure stops the robot)
            raise DriverError(f"driver.{name}() raised {type(err).__name__}: {err}") from err

    def _safe_stop(self) -> str | None:
        """driver.stop(), then driver.hold() if stop itself fails; the failure in words, or None."""
        try:
            self.driver.stop()
            return None
        except Exception as err:  # noqa: BLE001
            msg = f"driver.stop() raised {type(err).__name__}: {err}"
        try:
            self.driver.hold()
        except Exception as err:  # noqa: BLE001
            msg += f"; driver.hold() raised {type(err).__name__}: {err}"
        return msg

    def estop(self) -> None:
        """Latches the envelope's e-stop (callable from another thread): the loop stops the robot."""
        self.envelope.estop("Runner.estop() called")

    # --- the loop ----------------------------------------------------------------------------
    def run_episode(self, max_steps: int | None = None, until: Callable[[RobotState], bool] | None = None
                    ) -> EpisodeResult:
        """Runs until `until(state)` is true ("done"), for `max_steps` control periods ("max_steps"), or until
        the envelope stops it (the other END_REASONS); the robot is left held or stopped."""
        if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1):
            raise ValueError(f"max_steps must be a positive integer or None, got {max_steps!r}")
        env = self.envelope
        start = self.clock()
        env.reset(None, start)
        first_intervention = len(env.interventions)
        log = open(self.log_path, "w") if self.log_path is not None else None
        latencies: list[float] = []
        steps = sent = overruns = 0
        state = None
        end_reason, error = None, None
        deadline = start

        def write(line: dict):
            if log is not None:
                log.write(json.dumps(jsonable(line), allow_nan=False) + "\n")

        write(self._header())
        try:
            while end_reason is None:
                if max_steps is not None and steps >= max_steps:
                    self._call("hold")
                    end_reason = "max_steps"
                    break
                step = steps
                steps += 1
                n_before = len(env.interventions)
                now = self.clock()
                read = self._call("read")
                if read is not None:
                    state = read
                obs = action = command = None
                latency = None
                t0 = self.clock()
                verdict = env.check_state(read, step, t0)
                if verdict.action == "proceed":
                    verdict = env.check_target(read, step)
                if verdict.action == "proceed" and until is not None and until(read):
                    self._call("hold")
                    end_reason = "done"
                elif verdict.action == "proceed":
                    obs = self.builder.build(read)
                    action = np.asarray(self._act(obs), float)
                    verdict = env.check_action(action, step)
                    if verdict.action == "proceed":
                        q = np.asarray(read.joint_pos_rad, float)
                        prev = env.previous_target
                        prev = q if prev is None else prev
                        target, opening, base = self.decoder.decode(action, prev, bool(read.right_hinged))
                        command = env.limit_command(target, opening, base, q, step, t0,
                                                    gripper_measured=read.gripper_opening,
                                                    base_measured=read.base_vel)
                        if command is None:  # a non-finite command (recorded by the envelope): stop
                            verdict = Verdict("stop", "non_finite")
                    latency = self.clock() - t0
                    latencies.append(latency)
                    if latency > self.period_s:
                        overruns += 1
                    late = env.note_latency(latency, step)
                    if verdict.action == "proceed" and late.action == "stop":
                        self._call("hold")
                        verdict = late
                    if verdict.action == "proceed":
                        late_estop = env.check_estop(step)  # e.g. estop() from another thread meanwhile
                        if late_estop.action == "stop":
                            verdict = late_estop
                    if verdict.action == "proceed":
                        self._call("send", command)
                        sent += 1
                if verdict.action == "hold":
                    self._call("hold")
                elif verdict.action == "stop":
                    if verdict.reason == "out_of_reach":
                        self._call("hold")
                    end_reason = verdict.reason
                write({"kind": "step", "step": step, "time_s": now, "state": _state_dict(read),
                       "observation": obs, "action": action, "command": _command_dict(command),
                       "verdict": verdict.action, "interventions": [i.to_dict() for i in env.interventions[n_before:]],
                       "latency_s": latency})
                if end_reason is not None:
                    break
                deadline += self.period_s
                wait = deadline - self.clock()
                if wait > 0:
                    self.sleep(wait)
                else:
                    deadline = self.clock()  # late: the next period starts now (no burst to catch up)
        except DriverError as err:
            end_reason, error = "driver_error", str(err)
            env.record(steps - 1 if steps else 0, "driver_error", error)
        except BaseException:
            self._safe_stop()
            if log is not None:
                log.close()
            raise
        if end_reason not in ("done", "max_steps"):
            problem = self._safe_stop()
            if problem is not None:
                env.record(max(steps - 1, 0), "driver_error", problem)
                error = problem if error is None else f"{error}; {problem}"
        assert end_reason in END_REASONS, end_reason
        lat = np.asarray(latencies, float)
        result = EpisodeResult(
            steps=steps, commands_sent=sent, end_reason=end_reason,
            interventions=list(env.interventions[first_intervention:]),
            latency_median_s=float(np.median(lat)) if lat.size else math.nan,
            latency_p99_s=float(np.percentile(lat, 99)) if lat.size else math.nan,
            overruns=overruns, final_state=state, error=error)
        write({"kind": "end", "steps": steps, "commands_sent": sent, "end_reason": end_reason, "error": error,
               "latency_median_s": result.latency_median_s, "latency_p99_s": result.latency_p99_s,
               "overruns": overruns, "interventions": len(result.interventions)})
        if log is not None:
            log.close()
        return result

    def _header(self) -> dict:
        spec = self.policy.spec
        return {"kind": "header", "format": spec["format"], "format_version": spec["format_version"],
                "policy_dir": None if getattr(self.policy, "directory", None) is None else str(self.policy.directory),
                "env": spec["env"].get("name"), "training": spec.get("training"), "exported": spec.get("exported"),
                "control_period_s": self.period_s, "backend": self.backend, "safety": self.safety.to_dict(),
                "observation_layout": [e["name"] for e in spec["observation"]["layout"]],
                "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


__all__ = ["BACKENDS", "DriverError", "EpisodeResult", "Intervention", "Runner"]
