"""Synthetic handle images rendered with MJX's batched renderer (MuJoCo Warp), with labels.

Each image draws: the handle type (lever, round knob, pull bar), its hinge side (which way a
lever points) and height, the door's, wall's, handle's and distractors' colours, the distractor
placement, the two lights' position and brightness, the camera's distance to the handle's front
(10-100 cm, as in the paper's protocol), its offset from the handle and small yaw / pitch errors,
and sensor noise (gain and Gaussian pixel noise). Labels are tight boxes of the handle's pixels in
the segmentation image (so they are exact for what is visible) and the class; the ground truth
of the geometry (distance, camera pose, handle position) is kept for positioning.

Everything is a pure function of a seed: `generate(config, seed, count)` returns the same arrays
on every machine with the same renderer. `write(dir, ...)` stores shards of `.npz` plus an
`index.json` describing the format; `read(dir)` loads them back.

Renderer: MJX's `create_render_context` / `render_with_segmentation` (MuJoCo Warp), which runs
batched on the GPU and also on the CPU, needs no OpenGL, and gives segmentation for exact labels.

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
import zlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from door_rl.perception import scene as handle_scene
from door_rl.perception.camera import CameraIntrinsics
from door_rl.perception.config import DatasetConfig  # noqa: F401  (its home until 2026-12: here)
from door_rl.validation import check_int, check_range

FORMAT_VERSION = 1
DEPTH_RANGE_M = 8.0  # the rendered depth's range [m]: farther reads as this
CLASSES = handle_scene.HANDLE_TYPES


class Renderer:
    """The handle scene and a compiled batched renderer for `config.batch` images."""

    def __init__(self, config: DatasetConfig = DatasetConfig()):
        from mujoco import mjx

        self.config = config
        self.mj_model = handle_scene.build_model()
        self.ids = handle_scene.SceneIds.of(self.mj_model)
        self.intrinsics = CameraIntrinsics.from_model(self.mj_model, "camera", config.width, config.height)
        self.mjx_model = mjx.put_model(self.mj_model, impl="warp")
        self._data0 = mjx.make_data(self.mj_model, impl="warp")
        ctx = mjx.create_render_context(self.mj_model, config.batch, cam_res=(config.width, config.height),
                                        render_rgb=True, render_depth=True, render_seg=True)
        self._ctx_owner = ctx  # the context frees its device buffers when collected
        self._ctx = ctx.pytree()
        self._render = jax.jit(self._render_batch)

    # ------------------------------------------------------------------ sampling
    def sample(self, key: jax.Array) -> dict:
        """One scene's random draws (a dict of arrays)."""
        c = self.config
        k = jax.random.split(key, 16)
        u = lambda kk, lo, hi, shape=(): jax.random.uniform(kk, shape, minval=lo, maxval=hi)
        distance_m = u(k[0], c.distance_cm[0], c.distance_cm[1]) / 100.0
        half_fov_y = math.radians(self.intrinsics.fovy_deg) / 2
        half_fov_x = math.atan(math.tan(half_fov_y) * c.width / c.height)
        return {
            "handle_type": jax.random.randint(k[1], (), 0, len(CLASSES)),
            "mirror": (jax.random.uniform(k[2]) < 0.5).astype(jnp.float32),
            "handle_height_m": u(k[3], *c.handle_height_m),
            "handle_x_m": u(k[4], -0.2, 0.2),
            "distance_m": distance_m,
            "offset_m": jnp.stack([u(k[5], -1, 1) * c.offset_fraction * distance_m * math.tan(half_fov_x),
                                   u(k[6], -1, 1) * c.offset_fraction * distance_m * math.tan(half_fov_y)]),
            "yaw_pitch_rad": u(k[7], -1, 1, (2,)) * math.radians(c.angle_error_deg),
            "wall_rgb": u(k[8], 0.3, 1.0, (3,)),
            "door_rgb": u(k[9], 0.1, 0.9, (3,)),
            "handle_rgb": jnp.clip(u(k[10], 0.15, 0.85) + u(k[11], -0.1, 0.1, (3,)), 0.0, 1.0),
            "distractor_xz": jnp.stack([u(k[12], -0.4, 0.4, (handle_scene.NUM_DISTRACTORS,)),
                                        u(k[13], 0.3, 1.6, (handle_scene.NUM_DISTRACTORS,))], axis=-1),
            "distractor_rgb": u(k[14], 0.0, 1.0, (handle_scene.NUM_DISTRACTORS, 3)),
            "light": u(k[15], 0.0, 1.0, (4,)),  # key light x, z jitter and the two brightnesses
        }

    # ------------------------------------------------------------------ one world
    def _world(self, p: dict):
        ids, mx, m = self.ids, self.mjx_model, self.mj_model
        hz, hx = p["handle_height_m"], p["handle_x_m"]
        d0 = self._data0
        mocap_pos, mocap_quat = d0.mocap_pos, d0.mocap_quat
        # The drawn handle on the door face, the others behind the wall. A lever on a
        # right-hinged door points the other way: its body turned half a turn about the door normal.
        mirror_quat = jnp.where(p["mirror"] > 0.5, jnp.array([0.0, 0.0, 1.0, 0.0]), jnp.array([1.0, 0.0, 0.0, 0.0]))
        for t_index, t in enumerate(CLASSES):
            shown = p["handle_type"] == t_index
            mocap_pos = mocap_pos.at[ids.handle_mocap[t]].set(
                jnp.where(shown, jnp.stack([hx, 0.0, hz]), jnp.array([0.0, 2.0, 1.0])))
            mocap_quat = mocap_quat.at[ids.handle_mocap[t]].set(mirror_quat)
        rgba = jnp.asarray(m.geom_rgba)
        for t in CLASSES:
            rgba = rgba.at[ids.handle_geoms[t], :3].set(p["handle_rgb"])
        # Distractors on the door, kept off the handle (pushed sideways out of a 0.15 m square).
        xz = p["distractor_xz"]
        dx = xz[:, 0] - hx
        push = jnp.where(jnp.abs(dx) < 0.15, jnp.sign(dx + 1e-6) * 0.15 - dx, 0.0)
        near_z = jnp.abs(xz[:, 1] - hz) < 0.15
        behind = 0.0 if self.config.distractors else 2.0
        dpos = jnp.stack([xz[:, 0] + jnp.where(near_z, push, 0.0), jnp.full(xz.shape[0], behind), xz[:, 1]], axis=-1)
        mocap_pos = mocap_pos.at[ids.distractor_mocap].set(dpos)
        rgba = rgba.at[ids.distractors, :3].set(p["distractor_rgb"])
        rgba = rgba.at[ids.wall, :3].set(p["wall_rgb"]).at[ids.door_panel, :3].set(p["door_rgb"])
        mocap_pos = mocap_pos.at[ids.key_light_mocap].set(
            jnp.stack([0.5 + p["light"][0] - 0.5, -1.5, 2.0 + p["light"][1] - 0.5]))
        light_diffuse = jnp.asarray(m.light_diffuse).at[ids.lights[0]].set(0.4 + 0.6 * p["light"][2]).at[
            ids.lights[1]].set(0.1 + 0.3 * p["light"][3])
        model = mx.replace(geom_rgba=rgba, light_diffuse=light_diffuse)
        # Camera: in front of the handle at the drawn distance from the handle's front, offset and
        # turned a little (yaw about z, pitch about x).
        standoff = jnp.asarray([handle_scene.SHAPES[t].standoff_m for t in CLASSES])[p["handle_type"]]
        cam_pos = jnp.stack([hx + p["offset_m"][0], -(p["distance_m"] + standoff), hz + p["offset_m"][1]])
        yaw, pitch = p["yaw_pitch_rad"]
        qz = jnp.stack([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])
        qx = jnp.stack([jnp.cos(pitch / 2), jnp.sin(pitch / 2), 0.0, 0.0])
        cam_quat = _quat_mul(qz, qx)
        mocap_pos = mocap_pos.at[ids.camera_mocap].set(cam_pos)
        mocap_quat = mocap_quat.at[ids.camera_mocap].set(cam_quat)
        return model, d0.replace(mocap_pos=mocap_pos, mocap_quat=mocap_quat), cam_pos, cam_quat

    def _render_batch(self, keys):
        from mujoco import mjx
        from mujoco.mjx._src import render_util

        params = jax.vmap(self.sample)(keys)
        models, datas, cam_pos, cam_quat = jax.vmap(self._world)(params)
        datas = jax.vmap(mjx.forward)(models, datas)
        # The renderer's ray-tracing hierarchy is built for the geoms' first poses: refit it to these.
        datas = jax.vmap(lambda mm, dd: mjx.refit_bvh(mm, dd, self._ctx))(models, datas)
        rgb, depth, seg, _ = jax.vmap(lambda mm, dd: mjx.render_with_segmentation(mm, dd, self._ctx))(models, datas)
        cam = self.ids.camera
        image = render_util.get_rgb(self._ctx, cam, rgb)  # [B, H, W, 3] in [0, 1]
        # MJX returns depth divided by its scale and clamped to [0, 1]: read on DEPTH_RANGE_M (a power
        # of two, so exact in float32) rather than 1 m, past which a door would read as 1 m.
        depth_m = render_util.get_depth(self._ctx, cam, depth, DEPTH_RANGE_M)[..., 0] * DEPTH_RANGE_M
        seg_ids = render_util.get_segmentation(self._ctx, cam, seg)  # [B, H, W] geom ids
        # Sensor: gain and pixel noise, drawn from the same key.
        noise_keys = jax.vmap(lambda k: jax.random.fold_in(k, 7))(keys)
        gain = jax.vmap(lambda k: jax.random.uniform(k, (), minval=self.config.gain_range[0],
                                                     maxval=self.config.gain_range[1]))(noise_keys)
        noise = jax.vmap(lambda k: jax.random.normal(jax.random.fold_in(k, 1), image.shape[1:]))(noise_keys)
        image = jnp.clip(image * gain[:, None, None, None] + self.config.noise_std * noise, 0.0, 1.0)
        mask = _handle_mask(seg_ids, params["handle_type"], self.ids)
        box, has_box = mask_box(mask)
        handle_world = _handle_reference(params, self.mj_model, self.ids)
        return {
            "images": (image * 255.0 + 0.5).astype(jnp.uint8),
            "boxes": box,
            "has_box": has_box,
            "classes": params["handle_type"].astype(jnp.int32),
            "distance_cm": params["distance_m"] * 100.0,
            "camera_pos": cam_pos,
            "camera_quat": cam_quat,
            "camera_mat": datas.cam_xmat[:, self.ids.camera].reshape(-1, 3, 3),
            "handle_pos": handle_world,
            "mirror": params["mirror"],
            "depth_m": depth_m,
        }

    def render(self, keys) -> dict:
        """Images and labels for `config.batch` keys (host numpy arrays)."""
        if keys.shape[0] != self.config.batch:
            raise ValueError(f"expected {self.config.batch} keys (DatasetConfig.batch), got {keys.shape[0]}")
        return jax.device_get(self._render(keys))


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return jnp.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _handle_mask(seg_ids, handle_type, ids):
    """[B, H, W] bool: pixels of the image's own handle."""
    masks = [jnp.isin(seg_ids, jnp.asarray(ids.handle_geoms[t])) for t in CLASSES]
    stacked = jnp.stack(masks, axis=1)  # [B, T, H, W]
    return jnp.take_along_axis(stacked, handle_type[:, None, None, None], axis=1)[:, 0]


