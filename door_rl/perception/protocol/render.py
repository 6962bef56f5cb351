"""The protocol's images: the dataset's renderer with the protocol's scenes (`make_renderer`), the
measurement keys (`protocol_keys`) and a rendered set of measurements (`render_protocol`).

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import math

import numpy as np

from door_rl.perception.protocol.config import ProtocolConfig
from door_rl.perception.protocol.geometry import grip_local_m, usable_distances


def _renderer_class():
    # dataset imports jax and MuJoCo's renderer; keep them out of this module's import.
    import jax
    import jax.numpy as jnp

    from door_rl.perception import dataset

    class ProtocolRenderer(dataset.Renderer):
        """The dataset's renderer with the protocol's scenes.

        The parent renders a batch of image keys, drawing each scene with `sample(key)`. A protocol
        image is fixed by its distance and random draws, so its key carries the distance in its first
        word (in tenths of a millimetre; `protocol_keys`) and the rest of the scene is drawn from the
        whole key: colours, lights and distractors as the dataset draws them, the small pose errors
        here. The sensor's gain and noise come from the same key in the parent's render path.
        """

        def __init__(self, config: ProtocolConfig):
            self.protocol = config
            super().__init__(config.dataset_config())
            self._grip = grip_local_m(self.mj_model, config.handle)

        def sample(self, key):
            c = self.protocol
            front_m = key[0].astype(jnp.float32) * 1e-4
            k_scene, k_offset, k_angle = jax.random.split(key, 3)
            max_angle_rad = math.radians(c.angle_error_deg)
            params = super().sample(k_scene)
            bound = jnp.minimum(c.offset_max_m, c.offset_fraction * front_m)
            offset = jax.random.uniform(k_offset, (2,), minval=-1.0, maxval=1.0) * bound
            params.update(
                handle_type=jnp.asarray(dataset.CLASSES.index(c.handle), jnp.int32),
                mirror=jnp.asarray(0.0, jnp.float32),
                handle_height_m=jnp.asarray(c.handle_height_m, jnp.float32),
                handle_x_m=jnp.asarray(0.0, jnp.float32),
                distance_m=front_m,  # the dataset's distance is to the handle's front too (checked after rendering)
                # Aimed at the grip's centre (the body's origin is at the rose).
                offset_m=jnp.asarray(self._grip[[0, 2]], jnp.float32) + offset,
                yaw_pitch_rad=jax.random.uniform(k_angle, (2,), minval=-1.0, maxval=1.0) * max_angle_rad,
            )
            return params

    return ProtocolRenderer


def make_renderer(config: ProtocolConfig):
    """A compiled renderer of the protocol's scenes (`config.batch` images per call)."""
    return _renderer_class()(config)


def protocol_keys(seed: int, distance_cm) -> np.ndarray:
    """uint32 [N, 2] keys of measurements at distances [N] cm: word 0 the distance in tenths of a
    millimetre, word 1 random from (seed, measurement index), so a measurement does not depend on
    how the protocol is batched."""
    import jax

    d = np.asarray(distance_cm, dtype=np.float64)
    base = jax.random.PRNGKey(seed)
    words = np.asarray(jax.vmap(lambda i: jax.random.fold_in(base, i))(np.arange(d.size)))[:, 1]
    return np.stack([np.round(d * 100.0).astype(np.uint32), words.astype(np.uint32)], axis=1)


def render_protocol(renderer, seed: int, distances_cm=None, keep_images: bool = True, log=None,
                    keep_depth: bool = False) -> dict:
    """The protocol's measurements: `per_distance` images at each of `distances_cm` (default: the
    config's distances where the handle fits the view; distances given are rendered as given, and
    a cut box shows in `clipped`). Host arrays, [N] first:

      distance_cm        camera to the handle's front (D)
      door_distance_cm   camera to the door face (D + standoff)
      boxes, has_box     exact segmentation boxes (u0, v0, u1, v1) [px]
      clipped            the box touches the image border
      camera_pos, camera_mat, handle_pos   camera pose and grip centre, world frame [m]
      images             uint8 [N, H, W, 3] (if keep_images)
      depth_m            float32 [N, H, W], distance along the optical axis [m] (if keep_depth)
    """
    c = renderer.protocol
    if distances_cm is None:
        distances_cm, _ = usable_distances(c, renderer.mj_model, renderer.intrinsics)
    D = np.repeat(np.asarray(distances_cm, dtype=np.float64), c.per_distance)
    if D.size == 0:
        raise ValueError(f"no distance to render for the {c.handle} (none fits the view)")
    keys = protocol_keys(seed, D)
    n, b = D.size, c.batch
    parts = []
    for s in range(0, n, b):
        chunk = keys[s:s + b]
        padded = np.concatenate([chunk, np.repeat(chunk[-1:], b - len(chunk), axis=0)])
        out = renderer.render(padded)
        depth = out.pop("depth_m")
        if keep_depth:
            out["depth_m"] = np.asarray(depth, dtype=np.float32)
        if not keep_images:
            out.pop("images")
        parts.append({k: np.asarray(v)[:len(chunk)] for k, v in out.items()})
        if log is not None:
            log(f"  rendered {min(s + b, n)}/{n} images")
    arrays = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    arrays.pop("distance_cm")  # the dataset's drawn distance; the geometry below is the protocol's
    W, H = c.width, c.height
    u0, v0, u1, v1 = arrays["boxes"].T
    arrays["distance_cm"] = keys[:, 0].astype(np.float64) / 100.0
    arrays["door_distance_cm"] = -100.0 * arrays["camera_pos"][:, 1].astype(np.float64)  # the door face is y = 0
    placed = arrays["door_distance_cm"] - 100.0 * c.shape.standoff_m
    if not np.allclose(placed, arrays["distance_cm"], atol=1e-3):
        raise RuntimeError(f"the renderer put the camera {np.max(np.abs(placed - arrays['distance_cm'])):.3g} cm off "
                           "the protocol's distance (has dataset.Renderer's meaning of distance_m changed?)")
    arrays["clipped"] = arrays["has_box"] & ((u0 <= 0) | (v0 <= 0) | (u1 >= W) | (v1 >= H))
    return arrays
