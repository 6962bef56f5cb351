"""The labels on a video frame (see `door_rl.sim.video`), drawn with PIL: the caption bar under the
picture (the phase, the door angle and the frame's own text: `frame_labels`; its height
`caption_height`) and the rollout's title small at the picture's top left (`compose_frame`).

Layer: sim (plain MuJoCo on the CPU). May import door_rl.robot, door_rl.expert, door_rl.deploy,
door_rl.validation, mujoco, numpy and PIL; no jax of its own, nothing of the MJX tasks.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from door_rl.sim.video.render_scene import RenderOptions, RenderScene
from door_rl.sim.video.rollout import Rollout, Snapshot, state_phase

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

__all__ = ["caption_height", "compose_frame", "font_px", "frame_labels"]
