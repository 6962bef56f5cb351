"""Videos of any rollout: one renderer for the scripted expert, the stand-in robot and MJX evaluations.

A rollout (`Rollout`) is a list of physics snapshots (`Snapshot`: qpos of the plain model, the
door's `DoorParams` and the door's mocap pose, plus per-frame labels) and how far apart in
simulated time they are. `render_rollout(rollout, path)` draws it and writes an MP4 (imageio
with imageio-ffmpeg, where both import) or a GIF (Pillow), and returns the path written.

What a frame shows: a render-only copy of the physics model (`RenderScene`), built with
`mujoco.MjSpec` from the same MJCF as `door_rl.robot.assets.build_model(mobile_base)`, so its
joints, bodies and qpos are the physics model's; only decorations are added, all of them geoms
with contype = conaffinity = 0 on the world body, lights, textures and materials: a checker floor,
the door's wall continued to a closed room (side walls, a back wall, a lintel over the door
frame), a second room seen through the open door, three lights, a sky, and an offscreen buffer
as large as the video. The door's walls move with the door (a mocap body), so the decorations are
placed from the door's pose and parameters, once per episode. The camera is fixed for an episode
(it never follows the robot; `CameraPlacement`): in front of the door, turned 30 deg toward the
hinge side (mirrored with the door, so left- and right-hinged doors look alike) and 38 deg down,
its look-at point and distance fitted so that the door frame, the panel through its whole swing
and the robot in every frame of the episode stay in the picture. Under the picture a caption bar
carries the phase, the door angle and the frame's own text (step, distance, success, ...); the
rollout's title (task, policy) sits small at the picture's top left (PIL).

Adapters make rollouts from what each runner has:
- the scripted expert in `DoorScene`: `scene_snapshot` is a `render_fn` for
  `run_scripted_opening` (it returns a snapshot instead of an image), and
  `rollout_from_scene_frames(summary.frames)` labels them with the expert's plan phases;
- the stand-in robot: `StandInRecorder(driver)` wraps a `StandInDriver` for the runner and keeps
  a snapshot after every send / hold; `rollout_from_standin(recorder)` (or a bare driver: its
  present state, one frame);
- an MJX evaluation: `rollout_from_mjx_states(qpos [T, nq], door_params dict, mocap_pos,
  mocap_quat)` with numpy arrays of one world (door_rl.training.video_eval collects them).

OpenGL: MuJoCo picks its backend when first imported (MUJOCO_GL; the command line sets "egl" on a
headless Linux machine). Where MUJOCO_GL is unset and there is no display, this module makes an
EGL context itself rather than try GLFW. When no context can be made, `RenderUnavailable` says
why; the failure is remembered and never retried in the process (after one failed context MuJoCo
aborts the process on the next attempt).

Layer: sim (plain MuJoCo on the CPU). May import door_rl.robot, door_rl.expert, door_rl.deploy,
door_rl.validation, mujoco, numpy and PIL; no jax of its own, nothing of the MJX tasks.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
import warnings
from pathlib import Path
from typing import Callable, Iterable, Sequence

import mujoco
import numpy as np

from door_rl.expert.plan import PHASES, ExpertConfig
from door_rl.robot import assets, door
from door_rl.robot.scene_model import BASE_JOINTS, SceneIds
from door_rl.validation import check_int

DEFAULT_WIDTH, DEFAULT_HEIGHT = 640, 480
MAX_FPS = 25.0  # real-time videos are thinned to at most this many frames per second
# The phases `state_phase` reads from a physics state (the expert's own are door_rl.expert.plan.PHASES).
STATE_PHASES = ("reach", "approach", "grasp", "turn", "swing")


class RenderUnavailable(RuntimeError):
    """No OpenGL context could be made here (a headless machine without EGL or OSMesa); the message says why."""


# ----------------------------------------------------------------------------- rollouts
@dataclasses.dataclass(frozen=True)
class Snapshot:
    """One frame's physics state and labels.

    Attributes:
      qpos: [nq] joint positions of the plain model (`assets.build_model(mobile_base)`).
      mocap_pos, mocap_quat: [3], [4] the door frame's mocap pose (world; quaternion w, x, y, z).
      door_params: the door (applied to the render model with `door.apply_door_params`).
      time_s: simulated time of the state [s] (NaN: unknown; the frame's index sets its time).
      phase: what the frame is labelled with; None: read from the state (`state_phase`).
      text: further items of the frame's caption (step, distance, success, ...).
    """

    qpos: np.ndarray
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray
    door_params: door.DoorParams
    time_s: float = float("nan")
    phase: str | None = None
    text: tuple[str, ...] = ()


@dataclasses.dataclass
class Rollout:
    """A sequence of snapshots of one model (base mobile or welded), `frame_dt_s` simulated seconds apart.

    `title`: lines written on every frame, small, at the picture's top left (task, policy, ...).
    """

    frames: list[Snapshot]
    mobile_base: bool
    frame_dt_s: float
    title: tuple[str, ...] = ()

    def __post_init__(self):
        self.frames = list(self.frames)
        self.title = (self.title,) if isinstance(self.title, str) else tuple(self.title)
        if not (self.frame_dt_s > 0 and math.isfinite(self.frame_dt_s)):
            raise ValueError(f"Rollout.frame_dt_s must be a positive number of seconds, got {self.frame_dt_s!r}")
        sizes = {np.shape(f.qpos) for f in self.frames}
        if len(sizes) > 1:
            raise ValueError(f"Rollout frames have qpos of different shapes: {sorted(sizes)}")

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def fps(self) -> float:
        """Frames per simulated second (real-time playback)."""
        return 1.0 / self.frame_dt_s


# Whether this process already said that MP4s fall back to GIFs (render_rollout).
_gif_fallback_said = False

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


# ----------------------------------------------------------------------------- the phase of a state
def state_phase(model: mujoco.MjModel, data: mujoco.MjData, ids: SceneIds | None = None) -> str:
    """What the robot is doing, read from a physics state (positions computed): one of `STATE_PHASES`.

    swing: the door open past 3 deg; turn: the handle turned past 12 deg (a grasp alone presses
    it a few); grasp: the grasp point within 2.5 cm of the handle's with the fingers closed on
    the lever; approach: within 6 cm; reach: farther.
    """
    ids = ids if ids is not None else SceneIds.from_model(model)
    if data.qpos[ids.door_qpos] > math.radians(3.0):
        return "swing"
    if data.qpos[ids.handle_qpos] > math.radians(12.0):
        return "turn"
    dist = float(np.linalg.norm(data.site_xpos[ids.grasp_site] - data.site_xpos[ids.handle_grasp_site]))
    lever_r = float(model.geom_size[ids.lever_geom, 0])
    if dist < 0.025 and data.qpos[ids.finger_qpos[0]] < lever_r + 0.004:
        return "grasp"
    return "approach" if dist < 0.06 else "reach"


# ----------------------------------------------------------------------------- the render scene
@dataclasses.dataclass(frozen=True)
class RenderOptions:
    """Image quality. Shadows (one shadow-casting light) and multisampling cost most on a
    software renderer (Mesa llvmpipe): 640x480 took ~20 ms a frame with a 1024 shadow map and no
    multisampling, ~50 ms with 4x multisampling, ~90 ms with MuJoCo's default 4096 map."""

    shadows: bool = True
    shadow_size: int = 1024
    multisample: int = 0
    font_px: int | None = None  # caption font size; default height / 28


_WALL_RGBA = (0.9, 0.9, 0.88, 1.0)  # xml/door.xml's walls: the continued wall matches them
_ROOM_RGBA = (0.80, 0.83, 0.86, 1.0)
_FAR_RGBA = (0.70, 0.78, 0.86, 1.0)
_WALL_X = (-0.12, 0.0)  # the door's walls span this in the door frame (door.xml: pos -0.06, half 0.06)
_WALL_TOP_M = 2.6
# Door-frame extents of the door's own walls (xml/door.xml, the nominal left-hinged door; the
# latch side moves with the width, as door.DoorLayout shifts wall_latch_side).
_HINGE_WALL_END_Y = -1.285
_LATCH_WALL_END_Y = 2.135
_HEADER_TOP_Z = 2.1
_POST_OUTER_Y = (-0.085, 0.935)
# The room in the door's frame: the hinge-side wall, the latch-side wall's distance past the door's
# wall, the back wall. The fitted camera stands inside for any robot that stays near its door; a
# wall it stands behind is made transparent (`RenderScene._camera`).
_ROOM_HINGE_Y = -5.0
_ROOM_LATCH_MARGIN = 3.5
_ROOM_DEPTH = 7.0


@dataclasses.dataclass(frozen=True)
class CameraPlacement:
    """How the fixed camera looks at the scene, in the door's frame (x: the door's outward normal,
    toward the robot; u: along the closed panel from the hinge toward the latch edge, mirrored
    with the door, so one placement suits left- and right-hinged doors; z up).

    The camera looks down at `elevation_deg` from a heading `hinge_side_deg` off the door's
    normal toward the hinge side; its look-at point and distance are then fitted so that
    everything to be seen stays in the picture (`margin` of it free at the edges): the door frame,
    the panel in every frame (so its whole swing), and the robot in every frame. Why the hinge
    side: the panel opens toward the robot, and the robot keeps to the panel's front face as it
    swings, ending in front of the hinge-side wall; seen from the hinge side the panel's front
    face, the handle and the arm stay in view through the whole swing and the panel never comes
    between the camera and the robot (from the latch side it would, and is seen edge-on).
    """

    hinge_side_deg: float = 30.0
    elevation_deg: float = -38.0
    fovy_deg: float = 45.0
    margin: float = 0.06
    min_distance_m: float = 1.5


def _yaw_of(quat) -> float:
    w, x, y, z = (float(v) for v in quat)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def fit_camera(points: np.ndarray, forward: np.ndarray, fovy_deg: float, aspect: float, margin: float = 0.06,
               min_distance_m: float = 0.5) -> tuple[np.ndarray, float]:
    """(look-at point, distance) of a camera looking along `forward` whose picture (vertical field
    of view `fovy_deg`, width / height `aspect`) holds all `points` [n, 3] inside `margin` of its edges."""
    f = np.asarray(forward, np.float64) / np.linalg.norm(forward)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    up = np.cross(r, f)
    ty = math.tan(math.radians(fovy_deg) / 2.0) * (1.0 - margin)
    tx = ty * aspect
    pts = np.asarray(points, np.float64)
    c = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    for _ in range(6):
        rel = pts - c
        a, b, e = rel @ r, rel @ up, rel @ f
        d = max(float(np.max(np.abs(a) / tx - e)), float(np.max(np.abs(b) / ty - e)), min_distance_m)
        x, y = a / (d + e), b / (d + e)
        c = c + d * (r * 0.5 * (x.max() + x.min()) + up * 0.5 * (y.max() + y.min()))
    rel = pts - c
    a, b, e = rel @ r, rel @ up, rel @ f
    d = max(float(np.max(np.abs(a) / tx - e)), float(np.max(np.abs(b) / ty - e)), min_distance_m)
    return c, d


class RenderScene:
    """The render-only model for one door and door pose, its data, and the camera fixed for the
    snapshots `snaps` (an episode of one door).

    Built from the same MJCF as `assets.build_model(mobile_base)` (base joints removed unless
    mobile), plus decorations placed from the door's pose and width (see the module's docstring).
    `set_state(snapshot)` puts a snapshot's qpos, door and mocap pose into the data.
    """

    def __init__(self, snaps: Sequence[Snapshot], mobile_base: bool, width: int = DEFAULT_WIDTH,
                 height: int = DEFAULT_HEIGHT, options: RenderOptions = RenderOptions(),
                 camera: CameraPlacement = CameraPlacement()):
        snaps = [snaps] if isinstance(snaps, Snapshot) else list(snaps)
        first = snaps[0]
        self.mobile_base, self.width, self.height, self.options = bool(mobile_base), width, height, options
        self.door_params = first.door_params
        self.door_pos = np.asarray(first.mocap_pos, np.float64).copy()
        self.door_quat = np.asarray(first.mocap_quat, np.float64).copy()
        self.model = self._spec().compile()
        self.ids = SceneIds.from_model(self.model)
        self.layout = door.DoorLayout.from_model(self.model)
        door.apply_door_params(self.model, self.layout, self.door_params)
        self._applied = self.door_params
        self.data = mujoco.MjData(self.model)
        if len(first.qpos) != self.model.nq:
            raise ValueError(f"snapshot qpos has {len(first.qpos)} entries; the model with the base "
                             f"{'mobile' if mobile_base else 'welded'} has {self.model.nq}")
        self.camera = self._camera(camera, snaps)
        self.set_state(first)

    # -- the model copy
    def _spec(self) -> mujoco.MjSpec:
        spec = mujoco.MjSpec.from_file(str(assets.xml_path(assets.SCENE_XML)))
        if not self.mobile_base:  # as assets.build_model(False)
            for name in BASE_JOINTS:
                spec.delete(spec.joint(name))
                spec.delete(spec.actuator(name))
        g = spec.visual.global_
        g.offwidth, g.offheight = max(g.offwidth, self.width), max(g.offheight, self.height)
        spec.visual.quality.shadowsize = int(self.options.shadow_size)
        spec.visual.quality.offsamples = int(self.options.multisample)
        spec.visual.headlight.ambient = [0.32, 0.32, 0.32]
        spec.visual.headlight.diffuse = [0.38, 0.38, 0.38]
        spec.visual.headlight.specular = [0.05, 0.05, 0.05]
        spec.add_texture(name="video_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.62, 0.74, 0.9], rgb2=[0.15, 0.18, 0.25],
                         width=256, height=256)
        spec.add_texture(name="video_floor", type=mujoco.mjtTexture.mjTEXTURE_2D,
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, rgb1=[0.6, 0.58, 0.54], rgb2=[0.53, 0.51, 0.47],
                         mark=mujoco.mjtMark.mjMARK_EDGE, markrgb=[0.46, 0.44, 0.41], width=256, height=256)
        floor_mat = spec.add_material(name="video_floor", texrepeat=[24, 24], reflectance=0.05)
        floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "video_floor"
        floor = spec.geom("floor")  # contype = conaffinity = 0 already: a picture only
        floor.material, floor.rgba = "video_floor", [1.0, 1.0, 1.0, 1.0]
        floor.size = [12.0, 12.0, 0.1]  # 24 m square, the texture (2 x 2 squares) 24 times: 0.5 m squares

        # Decorations in the door's frame, mirrored (y -> -y) with the door.
        s = -1.0 if self.door_params.hinge_side == "right" else 1.0
        dw = self.door_params.door_width_m - door.NOMINAL_WIDTH_M
        yaw = _yaw_of(self.door_quat)
        c, sn = math.cos(yaw), math.sin(yaw)
        quat = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        to_world = lambda x, y: (self.door_pos[0] + c * x - sn * s * y, self.door_pos[1] + sn * x + c * s * y)

        def box(name, x, y, z, rgba):
            """A box spanning [x0, x1] x [y0, y1] x [z0, z1] of the (left-hinged) door frame."""
            wx, wy = to_world(0.5 * (x[0] + x[1]), 0.5 * (y[0] + y[1]))
            half = [0.5 * abs(x[1] - x[0]), 0.5 * abs(y[1] - y[0]), 0.5 * abs(z[1] - z[0])]
            spec.worldbody.add_geom(name=f"video_{name}", type=mujoco.mjtGeom.mjGEOM_BOX, size=half,
                                    pos=[wx, wy, self.door_pos[2] + 0.5 * (z[0] + z[1])], quat=quat, rgba=list(rgba),
                                    contype=0, conaffinity=0)

        latch_end = _LATCH_WALL_END_Y + dw
        hinge_room, latch_room, depth, far = _ROOM_HINGE_Y, latch_end + _ROOM_LATCH_MARGIN, _ROOM_DEPTH, -2.6
        top = _WALL_TOP_M
        box("lintel", _WALL_X, (_POST_OUTER_Y[0], _POST_OUTER_Y[1] + dw), (_HEADER_TOP_Z, top), _WALL_RGBA)
        box("wall_hinge_ext", _WALL_X, (hinge_room, _HINGE_WALL_END_Y), (0.0, top), _WALL_RGBA)
        box("wall_latch_ext", _WALL_X, (latch_end, latch_room), (0.0, top), _WALL_RGBA)
        box("room_hinge_side", (0.0, depth), (hinge_room - 0.12, hinge_room), (0.0, top), _ROOM_RGBA)
        box("room_latch_side", (0.0, depth), (latch_room, latch_room + 0.12), (0.0, top), _ROOM_RGBA)
        box("room_back", (depth, depth + 0.12), (hinge_room - 0.12, latch_room + 0.12), (0.0, top), _ROOM_RGBA)
        box("far_back", (far - 0.12, far), (-2.0, 3.0 + dw), (0.0, top), _FAR_RGBA)
        box("far_hinge_side", (far, _WALL_X[0]), (-2.12, -2.0), (0.0, top), _FAR_RGBA)
        box("far_latch_side", (far, _WALL_X[0]), (3.0 + dw, 3.12 + dw), (0.0, top), _FAR_RGBA)

        def light(name, x, y, z, tx, ty, tz, diffuse):
            px, py = to_world(x, y)
            qx, qy = to_world(tx, ty)
            d = np.array([qx - px, qy - py, tz - z])
            spec.worldbody.add_light(name=f"video_{name}", pos=[px, py, z], dir=list(d / np.linalg.norm(d)),
                                     type=mujoco.mjtLightType.mjLIGHT_SPOT, cutoff=70.0, exponent=2.0,
                                     diffuse=list(diffuse), specular=[0.1, 0.1, 0.1], castshadow=False)

        light("key", 2.6, -0.6, 2.5, 0.4, 0.4, 0.8, (0.45, 0.45, 0.42))
        light("fill", 1.6, 2.6 + dw, 2.3, 0.5, 0.4, 0.8, (0.2, 0.21, 0.24))
        light("far", far + 0.6, 0.4, 2.4, -0.2, 0.4, 0.3, (0.3, 0.32, 0.36))
        if not self.options.shadows:
            for lt in spec.lights:
                lt.castshadow = False
        return spec

    # -- the fixed camera
    def _door_axes(self):
        """World door-frame origin, outward normal and hinge-to-latch direction (mirrored with the door)."""
        yaw = _yaw_of(self.door_quat)
        ex = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        ey = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        s = -1.0 if self.door_params.hinge_side == "right" else 1.0
        return self.door_pos.copy(), ex, s * ey

    def _framed_points(self, snaps: Sequence[Snapshot]) -> np.ndarray:
        """World points the camera keeps in view: the door frame, the panel's corners and the robot's
        geoms (their bounding spheres) in every snapshot (at most 60 of them)."""
        m, d, ids = self.model, self.data, self.ids
        origin, ex, u = self._door_axes()
        W = self.door_params.door_width_m
        pts = [origin + b * u + np.array([0.0, 0.0, h]) for b in (-0.1, W + 0.1) for h in (0.0, _HEADER_TOP_Z + 0.1)]
        panel = ids.panel_geom
        corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], np.float64)
        robot_root = int(m.body_rootid[m.body("link1").id])
        robot_geoms = np.nonzero(m.body_rootid[m.geom_bodyid] == robot_root)[0]
        sphere = np.concatenate([np.eye(3), -np.eye(3)])  # 6 points on each geom's bounding sphere
        step = max(1, len(snaps) // 60)
        for snap in list(snaps[::step]) + [snaps[-1]]:
            self.set_state(snap)
            rot = d.geom_xmat[panel].reshape(3, 3)
            pts.extend(d.geom_xpos[panel] + (corners * m.geom_size[panel]) @ rot.T)
            for g in robot_geoms:
                pts.extend(d.geom_xpos[g] + m.geom_rbound[g] * sphere)
        return np.array(pts)

    def _camera(self, place: CameraPlacement, snaps: Sequence[Snapshot]) -> mujoco.MjvCamera:
        _, ex, u = self._door_axes()
        h = math.radians(place.hinge_side_deg)
        # Looking at the door: against its normal, turned so the camera stands on the hinge side.
        back = math.cos(h) * ex - math.sin(h) * u  # from the scene toward the camera, horizontally
        el = math.radians(place.elevation_deg)
        forward = -math.cos(el) * back + math.sin(el) * np.array([0.0, 0.0, 1.0])
        self.model.vis.global_.fovy = place.fovy_deg
        target, dist = fit_camera(self._framed_points(snaps), forward, place.fovy_deg, self.width / self.height,
                                  place.margin, place.min_distance_m)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = target
        cam.distance = dist
        cam.azimuth = math.degrees(math.atan2(forward[1], forward[0]))
        cam.elevation = place.elevation_deg
        self.eye = target - dist * forward
        origin, ex, u = self._door_axes()
        eye_x, eye_u = float((self.eye - origin) @ ex), float((self.eye - origin) @ u)
        latch_room = _LATCH_WALL_END_Y + self.door_params.door_width_m - door.NOMINAL_WIDTH_M + _ROOM_LATCH_MARGIN
        for name, behind in (("room_back", eye_x > _ROOM_DEPTH), ("room_hinge_side", eye_u < _ROOM_HINGE_Y),
                             ("room_latch_side", eye_u > latch_room)):
            if behind:  # the camera stands outside the room: that wall would hide everything
                self.model.geom_rgba[self.model.geom(f"video_{name}").id, 3] = 0.0
        return cam

    # -- state
    def matches(self, snap: Snapshot, mobile_base: bool) -> bool:
        """Whether `snap` is of this scene's door and door pose (else a new scene is built)."""
        return (bool(mobile_base) == self.mobile_base and snap.door_params == self.door_params
                and np.allclose(snap.mocap_pos, self.door_pos, atol=1e-6)
                and np.allclose(snap.mocap_quat, self.door_quat, atol=1e-6))

    def set_state(self, snap: Snapshot) -> None:
        m, d = self.model, self.data
        if snap.door_params != self._applied:
            door.apply_door_params(m, self.layout, snap.door_params)
            self._applied = snap.door_params
        d.qpos[:] = snap.qpos
        d.qvel[:] = 0.0
        d.mocap_pos[self.ids.door_mocap] = snap.mocap_pos
        d.mocap_quat[self.ids.door_mocap] = snap.mocap_quat
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)

    @property
    def door_angle_rad(self) -> float:
        return float(self.data.qpos[self.ids.door_qpos])


