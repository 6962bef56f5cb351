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

The package, one module a job (every name below is importable from `door_rl.sim.video` itself):
`rollout` (Snapshot, Rollout, state_phase), `adapters` (the three runners' rollouts),
`render_scene` (RenderScene, RenderOptions, CameraPlacement, fit_camera), `gl` (the OpenGL context;
the remembered failure lives there), `captions` (compose_frame, frame_labels), `renderer`
(VideoRenderer) and `writers` (render_rollout, MP4 and GIF, playback; the once-per-process GIF
notice lives there). A function looks names up in its own module, so a test patching
`mp4_available` or the notice's flag patches `door_rl.sim.video.writers`, not this package.

Layer: sim (plain MuJoCo on the CPU). May import door_rl.robot, door_rl.expert, door_rl.deploy,
door_rl.validation, mujoco, numpy and PIL; no jax of its own, nothing of the MJX tasks.
"""

from __future__ import annotations

from door_rl.sim.video.adapters import (StandInRecorder, expert_phase, rollout_from_mjx_states,
                                        rollout_from_scene_frames, rollout_from_standin, scene_snapshot)
from door_rl.sim.video.captions import caption_height, compose_frame, font_px, frame_labels
from door_rl.sim.video.gl import RenderUnavailable, gl_unavailable_reason
from door_rl.sim.video.render_scene import (DEFAULT_HEIGHT, DEFAULT_WIDTH, CameraPlacement, RenderOptions,
                                            RenderScene, fit_camera)
from door_rl.sim.video.renderer import VideoRenderer
from door_rl.sim.video.rollout import STATE_PHASES, Rollout, Snapshot, state_phase
from door_rl.sim.video.writers import MAX_FPS, mp4_available, playback, render_rollout, write_gif, write_mp4

__all__ = ["CameraPlacement", "DEFAULT_HEIGHT", "DEFAULT_WIDTH", "MAX_FPS", "RenderOptions", "RenderScene",
           "RenderUnavailable", "Rollout", "STATE_PHASES", "Snapshot", "StandInRecorder", "VideoRenderer",
           "caption_height", "compose_frame", "expert_phase", "fit_camera", "font_px", "frame_labels",
           "gl_unavailable_reason", "mp4_available", "playback", "render_rollout", "rollout_from_mjx_states",
           "rollout_from_scene_frames", "rollout_from_standin", "scene_snapshot", "state_phase", "write_gif",
           "write_mp4"]
