"""Videos written to disk (see `door_rl.sim.video`): `render_rollout` renders a rollout and writes
an MP4 (`write_mp4`: imageio with imageio-ffmpeg, where `mp4_available`) or a GIF (`write_gif`:
Pillow), timed by `playback`. Whether the process already said that MP4s fall back to GIFs is
remembered in this module (`_gif_fallback_said`), once for the process; a test that patches
`mp4_available` or that flag patches this module, where `render_rollout` looks them up.

Layer: sim (plain MuJoCo on the CPU). May import door_rl.robot, door_rl.expert, door_rl.deploy,
door_rl.validation, mujoco, numpy and PIL; no jax of its own, nothing of the MJX tasks.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from door_rl.sim.video.render_scene import DEFAULT_HEIGHT, DEFAULT_WIDTH, CameraPlacement, RenderOptions
from door_rl.sim.video.renderer import VideoRenderer
from door_rl.sim.video.rollout import Rollout

MAX_FPS = 25.0  # real-time videos are thinned to at most this many frames per second

# Whether this process already said that MP4s fall back to GIFs (render_rollout).
_gif_fallback_said = False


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

__all__ = ["MAX_FPS", "mp4_available", "playback", "render_rollout", "write_gif", "write_mp4"]