# ----------------------------------------------------------------------------- OpenGL
_GL_FAILURE: str | None = None  # why the process could not make a context (never retried)


def _backend() -> str:
    """The OpenGL backend a context will be made with, in words."""
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    headless = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if not chosen and headless and sys.platform.startswith("linux"):
        return "egl (MUJOCO_GL unset, no display)"
    return f"MUJOCO_GL={chosen or '(unset)'}"


def _context_class():
    """The GLContext class to use: MUJOCO_GL's (MuJoCo's choice when it was imported), or EGL where
    MUJOCO_GL is unset and there is no display (MuJoCo would try GLFW, which needs one)."""
    if _backend().startswith("egl (MUJOCO_GL unset"):
        from mujoco.egl import GLContext

        return GLContext
    if not hasattr(mujoco, "GLContext"):  # MUJOCO_GL=disable (or a backend that failed to import)
        raise RuntimeError("MuJoCo was imported with rendering disabled (MUJOCO_GL)")
    return mujoco.GLContext


class _Offscreen:
    """An OpenGL context with MuJoCo's offscreen buffer, for one model at a time."""

    def __init__(self, width: int, height: int):
        global _GL_FAILURE
        if _GL_FAILURE is not None:
            raise RenderUnavailable(_GL_FAILURE)
        self.width, self.height = width, height
        self._gl = self._con = None
        backend = _backend()
        try:
            self._gl = _context_class()(width, height)
            self._gl.make_current()
            probe = mujoco.MjModel.from_xml_string(
                f'<mujoco><visual><global offwidth="{width}" offheight="{height}"/></visual></mujoco>')
            self._con = mujoco.MjrContext(probe, mujoco.mjtFontScale.mjFONTSCALE_100)
        except Exception as err:  # noqa: BLE001 (which error depends on the backend)
            reason = str(err).splitlines()[0].rstrip(". ") if str(err) else ""
            _GL_FAILURE = (f"no OpenGL context could be made for rendering ({backend}): {type(err).__name__}: "
                           f"{reason}. On a headless Linux machine set "
                           f"MUJOCO_GL=egl (or osmesa) before MuJoCo is imported, with libEGL (or OSMesa) installed.")
            raise RenderUnavailable(_GL_FAILURE) from err
        self._model = None
        self._scn = self._opt = self._pert = None

    def use(self, model: mujoco.MjModel) -> None:
        if model is self._model:
            return
        self._gl.make_current()
        self._con.free()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scn = mujoco.MjvScene(model, maxgeom=2000)
        self._opt, self._pert = mujoco.MjvOption(), mujoco.MjvPerturb()
        self._model = model

    def render(self, model, data, camera, width: int, height: int, shadows: bool = True) -> np.ndarray:
        """[height, width, 3] uint8 of the scene (at most the context's size)."""
        self.use(model)
        self._gl.make_current()
        mujoco.mjv_updateScene(model, data, self._opt, self._pert, camera, mujoco.mjtCatBit.mjCAT_ALL, self._scn)
        self._scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(shadows)
        self._scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        rect = mujoco.MjrRect(0, 0, width, height)
        rgb = np.empty((height, width, 3), np.uint8)
        mujoco.mjr_render(rect, self._scn, self._con)
        mujoco.mjr_readPixels(rgb, None, rect, self._con)
        return np.flipud(rgb).copy()

    def close(self) -> None:
        if self._gl is not None:
            try:
                self._gl.make_current()
                if self._con is not None:
                    self._con.free()
                self._gl.free()
            except Exception:  # noqa: BLE001 (closing at exit)
                pass
            self._gl = self._con = None


