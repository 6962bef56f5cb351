"""`VideoRenderer` (see `door_rl.sim.video`): a rollout's frames drawn in one OpenGL context
(`door_rl.sim.video.gl`), one `RenderScene` per episode (a run of frames of one door and door
pose), each frame labelled (`door_rl.sim.video.captions`).

Layer: sim (plain MuJoCo on the CPU). May import door_rl.robot, door_rl.expert, door_rl.deploy,
door_rl.validation, mujoco, numpy and PIL; no jax of its own, nothing of the MJX tasks.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from door_rl.sim.video.captions import caption_height, compose_frame, font_px, frame_labels
from door_rl.sim.video.gl import Offscreen
from door_rl.sim.video.render_scene import DEFAULT_HEIGHT, DEFAULT_WIDTH, CameraPlacement, RenderOptions, RenderScene
from door_rl.sim.video.rollout import Rollout, Snapshot
from door_rl.validation import check_int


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
        self._gl = Offscreen(width, height)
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

__all__ = ["VideoRenderer"]