def mask_box(mask):
    """Tight boxes (u0, v0, u1, v1) [px, continuous: pixel j spans [j, j+1)] of masks [B, H, W]."""
    cols = jnp.any(mask, axis=1)  # [B, W]
    rows = jnp.any(mask, axis=2)  # [B, H]
    W, H = mask.shape[2], mask.shape[1]
    u = jnp.arange(W)
    v = jnp.arange(H)
    u0 = jnp.min(jnp.where(cols, u, W), axis=1)
    u1 = jnp.max(jnp.where(cols, u, -1), axis=1) + 1
    v0 = jnp.min(jnp.where(rows, v, H), axis=1)
    v1 = jnp.max(jnp.where(rows, v, -1), axis=1) + 1
    has = jnp.any(cols, axis=1)
    box = jnp.stack([u0, v0, u1, v1], axis=-1).astype(jnp.float32)
    return jnp.where(has[:, None], box, 0.0), has


def _handle_reference(params, m, ids):
    """World position of the handle's grip centre (lever bar, knob ball, bar grip) [B, 3]."""
    local = jnp.stack([jnp.asarray(m.geom_pos[ids.handle_geoms[t][-1]]) for t in CLASSES])  # [T, 3] in the body
    g = local[params["handle_type"]]
    sign = 1.0 - 2.0 * params["mirror"]  # the half turn about y flips x (and z, which is 0 for the grips)
    return jnp.stack([g[:, 0] * sign + params["handle_x_m"], g[:, 1], g[:, 2] * sign + params["handle_height_m"]], axis=-1)