def gl_unavailable_reason(width: int = 64, height: int = 48) -> str | None:
    """None where an OpenGL context can be made here, else why not (tried once per process)."""
    try:
        _Offscreen(width, height).close()
    except RenderUnavailable as err:
        return str(err)
    return None


# ----------------------------------------------------------------------------- labels
_BAR_RGB = (24, 26, 30)


def _font(px: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=px)
    except TypeError:  # Pillow < 10.1: the fixed bitmap font
        return ImageFont.load_default()


def font_px(height: int, options: "RenderOptions | None" = None) -> int:
    """The caption's font size for frames `height` pixels tall."""
    return (options.font_px if options is not None and options.font_px else None) or max(11, height // 28)


def caption_height(height: int, options: "RenderOptions | None" = None) -> int:
    """Height [px] of the caption bar under the picture: two rows of text."""
    px = font_px(height, options)
    return int(round(2 * 1.3 * px + 0.9 * px))


def _flow(draw, items: Sequence[str], font, width: int, rows: int, sep: str = "    ") -> list[str]:
    """`items` laid out in at most `rows` rows of at most `width` pixels (an item that does not fit is cut with ...)."""
    out: list[str] = []
    for item in items:
        if out and draw.textlength(out[-1] + sep + item, font=font) <= width:
            out[-1] = out[-1] + sep + item
        elif len(out) < rows:
            out.append(item)
        else:
            out[-1] = out[-1] + sep + item
    for i, row in enumerate(out):
        while draw.textlength(row, font=font) > width and len(row) > 4:
            row = row[:-4] + "..."
        out[i] = row
    return out


def compose_frame(picture: np.ndarray, height: int, title: Sequence[str] = (), caption: Sequence[str] = (),
                  font_size: int | None = None) -> np.ndarray:
    """A frame [height, W, 3] uint8: `picture` [h, W, 3] on top, a dark caption bar under it with the
    `caption` items flowed into two rows, and the `title` lines at the picture's top left on a
    translucent panel (smaller). With no title and no caption the bar is left empty."""
    from PIL import Image, ImageDraw

    h, w = picture.shape[:2]
    frame = Image.new("RGB", (w, height), _BAR_RGB)
    frame.paste(Image.fromarray(picture), (0, 0))
    title = [str(t) for t in title if str(t)]
    caption = [str(t) for t in caption if str(t)]
    if not (title or caption):
        return np.asarray(frame)
    px = font_size or max(11, height // 28)
    if caption:
        draw = ImageDraw.Draw(frame)
        font = _font(px)
        pad = px // 2
        row_h = int(round(1.3 * px))
        for i, row in enumerate(_flow(draw, caption, font, w - 2 * pad, rows=2)):
            y = h + int(0.45 * px) + i * row_h
            draw.text((pad, y), row, font=font, fill=(240, 240, 240) if i == 0 else (200, 204, 210))
    if title:
        small = max(10, (4 * px) // 5)
        font = _font(small)
        overlay = Image.new("RGBA", (w, h), (0, 0, 0, 0))
        draw = ImageDraw.Draw(overlay)
        pad, gap = small // 2, max(2, small // 5)
        boxes = [draw.textbbox((0, 0), t, font=font) for t in title]
        line_h = max(bb[3] - bb[1] for bb in boxes) + gap
        draw.rectangle([0, 0, max(bb[2] - bb[0] for bb in boxes) + 2 * pad, 2 * pad + line_h * len(title) - gap],
                       fill=(0, 0, 0, 140))
        for i, (t, bb) in enumerate(zip(title, boxes)):
            draw.text((pad, pad + i * line_h - bb[1]), t, font=font, fill=(255, 255, 255, 255))
        top = Image.alpha_composite(frame.crop((0, 0, w, h)).convert("RGBA"), overlay).convert("RGB")
        frame.paste(top, (0, 0))
    return np.asarray(frame)


def frame_labels(rollout: Rollout, snap: Snapshot, scene: "RenderScene") -> tuple[list[str], list[str]]:
    """(title, caption) of a frame: the rollout's title lines; the phase, the door angle and the frame's text."""
    phase = snap.phase or state_phase(scene.model, scene.data, scene.ids)
    return list(rollout.title), [f"phase: {phase}", f"door angle: {math.degrees(scene.door_angle_rad):5.1f} deg",
                                 *snap.text]


# ----------------------------------------------------------------------------- the renderer
def _segments(rollout: Rollout) -> list[list[Snapshot]]:
    """The rollout's runs of consecutive frames of one door and door pose."""
    out: list[list[Snapshot]] = []
    for f in rollout.frames:
        prev = out[-1][-1] if out else None
        same = (prev is not None and f.door_params == prev.door_params
                and np.allclose(f.mocap_pos, prev.mocap_pos, atol=1e-6)
                and np.allclose(f.mocap_quat, prev.mocap_quat, atol=1e-6))
        if same:
            out[-1].append(f)
        else:
            out.append([f])
    return out


class VideoRenderer:
    """Renders rollouts' frames, `width` x `height` in all: the picture on top (`height` less the
    caption bar), two rows of caption under it. One OpenGL context, a `RenderScene` per door and
    door pose met (an episode), the camera of that scene fixed and framed for the whole episode.

    Raises `RenderUnavailable` (on construction) where no OpenGL context can be made.
    """

    def __init__(self, width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT,
                 options: RenderOptions = RenderOptions(), camera: CameraPlacement = CameraPlacement()):
        check_int("VideoRenderer width", width, 32, 4096)
        check_int("VideoRenderer height", height, 32, 4096)
        self.width, self.height, self.options, self.placement = width, height, options, camera
        self.picture_height = height - caption_height(height, options)
        self._gl = _Offscreen(width, height)
        self.scene: RenderScene | None = None
        self._key = None

    def scene_for(self, snaps: Sequence[Snapshot], mobile_base: bool) -> RenderScene:
        """The scene of `snaps` (one door and door pose; the camera framed for all of them); the
        current one is kept for a single snapshot of its door, or for the same snapshots again."""
        snaps = [snaps] if isinstance(snaps, Snapshot) else list(snaps)
        key = (id(snaps[0]), id(snaps[-1]), len(snaps), bool(mobile_base))
        same = self.scene is not None and (key == self._key or (len(snaps) == 1
                                                                 and self.scene.matches(snaps[0], mobile_base)))
        if not same:
            self.scene = RenderScene(snaps, mobile_base, self.width, self.picture_height, self.options, self.placement)
            self._key = key
        return self.scene

    def sample_frames(self, rollout: Rollout, indices: Sequence[int], labels: bool = True) -> list[np.ndarray]:
        """Frames `indices` of the rollout, each in its episode's scene (as `frames` draws them)."""
        where = {}
        for segment in _segments(rollout):
            for snap in segment:
                where[id(snap)] = segment
        out = []
        for i in indices:
            snap = rollout.frames[i]
            self.scene_for(where[id(snap)], rollout.mobile_base)
            out.append(self.render_snapshot(snap, rollout.mobile_base, labels, rollout))
        return out

    def picture(self, snap: Snapshot, mobile_base: bool) -> np.ndarray:
        """The scene alone [picture_height, width, 3] uint8 for one snapshot."""
        scene = self.scene_for(snap, mobile_base)
        scene.set_state(snap)
        return self._gl.render(scene.model, scene.data, scene.camera, self.width, self.picture_height,
                               shadows=self.options.shadows)

    def render_snapshot(self, snap: Snapshot, mobile_base: bool, labels: bool = True,
                        rollout: Rollout | None = None) -> np.ndarray:
        """One frame [height, width, 3] uint8 in the current scene (a new one, framed for this snapshot
        alone, if it is of another door), with `frame_labels` (the title: `rollout`'s) written on it,
        or the caption bar left empty if `labels` is False."""
        image = self.picture(snap, mobile_base)
        if not labels:
            return compose_frame(image, self.height)
        title, caption = frame_labels(rollout if rollout is not None else Rollout([snap], mobile_base, 1.0), snap,
                                      self.scene)
        return compose_frame(image, self.height, title, caption, font_px(self.height, self.options))

    def frames(self, rollout: Rollout, every: int = 1, labels: bool = True) -> Iterable[np.ndarray]:
        """The rollout's frames (every `every`-th), labelled unless `labels` is False. Each run of
        frames of one door and door pose (an episode) gets its scene, the camera framed for all of it."""
        check_int("every", every, 1, 1_000_000)
        for segment in _segments(rollout):
            self.scene_for(segment, rollout.mobile_base)
            for snap in segment[::every]:
                yield self.render_snapshot(snap, rollout.mobile_base, labels, rollout)

    def close(self) -> None:
        self._gl.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----------------------------------------------------------------------------- writing
def mp4_available() -> bool:
    """Whether MP4s can be written here (imageio with its ffmpeg plugin, imageio-ffmpeg)."""
    try:
        import imageio  # noqa: F401
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True


def write_mp4(frames: Iterable[np.ndarray], path: Path, fps: float, hold_frames: int) -> int:
    import imageio

    n, last = 0, None
    writer = imageio.get_writer(str(path), format="FFMPEG", mode="I", fps=fps, codec="libx264", quality=8,
                                pixelformat="yuv420p", macro_block_size=16)
    try:
        for f in frames:
            writer.append_data(f)
            n, last = n + 1, f
        for _ in range(hold_frames if last is not None else 0):
            writer.append_data(last)
    finally:
        writer.close()
    return n


def write_gif(frames: Iterable[np.ndarray], path: Path, fps: float, hold_frames: int,
               palette_frames: Sequence[np.ndarray] = ()) -> int:
    """Writes a GIF; returns its frame count. One palette for all frames (a median cut of
    `palette_frames`, default the first frame), so each frame after the first stores only what
    changed (GIFs of a fixed camera shrink ~5x) and shading shows no bands."""
    from PIL import Image

    images, palette = [], None
    for f in frames:
        if palette is None:
            sample = np.concatenate([*palette_frames, f], axis=1) if len(palette_frames) else f
            palette = Image.fromarray(sample).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
        images.append(Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE))
    if not images:
        raise ValueError("no frames to write")
    ms = int(round(1000.0 / fps))
    durations = [ms] * len(images)
    durations[-1] = ms * (1 + hold_frames)
    images[0].save(path, save_all=True, append_images=images[1:], duration=durations, loop=0, disposal=1)
    return len(images)


def playback(rollout: Rollout, fps: float | None = None, every: int | None = None,
             min_duration_s: float = 2.0) -> tuple[int, float, float]:
    """(every k-th frame shown, frames per second, speed relative to simulated time) of a video of `rollout`.

    `fps=None`: real time, thinned to at most `MAX_FPS`; a rollout shorter than `min_duration_s`
    plays slowed down to last that long (at 4 frames per second at least). A given `fps` plays
    every `every`-th frame (default 1) at that rate.
    """
    if fps is not None:
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        k = every or 1
        return k, float(fps), float(fps) * k / rollout.fps
    n = len(rollout)
    speed = min(1.0, (n / rollout.fps) / min_duration_s) if min_duration_s > 0 else 1.0
    shown = rollout.fps * speed  # frames per second of the video if every frame is shown
    k = every or max(1, math.ceil(shown / MAX_FPS - 1e-9))
    fps = max(shown / k, min(4.0, MAX_FPS))
    return k, fps, fps * k / rollout.fps


def render_rollout(rollout: Rollout, path, fps: float | None = None, width: int = DEFAULT_WIDTH,
                   height: int = DEFAULT_HEIGHT, *, format: str | None = None, every: int | None = None,
                   min_duration_s: float = 2.0, hold_last_s: float = 1.0, options: RenderOptions = RenderOptions(),
                   camera: CameraPlacement = CameraPlacement(), renderer: VideoRenderer | None = None,
                   log: Callable[[str], None] | None = None) -> Path:
    """Renders `rollout` and writes it as a video; returns the path written.

    The format: `format` ("mp4" or "gif"), else `path`'s suffix, else MP4. An MP4 needs imageio
    and imageio-ffmpeg; without them a GIF is written instead, at `path` with the suffix .gif
    (`log`, or a warning without one, says so once per process). Timing (`playback`): `fps=None` plays in real time, thinned to
    at most `MAX_FPS` frames per second, and slowed down (the frames say so) if it would last less
    than `min_duration_s`; a given `fps` plays every `every`-th frame at that rate. The last frame
    is held `hold_last_s` longer. `renderer`: a `VideoRenderer` to reuse (its size wins).

    Raises:
      RenderUnavailable: no OpenGL context here; nothing is written.
      ValueError: an empty rollout, or a format other than mp4 / gif.
    """
    if not len(rollout):
        raise ValueError("the rollout has no frames")
    path = Path(path)
    fmt = (format or path.suffix.lstrip(".") or "mp4").lower()
    if fmt not in ("mp4", "gif"):
        raise ValueError(f"video format must be 'mp4' or 'gif', got {fmt!r}")
    if path.suffix.lower() != f".{fmt}":
        path = path.with_suffix(f".{fmt}")
    if fmt == "mp4" and not mp4_available():
        path = path.with_suffix(".gif")
        global _gif_fallback_said
        if not _gif_fallback_said:  # once per process: a command writing many videos says it once
            _gif_fallback_said = True
            msg = ('imageio / imageio-ffmpeg are not installed: videos are written as GIFs instead of MP4s '
                   '(pip install "door_rl[video]" for MP4)')
            if log:  # the command's own log says it; a warning as well would print it twice
                log(msg)
            else:
                warnings.warn(msg, stacklevel=2)
        fmt = "gif"
    k, fps, speed = playback(rollout, fps, every, min_duration_s)
    if abs(speed - 1.0) > 0.02:
        rollout = dataclasses.replace(rollout, title=(*rollout.title, f"playback {speed:.2g}x real time"))
    hold = max(0, int(round(hold_last_s * fps)))
    own = renderer is None
    renderer = renderer if renderer is not None else VideoRenderer(width, height, options, camera)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        frames = renderer.frames(rollout, every=k)
        if fmt == "mp4":
            n = write_mp4(frames, path, fps, hold)
        else:  # the palette from the start, the middle and the end (the door open, the far room in view)
            picks = sorted({0, (len(rollout) - 1) // 2, len(rollout) - 1})
            n = write_gif(frames, path, fps, hold, renderer.sample_frames(rollout, picks))
    finally:
        if own:
            renderer.close()
    if log:
        log(f"wrote {path} ({n} frames, {renderer.width}x{renderer.height}, {fps:.3g} fps, {speed:.2g}x real time)")
    return path


__all__ = ["CameraPlacement", "MAX_FPS", "RenderOptions", "RenderScene", "RenderUnavailable", "Rollout", "STATE_PHASES",
           "Snapshot", "StandInRecorder", "VideoRenderer", "caption_height", "compose_frame", "expert_phase",
           "frame_labels",
           "gl_unavailable_reason", "mp4_available", "playback", "render_rollout", "rollout_from_mjx_states",
           "rollout_from_scene_frames", "rollout_from_standin", "scene_snapshot", "state_phase"]
