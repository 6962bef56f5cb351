"""Rollouts made from what each runner has (see `door_rl.sim.video`): the scripted expert in
`DoorScene` (`scene_snapshot` as its `render_fn`, `rollout_from_scene_frames`), the stand-in robot
(`StandInRecorder`, `rollout_from_standin`) and one world of an MJX evaluation
(`rollout_from_mjx_states`).

Layer: sim (plain MuJoCo on the CPU). May import door_rl.robot, door_rl.expert, door_rl.deploy,
door_rl.validation, mujoco, numpy and PIL; no jax of its own, nothing of the MJX tasks.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Sequence

import mujoco
import numpy as np

from door_rl.expert.plan import PHASES, ExpertConfig
from door_rl.robot import assets, door
from door_rl.robot.scene_model import SceneIds
from door_rl.sim.video.rollout import Rollout, Snapshot, state_phase
from door_rl.validation import check_int


def _door_params_from_dict(params: dict) -> door.DoorParams:
    """`DoorParams` from the MJX env's per-world `info["door_params"]`-like dict (numbers or 0-d arrays)."""
    f = lambda k: float(np.asarray(params[k]))
    missing = [k for k in ("right_hinged", "handle_height_m", "door_width_m", "door_damping", "handle_stiffness")
               if k not in params]
    if missing:
        raise ValueError(f"door params dict lacks {missing}; it needs right_hinged, handle_height_m, door_width_m, "
                         f"door_damping and handle_stiffness (the env's info['door_params'])")
    return door.DoorParams(hinge_side="right" if f("right_hinged") > 0.5 else "left",
                           handle_height_m=f("handle_height_m"), door_width_m=f("door_width_m"),
                           door_damping=f("door_damping"), handle_stiffness=f("handle_stiffness"))


@functools.cache
def _plain_model(mobile_base: bool) -> mujoco.MjModel:
    """The physics model (`assets.build_model(mobile_base)`), for its sizes and ids (never modified)."""
    return assets.build_model(mobile_base)


@functools.cache
def _plain_ids(mobile_base: bool) -> SceneIds:
    return SceneIds.from_model(_plain_model(mobile_base))


def _mobile_from_nq(nq: int) -> bool:
    sizes = {mobile: _plain_model(mobile).nq for mobile in (False, True)}
    for mobile, n in sizes.items():
        if n == nq:
            return mobile
    raise ValueError(f"qpos has {nq} entries; the scene's has {sizes[False]} (base welded) or {sizes[True]} (mobile)")


# ----------------------------------------------------------------------------- adapters
def scene_snapshot(scene, phase: str | None = None, text: Sequence[str] = ()) -> Snapshot:
    """A snapshot of a `door_rl.sim.DoorScene` now: a `render_fn` for `run_scripted_opening`,
    which then collects snapshots in `EpisodeSummary.frames` instead of images."""
    d, ids = scene.data, scene.ids
    return Snapshot(qpos=d.qpos.copy(), mocap_pos=d.mocap_pos[ids.door_mocap].copy(),
                    mocap_quat=d.mocap_quat[ids.door_mocap].copy(), door_params=scene.door_params,
                    time_s=float(d.time), phase=phase, text=tuple(text))


def expert_phase(t: float, config: ExpertConfig = ExpertConfig()) -> str:
    """The scripted expert's plan phase at time `t` [s] of its episode (door_rl.expert.plan.PHASES)."""
    for name, end in zip(PHASES, config.phase_ends_s):
        if t < end:
            return name
    return PHASES[-1]