def image_keys(seed: int, start: int, count: int) -> jax.Array:
    """The keys of images start .. start+count-1 of the dataset with this seed (image i's key does
    not depend on how the dataset is batched)."""
    base = jax.random.PRNGKey(seed)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(start, start + count))


def generate(renderer: Renderer, seed: int, count: int, start: int = 0) -> dict:
    """`count` images and labels of the dataset `seed`, beginning at image `start`."""
    b = renderer.config.batch
    parts = []
    for s in range(start, start + count, b):
        keys = image_keys(seed, s, b)
        out = renderer.render(keys)
        parts.append({k: v[: min(b, start + count - s)] for k, v in out.items()})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def write(out_dir, renderer: Renderer, seed: int, count: int, shard_size: int = 1024, keep_depth: bool = False) -> Path:
    """Renders a dataset to `out_dir`: shard_00000.npz, ... and index.json (the format, documented there)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    shards = []
    for i, s in enumerate(range(0, count, shard_size)):
        n = min(shard_size, count - s)
        arrays = generate(renderer, seed, n, start=s)
        if not keep_depth:
            arrays.pop("depth_m")
        name = f"shard_{i:05d}.npz"
        tmp = out / (name + ".tmp.npz")
        np.savez_compressed(tmp, **arrays)
        tmp.replace(out / name)
        shards.append({"file": name, "first_image": s, "count": n})
    c = renderer.config
    index = {
        "format_version": FORMAT_VERSION,
        "seed": seed,
        "count": count,
        "classes": list(CLASSES),
        "image_size": [c.width, c.height],
        "intrinsics": {"width": c.width, "height": c.height, "fovy_deg": renderer.intrinsics.fovy_deg,
                       "focal_px": renderer.intrinsics.focal_px},
        "config": dataclasses.asdict(c),
        "handle_shapes": {t: dataclasses.asdict(s) for t, s in handle_scene.SHAPES.items()},
        "arrays": {
            "images": "uint8 [N, H, W, 3] RGB",
            "boxes": "float32 [N, 4] u0, v0, u1, v1 in pixels (u right, v down; pixel j spans [j, j+1)); 0 if no box",
            "has_box": "bool [N] the handle is visible",
            "classes": "int32 [N] index into classes",
            "distance_cm": "float32 [N] camera to the handle's front (door face: + standoff)",
            "camera_pos": "float32 [N, 3] world frame [m] (door face y = 0, camera looks along +y)",
            "camera_quat": "float32 [N, 4] w, x, y, z of the camera body",
            "camera_mat": "float32 [N, 3, 3] camera frame in the world (columns: image right, image up, backwards)",
            "handle_pos": "float32 [N, 3] grip centre, world frame [m]",
            "mirror": "float32 [N] 1 if the handle is mirrored (right-hinged door)",
        },
        "shards": shards,
        "renderer": "MJX render_with_segmentation (MuJoCo Warp)",
    }
    (out / "index.json").write_text(json.dumps(index, indent=2))
    return out


def read(out_dir) -> tuple[dict, dict]:
    """(arrays concatenated over shards, index) of a written dataset.

    Raises ValueError naming the file and the field when the folder is not a dataset, index.json
    is not valid JSON or lacks a field, or a shard is missing, unreadable or disagrees with the
    index (arrays, counts, image size).
    """
    out = Path(out_dir)
    if not out.is_dir():
        raise ValueError(f"{out} is not a dataset (no such folder)")
    index_path = out / "index.json"
    if not index_path.is_file():
        raise ValueError(f"{out} is not a dataset (no index.json)")
    try:
        index = json.loads(index_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{index_path}: not valid JSON ({err})") from err
    if not isinstance(index, dict):
        raise ValueError(f"{index_path}: expected a JSON object, got {type(index).__name__}")
    missing = [k for k in ("format_version", "count", "classes", "image_size", "arrays", "shards") if k not in index]
    if missing:
        raise ValueError(f"{index_path}: missing field(s) {', '.join(missing)}")
    if index["format_version"] != FORMAT_VERSION:
        raise ValueError(f"{index_path}: format_version {index['format_version']!r} is not {FORMAT_VERSION}")
    size = index["image_size"]
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(x, int) and x > 0 for x in size)):
        raise ValueError(f"{index_path}: image_size must be [width, height] in pixels, got {size!r}")
    width, height = size
    shards = index["shards"]
    if not isinstance(shards, list) or not shards:
        raise ValueError(f"{index_path}: shards must be a non-empty list, got {shards!r}")
    if not isinstance(index["arrays"], dict):
        raise ValueError(f"{index_path}: arrays must map array names to descriptions, got {index['arrays']!r}")
    if not isinstance(index["count"], int):
        raise ValueError(f"{index_path}: count must be an integer, got {index['count']!r}")
    # Those that training and evaluation read, even where the index forgets to list them.
    expected = sorted(set(index["arrays"]) | {"images", "boxes", "has_box", "classes"})
    parts = []
    for i, s in enumerate(shards):
        if not (isinstance(s, dict) and isinstance(s.get("file"), str) and isinstance(s.get("count"), int)):
            raise ValueError(f"{index_path}: shards[{i}] must have a file name and a count, got {s!r}")
        path = out / s["file"]
        if not path.is_file():
            raise ValueError(f"{path}: shard listed in index.json is missing")
        try:
            with np.load(path) as z:
                part = {k: z[k] for k in z.files}
        except (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error) as err:  # truncated or not an .npz
            raise ValueError(f"{path}: cannot read the shard ({type(err).__name__}: {err})") from err
        absent = [k for k in expected if k not in part]
        if absent:
            raise ValueError(f"{path}: missing array(s) {', '.join(absent)}")
        for k in expected:
            if part[k].ndim == 0 or part[k].shape[0] != s["count"]:
                raise ValueError(f"{path}: array {k} has shape {part[k].shape}, index.json says {s['count']} images")
        if part["images"].dtype != np.uint8 or part["images"].shape[1:] != (height, width, 3):
            raise ValueError(f"{path}: images are {part['images'].dtype} {part['images'].shape}, index.json says "
                             f"uint8 [N, {height}, {width}, 3]")
        if parts and set(part) != set(parts[0]):
            raise ValueError(f"{path}: arrays {sorted(part)} differ from the first shard's {sorted(parts[0])}")
        parts.append(part)
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    if arrays["images"].shape[0] != index["count"]:
        raise ValueError(f"{out}: {arrays['images'].shape[0]} images on disk, index says {index['count']}")
    return arrays, index