def rollout_from_scene_frames(frames: Sequence[Snapshot], config: ExpertConfig = ExpertConfig(),
                              target_angle_rad: float = math.radians(60.0),
                              title: Sequence[str] = ("scripted expert",), mobile_base: bool | None = None) -> Rollout:
    """A rollout of the scripted expert's snapshots (`run_scripted_opening(..., render_fn=scene_snapshot)`'s
    `summary.frames`): each labelled with the plan's phase at its time, the time, and whether
    the door is past `target_angle_rad` (the episode's success test)."""
    frames = list(frames)
    if not frames:
        raise ValueError("rollout_from_scene_frames needs at least one snapshot")
    if not all(isinstance(f, Snapshot) for f in frames):
        raise ValueError("rollout_from_scene_frames takes Snapshots: run the episode with render_fn=video.scene_snapshot")
    mobile = _mobile_from_nq(len(frames[0].qpos)) if mobile_base is None else bool(mobile_base)
    door_q = _plain_ids(mobile).door_qpos
    times = np.array([f.time_s for f in frames])
    dt = float(np.median(np.diff(times))) if len(frames) > 1 else config.control_dt
    opened = False
    out = []
    for f in frames:
        opened |= bool(f.qpos[door_q] >= target_angle_rad)
        text = (f"t = {f.time_s:5.2f} s",
                f"door past {math.degrees(target_angle_rad):.0f} deg: {'yes' if opened else 'no'}")
        out.append(dataclasses.replace(f, phase=f.phase or expert_phase(f.time_s, config), text=text + tuple(f.text)))
    return Rollout(out, mobile_base=mobile, frame_dt_s=dt, title=tuple(title))


class StandInRecorder:
    """A `door_rl.sim.standin.StandInDriver` for the runner that keeps a snapshot of the robot's
    true state after every `every`-th control period it runs (`send` / `hold`), and one at the
    start of each episode (at the first `read`, `send` or `hold` after a reset).

    Pass it to the runner in the driver's place (`Runner(policy, recorder, clock=driver.clock,
    sleep=driver.sleep)`); everything else (`reset`, `status`, ...) is the driver's.
    `episodes` holds one list of snapshots per episode met, in order; snapshots carry the step,
    the distance to the handle and the success so far. `rollout_from_standin` makes a rollout of
    one episode's. (It replaces the command line's `_FilmedDriver`, which rendered as it went.)
    """

    def __init__(self, driver, every: int = 1):
        check_int("StandInRecorder every", every, 1, 10_000)
        self.driver, self.every = driver, every
        self.episodes: list[list[Snapshot]] = []
        self._episode = None
        self._periods = 0

    def __getattr__(self, name):  # reset, status, clock, sleep, model, data, episode, config, ...
        if name == "driver":  # not set yet (copy / unpickle): no recursion
            raise AttributeError(name)
        return getattr(self.driver, name)

    def _start_if_new(self) -> bool:
        if self._episode is self.driver.episode:
            return False
        self._episode, self._periods = self.driver.episode, 0
        self.episodes.append([])
        self.snapshot()
        return True

    def snapshot(self) -> Snapshot:
        """Records the driver's present state in the current episode's list (and returns it)."""
        drv = self.driver
        if self._episode is not drv.episode:
            return self._start_if_new() and self.episodes[-1][-1]
        d, ids = drv.data, drv.ids
        st = drv.status()
        text = (f"step {st['steps']}", f"distance to handle {100 * st['distance_m']:.1f} cm",
                f"success: {'yes' if st['success'] else 'no'}")
        snap = Snapshot(qpos=d.qpos.copy(), mocap_pos=d.mocap_pos[ids.door_mocap].copy(),
                        mocap_quat=d.mocap_quat[ids.door_mocap].copy(), door_params=drv.episode.door_params,
                        time_s=float(d.time), phase=state_phase(drv.model, d, ids), text=text)
        self.episodes[-1].append(snap)
        return snap

    def read(self):
        self._start_if_new()
        return self.driver.read()

    def _after_period(self):
        self._periods += 1
        if self._periods % self.every == 0:
            self.snapshot()

    def send(self, command):
        self._start_if_new()
        self.driver.send(command)
        self._after_period()

    def hold(self):
        self._start_if_new()
        self.driver.hold()
        self._after_period()

    def stop(self):
        self.driver.stop()


def rollout_from_standin(recorder, episode: int = -1, title: Sequence[str] = ()) -> Rollout:
    """A rollout of a stand-in episode: a `StandInRecorder`'s snapshots of its `episode`-th episode
    (in the order met; default the last), or a bare `StandInDriver`'s present state (one frame).

    `title`: lines on every frame; default the stand-in's task.
    """
    if isinstance(recorder, StandInRecorder):
        driver = recorder.driver
        if not recorder.episodes:
            raise ValueError("the StandInRecorder has recorded nothing yet: run an episode through it first")
        if not -len(recorder.episodes) <= episode < len(recorder.episodes):
            raise ValueError(f"the StandInRecorder has {len(recorder.episodes)} episode(s), not an episode {episode}")
        frames = recorder.episodes[episode]
        dt = driver.config.control_dt_s * recorder.every
    elif hasattr(recorder, "episode") and hasattr(recorder, "data") and hasattr(recorder, "config"):
        driver = recorder
        frames = [StandInRecorder(driver).snapshot()]
        dt = driver.config.control_dt_s
    else:
        raise ValueError(f"rollout_from_standin takes a StandInRecorder or a StandInDriver, got {type(recorder).__name__}")
    title = tuple(title) or (f"stand-in {driver.config.task}",)
    return Rollout(frames, mobile_base=driver.config.mobile_base, frame_dt_s=dt, title=title)


def rollout_from_mjx_states(qpos, door_params: dict, mocap_pos, mocap_quat, dt_s: float,
                            text: Sequence[Sequence[str]] | None = None, phases: Sequence[str] | None = None,
                            title: Sequence[str] = (), mobile_base: bool | None = None) -> Rollout:
    """A rollout of one MJX world: `qpos` [T, nq] (numpy), the world's door (`info["door_params"]`-like:
    right_hinged, handle_height_m, door_width_m, door_damping, handle_stiffness), the door's mocap
    pose ([3] and [4], or per frame [T, 3] and [T, 4]), `dt_s` between frames.

    The render model gets the door as the env builds it (`door.door_model_fields` via
    `apply_door_params`, the same writes `DoorEnv._world_model` makes) and the door frame at the
    mocap pose (the env writes that pose into both the data's mocap and the model). `text`:
    per-frame lines; `phases`: per-frame phases (default: read from each state). `mobile_base`:
    inferred from nq where not given.
    """
    qpos = np.asarray(qpos, np.float64)
    if qpos.ndim != 2 or len(qpos) == 0:
        raise ValueError(f"qpos must be [T, nq] with T >= 1, got shape {qpos.shape}")
    T = len(qpos)
    mobile = _mobile_from_nq(qpos.shape[1]) if mobile_base is None else bool(mobile_base)
    pos = np.broadcast_to(np.asarray(mocap_pos, np.float64).reshape(-1, 3), (T, 3))
    quat = np.broadcast_to(np.asarray(mocap_quat, np.float64).reshape(-1, 4), (T, 4))
    params = _door_params_from_dict(door_params)
    if text is not None and len(text) != T:
        raise ValueError(f"text has {len(text)} entries for {T} frames")
    if phases is not None and len(phases) != T:
        raise ValueError(f"phases has {len(phases)} entries for {T} frames")
    frames = [Snapshot(qpos=qpos[t].copy(), mocap_pos=pos[t].copy(), mocap_quat=quat[t].copy(), door_params=params,
                       time_s=t * float(dt_s), phase=None if phases is None else phases[t],
                       text=() if text is None else tuple(text[t]))
              for t in range(T)]
    return Rollout(frames, mobile_base=mobile, frame_dt_s=float(dt_s), title=tuple(title))

__all__ = ["StandInRecorder", "expert_phase", "rollout_from_mjx_states", "rollout_from_scene_frames",
           "rollout_from_standin", "scene_snapshot"]
