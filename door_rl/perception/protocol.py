"""The paper's positioning protocol (§5.1), rendered: K = L / x against the camera's distance D,
the fit K = a·D^b, its distance errors, and the handle's 3-D position from a box.

Protocol. The camera looks straight at the door (optical axis along the door's normal, up to
sub-degree yaw / pitch errors), centred on the handle's grip up to a small lateral / vertical
placement error, at D = 10, 15, ..., 100 cm (19 distances), `per_distance` measurements at each;
every measurement draws its own small pose error, colours, lights and sensor noise the way the
synthetic dataset does (`dataset.Renderer.sample` and its sensor model). A measurement is one
rendered image and the handle's box in it: the exact box from segmentation (what a perfect
detector would give) or a detector's box through `detect_fn`.

Definition of D. The lever stands 7.2 cm out of the door face, so a camera 10 cm from the door
would be 2.8 cm from the grip and see a fraction of it. D here is the distance from the camera
to the handle's front (the plane of the grip's surface facing the camera, `HandleShape.standoff_m`
in front of the door face): what a camera can range, and what keeps the paper's 10 cm end
meaningful. The distance to the door face (D + standoff) is reported beside it, with its own
fit, since the paper measures "the vertical distance between the camera and the door plane".
Before rendering, `handle_fits_view` checks with the handle's real geometry (the scene's geoms,
whose extents are `scene.SHAPES`) and the model's fovy that the whole handle stays inside the
image at each distance under the largest pose errors; distances where it does not are skipped
for that handle type and listed in the summary. At 4:3 and fovy 60°, the lever fits from 10 cm
(its bar spans ±7.6 cm at 11 cm depth, the rose sits 6 cm further back and projects inside), the
knob everywhere, and the 25 cm pull bar only from 25 cm.

Which length is L. L is the box's extent along the handle's axis (`HandleShape.along`: the
image width for the lever and the knob, the height for the pull bar) and x the image's size in
the same direction, as in the paper (a horizontal lever, "the length of the picture"). For the
lever this is also the longer side at every distance; for the knob, whose box is about square,
the longer side would switch between width and height with pixel noise and make K jump, while
a fixed axis keeps one quantity.

Why b need not be -1. A pinhole camera gives L = f·l / depth for a flat handle of length l
facing it, so K ∝ 1 / D and b = -1. The rendered lever departs from this in two ways: its box is
bounded by parts at different depths (the bar's end at D + 1.1 cm, the rose at D + 6.2 cm), so
L = f·(l1 / (D + c1) + l2 / (D + c2)) with the rose's share growing with distance (near the
camera the rose projects inside the bar's span and the box is the bar alone); and segmentation
boxes are whole pixels. A K ∝ 1 / (D + c) law read as a power law over 10-100 cm has b > -1:
measured, b = -0.93 with D to the handle's front, the same from the exact silhouette without
pixels (`geometric_ratio`) and from renders at 160 to 640 px. The opposite happens with D
measured to the door face, as the paper does: K ∝ 1 / (D_door - s) for a handle standing s out
of the door needs b < -1 (measured: -1.22 for the lever's 7.2 cm; a gap of only 1 cm between
the plane D is measured to and a flat handle gives -1.053 over 10-100 cm) — the likeliest
reason for the paper's -1.051, besides lens distortion (none here) and a detector's box padding (a constant
added to L, which moves b towards 0). Both fits are reported.

A power law is not the real curve either: fitted to the exact silhouette, it misses by up to
5 mm of distance (median about 3 mm over 10-100 cm), a floor under the distance error that more
pixels do not lower (`geometry.power_law_misfit_mm` in the summary).

Position. The distance comes from the inverted fit (to the handle's front; the grip's centre is
`grip_behind_front_m` further), the offsets from the box centre's pixel offset times the real
handle length over L (`positioning.handle_position_camera`), and the camera's pose takes it to
the world frame (as `positioning.handle_position_world` does, after adding the grip's depth in
the camera frame). The box centre is the centre of what is
seen (for the lever: rose edge to bar tip), not the grip's centre; the gap (up to ~1 cm for the
lever, along the bar) is part of the reported error, as it is in the paper's method.

Depth. The full door opening does not range the handle by its box's size: it takes the depth
pixels inside the box standing out of the door plane (`handle_depth`, `door_rl.mission.locate`).
For the lever, every run measures the same images that way too (`depth_estimates`): the door plane
is fitted to each image's own depth (`door_plane.fit_door_plane`, nothing of the scene's truth),
the handle's points are the pixels in the box (exact or the detector's, grown by a fifth each way)
standing 2-14.2 cm out of it, and D is the camera's distance to the plane less the lever front's
standout (the points' 95th percentile: the same front as `HandleShape.standoff_m`), the grip's
centre the middle of the lever's ends on its axis (front less the bar's radius, as
`grip_behind_front_m`) at the points' median height, compared with `handle_pos`. The rendered
depth is exact; `ProtocolConfig.depth_noise_std_m_per_m2` adds a range-squared noise. Errors go
to `summary["depth_method"][box source]`, with the box-size method's on the same sets beside them.

`run_protocol(...)` renders a fit set, an independent check set at the same distances (another
seed) and a third set midway between them, fits on the first and reports errors on all (the other two are
the honest figures; whole-pixel box lengths repeat at a distance whatever the small pose errors,
so the check set on the fit's own grid flatters low resolutions, which the midway set shows),
and writes a JSON summary and the Figure 15 analogue. From the command line:

    python -m door_rl.perception.protocol --resolution 320x240 --out docs

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import dataclasses
import datetime
import itertools
import json
import math
import time
from pathlib import Path

import numpy as np

from door_rl.perception import door_plane, handle_depth, positioning
from door_rl.perception import scene as handle_scene
from door_rl.perception.camera import CameraIntrinsics, camera_to_world, quat_to_mat
from door_rl.validation import check_int, check_range

PAPER_DISTANCES_CM = tuple(float(d) for d in range(10, 101, 5))
BAND_EDGES_CM = (10.0, 25.0, 50.0, 75.0, 100.0001)
DISTANCE_TARGET_MM = 4.0  # the paper's distance error, as a median over 10-100 cm
POSITION_TARGET_MM = 10.0  # 3-D error at 50 cm
DEPTH_POSITION_TARGET_MM = 5.0  # the depth method's 3-D error at 50 cm (the grasp needs a few millimetres)
DEFAULT_RESOLUTION = (320, 240)  # image size [px] of a protocol run unless told otherwise
# The camera frame of a camera looking straight at the door (along world +y): columns are the
# image's right (world x), the image's up (world z) and backwards (world -y), as MuJoCo's cam_xmat.
STRAIGHT_CAMERA_MAT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclasses.dataclass(frozen=True)
class ProtocolConfig:
    """One run of the protocol.

    Attributes:
      handle: handle type, one of scene.HANDLE_TYPES (the paper's is the lever).
      width, height: image size [px].
      distances_cm: camera-to-handle-front distances D [cm] (the paper's 10-100 cm in 5 cm steps).
      per_distance: measurements at each distance (the paper's 10).
      offset_max_m: largest lateral / vertical placement error of the camera [m] ...
      offset_fraction: ... but at most this fraction of D: near the door the lever leaves only a few
        millimetres of margin in the frame (3 mm at 10 cm, 1 cm from 33 cm with the defaults).
      angle_error_deg: largest yaw and pitch error of the camera [deg].
      handle_height_m: the handle's height above the floor [m].
      noise_std, gain_range: the sensor model, as in DatasetConfig.
      distractors: show the dataset's distractor objects (off: the paper's plain door).
      batch: images per render call (the renderer is compiled for this batch).
      depth_noise_std_m_per_m2: the depth method's sensor: per-pixel Gaussian noise of std k·z²
        on the rendered depth z [m] (a stereo camera's error grows with the square of range;
        0.002 is 2 mm at 1 m, 0.5 mm at 0.5 m); 0 keeps the renderer's exact depth. The images
        and the box-size method do not depend on it.
    """

    handle: str = "lever"
    width: int = 320
    height: int = 240
    distances_cm: tuple = PAPER_DISTANCES_CM
    per_distance: int = 10
    offset_max_m: float = 0.01
    offset_fraction: float = 0.03
    angle_error_deg: float = 0.5
    handle_height_m: float = 1.0
    noise_std: float = 0.02
    gain_range: tuple = (0.8, 1.2)
    distractors: bool = False
    batch: int = 38
    depth_noise_std_m_per_m2: float = 0.0

    def __post_init__(self):
        if self.handle not in handle_scene.HANDLE_TYPES:
            raise ValueError(f"ProtocolConfig.handle must be one of {handle_scene.HANDLE_TYPES}, got {self.handle!r}")
        CameraIntrinsics(self.width, self.height, 60.0)  # checks the size
        if len(self.distances_cm) < 1:
            raise ValueError("ProtocolConfig.distances_cm must hold at least one distance")
        for i, d in enumerate(self.distances_cm):
            check_range(f"ProtocolConfig.distances_cm[{i}]", d, 5.0, 300.0)
        check_int("ProtocolConfig.per_distance", self.per_distance, 1, 10000)
        check_range("ProtocolConfig.offset_max_m", self.offset_max_m, 0.0, 0.1)
        check_range("ProtocolConfig.offset_fraction", self.offset_fraction, 0.0, 0.5)
        check_range("ProtocolConfig.angle_error_deg", self.angle_error_deg, 0.0, 5.0)
        check_range("ProtocolConfig.handle_height_m", self.handle_height_m, 0.3, 1.8)
        check_int("ProtocolConfig.batch", self.batch, 1, 65536)
        check_range("ProtocolConfig.depth_noise_std_m_per_m2", self.depth_noise_std_m_per_m2, 0.0, 0.02)

    @property
    def shape(self) -> handle_scene.HandleShape:
        return handle_scene.SHAPES[self.handle]

    def offset_bound_m(self, distance_cm) -> np.ndarray:
        """The largest placement error at distance D [m]."""
        return np.minimum(self.offset_max_m, self.offset_fraction * np.asarray(distance_cm, dtype=np.float64) / 100.0)

    def dataset_config(self):
        from door_rl.perception import dataset

        # What the parent's render path reads; the scene's geometry comes from the protocol's `sample`.
        return dataset.DatasetConfig(width=self.width, height=self.height, noise_std=self.noise_std,
                                     gain_range=self.gain_range, distractors=self.distractors, batch=self.batch)


# ---------------------------------------------------------------------------------- geometry
def grip_local_m(mj_model, handle: str) -> np.ndarray:
    """The grip's centre in the handle's body frame [m] (the point the renderer's "handle_pos" is)."""
    return np.array(mj_model.geom_pos[mj_model.geom(handle_scene.SHAPES[handle].geoms[-1]).id], dtype=np.float64)


def grip_behind_front_m(mj_model, handle: str) -> float:
    """How far the grip's centre lies behind the handle's front plane [m] (the lever bar's radius)."""
    return float(handle_scene.SHAPES[handle].standoff_m + grip_local_m(mj_model, handle)[1])




def _handle_primitives(mj_model, handle: str, rim_points: int = 180):
    """The handle's geoms in its body frame as spheres (centres [n, 3], radii [n]) and points [m, 3].

    A capsule's silhouette is bounded by its two end spheres and a cylinder's by its two rims
    (the tangent planes of a convex hull of spheres or discs touch one of them), so these give
    the handle's exact extent in the image (the rims to r·(1 - cos(pi / rim_points)))."""
    import mujoco

    centres, radii, points = [], [], []
    phi = np.linspace(0.0, 2 * np.pi, rim_points, endpoint=False)
    for name in handle_scene.SHAPES[handle].geoms:
        g = mj_model.geom(name).id
        kind, size = int(mj_model.geom_type[g]), mj_model.geom_size[g]
        pos, R = np.asarray(mj_model.geom_pos[g], dtype=np.float64), quat_to_mat(mj_model.geom_quat[g])
        if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            centres.append(pos)
            radii.append(size[0])
        elif kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            for s in (-1.0, 1.0):
                centres.append(pos + s * size[1] * R[:, 2])
                radii.append(size[0])
        elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            for s in (-1.0, 1.0):
                ring = np.cos(phi)[:, None] * R[:, 0] + np.sin(phi)[:, None] * R[:, 1]
                points.append(pos + s * size[1] * R[:, 2] + size[0] * ring)
        else:
            raise ValueError(f"geom {name!r} of the {handle} has a type (mjtGeom {kind}) the view check does not know")
    points = np.concatenate(points) if points else np.zeros((0, 3))
    return np.array(centres).reshape(-1, 3), np.array(radii, dtype=np.float64), points


def _tangent_slopes(x0, z0, r):
    """Slopes t (x = t·z) of the two planes through the camera's axis tangent to spheres at lateral
    x0, depth z0 > r, radius r: the sphere's extent in the image along x is f·t."""
    s = r * np.sqrt(x0**2 + z0**2 - r**2)
    den = z0**2 - r**2
    return (x0 * z0 - s) / den, (x0 * z0 + s) / den


def silhouette_slopes(mj_model, handle: str, distance_cm: float, offset_m=(0.0, 0.0)) -> np.ndarray:
    """[2, 2]: ((min, max) of lateral / depth, (min, max) of vertical / depth) over the handle's
    silhouette, for a camera looking straight at the door at D (to the handle's front), aimed at
    the grip and moved by `offset_m` (right, up) [m]. The image spans f·slope from its centre."""
    centres, radii, points = _handle_primitives(mj_model, handle)
    grip = grip_local_m(mj_model, handle)
    cam = np.array([grip[0] + offset_m[0], -(distance_cm / 100.0 + handle_scene.SHAPES[handle].standoff_m),
                    grip[2] + offset_m[1]])
    c, p = centres - cam, points - cam
    out = np.zeros((2, 2))
    # Camera coordinates of body-frame points: lateral = body x, vertical = body z, depth = body y.
    for row, body_axis in ((0, 0), (1, 2)):
        slopes = [p[:, body_axis] / p[:, 1]] if len(p) else []
        if len(c):
            slopes += list(_tangent_slopes(c[:, body_axis], c[:, 1], radii))
        slopes = np.concatenate(slopes)
        out[row] = slopes.min(), slopes.max()
    return out


def view_extent(mj_model, handle: str, distance_cm: float, offset_m: float = 0.0, angle_deg: float = 0.0) -> np.ndarray:
    """The handle's largest reach from the optical axis (|lateral| / depth, |vertical| / depth),
    worst case over placement errors up to `offset_m` and yaw / pitch errors up to `angle_deg`.
    The image holds the handle if f·reach < (W / 2, H / 2)."""
    worst = np.zeros(2)
    for ox in (-offset_m, offset_m):
        for oz in (-offset_m, offset_m):
            worst = np.maximum(worst, np.abs(silhouette_slopes(mj_model, handle, distance_cm, (ox, oz))).max(axis=1))
    # A turn of the camera by theta moves every ray's angle by about theta.
    return np.tan(np.arctan(worst) + math.radians(angle_deg))


def geometric_ratio(mj_model, intr: CameraIntrinsics, handle: str, distance_cm) -> np.ndarray:
    """K without pixels: the silhouette's extent along the handle's axis over the image's, for a
    camera aimed straight at the grip (the pinhole prediction for the real 3-D handle)."""
    row = 0 if handle_scene.SHAPES[handle].along == "x" else 1
    image_px = intr.width if row == 0 else intr.height
    return np.array([intr.focal_px * np.diff(silhouette_slopes(mj_model, handle, float(d))[row])[0] / image_px
                     for d in np.atleast_1d(distance_cm)])


def handle_fits_view(mj_model, intr: CameraIntrinsics, handle: str, distance_cm: float, offset_m: float = 0.0,
                     angle_deg: float = 0.0, margin_px: float = 1.0) -> bool:
    """Whether the whole handle stays at least `margin_px` inside the image (see `view_extent`):
    a box that touches the border is cut and its length no longer measures the distance."""
    reach = view_extent(mj_model, handle, distance_cm, offset_m, angle_deg) * intr.focal_px
    return bool(reach[0] <= intr.width / 2 - margin_px and reach[1] <= intr.height / 2 - margin_px)


def usable_distances(config: ProtocolConfig, mj_model, intr: CameraIntrinsics) -> tuple[list, list]:
    """(distances where the handle fits the view, distances skipped) [cm]."""
    kept, skipped = [], []
    for d in config.distances_cm:
        fits = handle_fits_view(mj_model, intr, config.handle, float(d), float(config.offset_bound_m(d)),
                                config.angle_error_deg)
        (kept if fits else skipped).append(float(d))
    return kept, skipped


# ---------------------------------------------------------------------------------- rendering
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


# ---------------------------------------------------------------------------------- box sources
def detector_boxes(detections, class_index: int) -> tuple[np.ndarray, np.ndarray]:
    """(boxes [N, 4], found [N]) from per-image (boxes [k, 4], scores [k], classes [k]): the
    highest-scoring box of `class_index` in each image; found is False where there is none."""
    boxes = np.zeros((len(detections), 4))
    found = np.zeros(len(detections), bool)
    for i, (b, s, cls) in enumerate(detections):
        b, s, cls = np.asarray(b, dtype=np.float64).reshape(-1, 4), np.asarray(s).ravel(), np.asarray(cls).ravel()
        mine = np.flatnonzero(cls == class_index)
        if mine.size:
            boxes[i] = b[mine[np.argmax(s[mine])]]
            found[i] = True
    return boxes, found


def length_ratio(boxes, handle: str, intr: CameraIntrinsics) -> np.ndarray:
    """K = L / x [N]: the box's length along the handle's axis over the image's size along it."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if handle_scene.SHAPES[handle].along == "x":
        return (b[:, 2] - b[:, 0]) / intr.width
    return (b[:, 3] - b[:, 1]) / intr.height


# ---------------------------------------------------------------------------------- analysis
def positions_world(boxes, arrays: dict, fit: positioning.PowerLawFit, handle: str, intr: CameraIntrinsics,
                    grip_behind_m: float) -> np.ndarray:
    """The grip's centre [N, 3] in the world frame from boxes [N, 4]: the fit's distance to the
    handle's front plus the grip's depth behind it, the box centre's offset times l / L, and
    the camera's pose."""
    shape = handle_scene.SHAPES[handle]
    out = np.zeros((len(boxes), 3))
    for i, box in enumerate(boxes):
        p_cam = positioning.handle_position_camera(box, intr, fit, shape.extent_m, shape.along)
        p_cam[2] -= grip_behind_m  # the camera looks along -z
        out[i] = camera_to_world(p_cam, arrays["camera_pos"][i], arrays["camera_mat"][i])
    return out


def _error_summary(errors_mm, distance_cm) -> dict:
    """Mean, median, 90th percentile and max error [mm], overall and per distance band [lo, hi) cm
    (the last band closed): positioning.error_summary's figures with each band's median and p90 as well."""
    e, d = np.asarray(errors_mm, dtype=np.float64), np.asarray(distance_cm, dtype=np.float64)
    out = {"mean_mm": float(e.mean()), "median_mm": float(np.median(e)), "p90_mm": float(np.percentile(e, 90.0)),
           "max_mm": float(e.max()), "bands": []}
    for lo, hi in itertools.pairwise(BAND_EDGES_CM):
        sel = (d >= lo) & (d < hi)
        if sel.any():
            out["bands"].append({"from_cm": lo, "to_cm": min(hi, 100.0), "count": int(sel.sum()),
                                 "mean_mm": float(e[sel].mean()), "median_mm": float(np.median(e[sel])),
                                 "p90_mm": float(np.percentile(e[sel], 90.0)), "max_mm": float(e[sel].max())})
    return out


def _components(x) -> dict:
    """Camera-frame components [3] by name: lateral (image right), vertical (image up), depth (backwards)."""
    return dict(zip(("lateral", "vertical", "depth"), np.asarray(x).tolist()))


def _at_50cm(errors_mm, distance_cm, components_mm=None, p90: bool = True) -> dict:
    """The 3-D error's figures at D = 50 cm (the paper's point): count, median, (p90,) max and,
    given the errors' camera-frame components [N, 3], their signed median; {} without one there."""
    e = np.asarray(errors_mm, dtype=np.float64)
    at50 = np.isclose(np.asarray(distance_cm, dtype=np.float64), 50.0)
    if not at50.any():
        return {}
    out = {"count": int(at50.sum()), "median_mm": float(np.median(e[at50]))}
    if p90:
        out["p90_mm"] = float(np.percentile(e[at50], 90.0))
    out["max_mm"] = float(e[at50].max())
    if components_mm is not None:
        out["components_median_signed_mm"] = _components(np.median(np.asarray(components_mm)[at50], 0))
    return out


def _per_distance_mean_errors(fit, D, K):
    """The paper's protocol averages K over a distance's measurements: the fit's error on the means."""
    levels = np.unique(D)
    means = np.array([K[D == d].mean() for d in levels])
    return levels, means, positioning.distance_errors_mm(fit, levels, means)


def one_pixel_mm(fit: positioning.PowerLawFit, distance_cm, image_px: int) -> np.ndarray:
    """Distance change [mm] from one pixel less of box length at D (the resolution's bound)."""
    D = np.asarray(distance_cm, dtype=np.float64)
    L = fit.ratio(D) * image_px
    return 10.0 * np.abs(fit.distance_cm((L - 1.0) / image_px) - D)


def image_px_for_one_pixel(fit: positioning.PowerLawFit, distance_cm,
                           target_mm: float = DISTANCE_TARGET_MM) -> np.ndarray:
    """The image size (along the handle) [px] at which one pixel of box length is `target_mm` at D:
    D·((1 - 1 / (K·x))^(1/b) - 1) = target, solved for x."""
    D = np.asarray(distance_cm, dtype=np.float64)
    K = fit.ratio(D)
    return 1.0 / (K * (1.0 - (1.0 + target_mm / 10.0 / D) ** fit.b))


def analyse(sets: dict, boxes: dict, config: ProtocolConfig, intr: CameraIntrinsics, mj_model) -> dict:
    """Fit K = a·D^b on the boxes of `sets["fit_set"]` and report distance and 3-D position errors
    on every set. `sets`: name -> `render_protocol` arrays; `boxes`: name -> (boxes [N, 4], found
    [N]). The sets other than the fit set are the honest figures."""
    handle, shape = config.handle, config.shape
    grip_behind_m = grip_behind_front_m(mj_model, handle)
    image_px = intr.width if shape.along == "x" else intr.height
    standoff_cm = 100.0 * shape.standoff_m
    used, D, K = {}, {}, {}
    for name, arrays in sets.items():
        used[name] = boxes[name][1] & ~arrays["clipped"]
        D[name] = arrays["distance_cm"][used[name]]
        K[name] = length_ratio(boxes[name][0][used[name]], handle, intr)
    if used["fit_set"].sum() < 2 or np.unique(D["fit_set"]).size < 2:
        raise ValueError(f"{int(used['fit_set'].sum())} usable boxes in the fit set: "
                         "need boxes at two distances or more")
    fit = positioning.fit_power_law(D["fit_set"], K["fit_set"])
    fit_door = positioning.fit_power_law(D["fit_set"] + standoff_cm, K["fit_set"])
    pinhole = positioning.pinhole_fit(intr, shape.extent_m)
    levels_fit = np.unique(D["fit_set"])
    K_geometry = geometric_ratio(mj_model, intr, handle, levels_fit)
    fit_geometry = positioning.fit_power_law(levels_fit, K_geometry)
    fit_geometry_door = positioning.fit_power_law(levels_fit + standoff_cm, K_geometry)

    result = {
        "measurements": {name: {"used": int(used[name].sum()), "missing": int((~boxes[name][1]).sum()),
                                "clipped": int(arrays["clipped"].sum())} for name, arrays in sets.items()},
        "fit": {"a": fit.a, "b": fit.b, "distance_to": "handle front"},
        "fit_door_face": {"a": fit_door.a, "b": fit_door.b, "distance_to": "door face", "standoff_cm": standoff_cm},
        "pinhole": {"a": pinhole.a, "b": pinhole.b, "handle_length_m": shape.extent_m},
        "geometry": {"a": fit_geometry.a, "b": fit_geometry.b, "b_door_face": fit_geometry_door.b,
                     "what": "fit of K from the handle's exact silhouette without pixels, camera aimed at the grip",
                     # How far a power law is from the real curve: the floor of the distance error at any resolution.
                     "power_law_misfit_mm": _error_summary(
                         positioning.distance_errors_mm(fit_geometry, levels_fit, K_geometry), levels_fit)},
        "paper": {"a": positioning.PAPER_FIT[0], "b": positioning.PAPER_FIT[1]},
        "distance_error_mm": {}, "position_error_mm": {}, "targets": {}, "per_distance": {}, "raw": {},
    }
    for name, arrays in sets.items():
        d, k = D[name], K[name]
        if d.size == 0:  # a detector that found nothing in this set: only the counts above
            continue
        distance_err = positioning.distance_errors_mm(fit, d, k)
        levels, _, mean_err = _per_distance_mean_errors(fit, d, k)
        result["distance_error_mm"][name] = {"per_image": _error_summary(distance_err, d),
                                            "per_distance_mean_K": _error_summary(mean_err, levels)}
        raw = {"distance_cm": d.tolist(), "K": k.tolist()}
        if name == "fit_set":
            result["raw"][name] = raw
            continue
        sel = used[name]
        p_est = positions_world(boxes[name][0][sel], {c: arrays[c][sel] for c in ("camera_pos", "camera_mat")},
                                fit, handle, intr, grip_behind_m)
        truth = arrays["handle_pos"][sel].astype(np.float64)
        err_mm = 1000.0 * np.linalg.norm(p_est - truth, axis=1)
        # Components in the camera frame: lateral (image right), vertical (image up), depth (backwards).
        comp_mm = 1000.0 * np.einsum("ni,nij->nj", p_est - truth, arrays["camera_mat"][sel].astype(np.float64))
        position = {"overall": _error_summary(err_mm, d),
                    "components_median_signed_mm": _components(np.median(comp_mm, 0)),
                    "components_median_abs_mm": _components(np.median(np.abs(comp_mm), 0))}
        at50 = _at_50cm(err_mm, d, comp_mm, p90=False)
        if at50:
            position["at_50cm"] = at50
        result["position_error_mm"][name] = position
        result["targets"][name] = {"distance_median_le_4mm": bool(np.median(distance_err) <= DISTANCE_TARGET_MM)}
        if at50:
            result["targets"][name].update(
                position_at_50cm_median_lt_10mm=bool(at50["median_mm"] < POSITION_TARGET_MM),
                position_at_50cm_max_lt_10mm=bool(at50["max_mm"] < POSITION_TARGET_MM))
        rows = []
        for level in levels:
            here = d == level
            rows.append({"distance_cm": float(level), "door_distance_cm": float(level + standoff_cm),
                         "count": int(here.sum()), "K_mean": float(k[here].mean()),
                         "box_length_px_std": float(k[here].std() * image_px),
                         "K_geometry": float(geometric_ratio(mj_model, intr, handle, level)[0]),
                         "distance_error_median_mm": float(np.median(distance_err[here])),
                         "position_error_median_mm": float(np.median(err_mm[here])),
                         "one_pixel_mm": float(one_pixel_mm(fit, level, image_px)),
                         "image_px_for_one_pixel_4mm": float(image_px_for_one_pixel(fit, level))})
        result["per_distance"][name] = rows
        result["raw"][name] = {**raw, "distance_error_mm": distance_err.tolist(), "position_error_mm": err_mm.tolist()}
    levels = np.unique(D["fit_set"])
    result["resolution_bound"] = {
        "image_px_along_handle": image_px,
        "one_pixel_mm_median_over_distances": float(np.median(one_pixel_mm(fit, levels, image_px))),
        "image_px_for_one_pixel_4mm_at_max_distance": float(image_px_for_one_pixel(fit, levels.max())),
        "image_px_for_one_pixel_4mm_median_over_distances": float(np.median(image_px_for_one_pixel(fit, levels))),
    }
    return result


# ---------------------------------------------------------------------------------- the depth method
# Why a measurement of the depth method gave no estimate (the order they are tested in).
DEPTH_STATUS = ("ok", "no_box", "clipped", "no_door_plane", "too_few_points")
# The figures to quote, as for the box-size method (whose fit saw the fit set; the depth method fits nothing).
HONEST_SETS = ("check_set", "between_set")


def noisy_depth(depth_m, k: float, rng: np.random.Generator) -> np.ndarray:
    """float64 depth [m] with per-pixel Gaussian noise of std k·z² added where something was hit
    (0 and non-finite pixels stay as they are); k = 0 returns the depth unchanged."""
    z = np.asarray(depth_m, dtype=np.float64)
    if k == 0.0:
        return z
    hit = np.isfinite(z) & (z > 0.0)
    return np.where(hit, z + k * np.square(z) * rng.standard_normal(z.shape), z)


def door_plane_world(intr: CameraIntrinsics, depth_m, cam_pos, cam_mat,
                     plane_config: door_plane.PlaneFitConfig = door_plane.PlaneFitConfig()):
    """(n, c, distance): the door plane {x: x·n = c} fitted to a depth image (`door_plane.fit_door_plane`,
    camera frame) in the world frame, n towards the camera, and the camera's distance to it [m]."""
    plane = door_plane.fit_door_plane(intr, depth_m, plane_config)
    return (*plane.in_frame(cam_pos, cam_mat), plane.distance_m)


def depth_estimates(arrays: dict, box_sources: dict, config: ProtocolConfig, intr: CameraIntrinsics,
                    seed: int) -> dict:
    """The depth method on one set (`render_protocol(..., keep_depth=True)` arrays), for every box
    source: name -> (boxes [N, 4], found [N]). Per measurement: the depth image (with the
    config's noise, drawn from a generator seeded by (seed, index), the same for every box
    source), the door plane fitted to it, the handle's points in the box (`handle_depth`), and
    from them D (the camera's distance to the plane less the lever front's standout: the
    protocol's D to the handle's front) and the grip's centre (the middle of the lever's ends on
    its axis; `handle_pos`). Returns source -> {"status" [N] (DEPTH_STATUS), "points" [N],
    "distance_cm" [N], "grip_pos" [N, 3], "plane_distance_m" [N], "front_standoff_m" [N]}, NaN
    where the status is not "ok". Lever only."""
    if config.handle != "lever":
        raise ValueError(f"the depth method measures a lever, not a {config.handle}")
    if "depth_m" not in arrays:
        raise ValueError("the set has no depth images: render it with render_protocol(..., keep_depth=True)")
    n_meas = len(arrays["distance_cm"])
    out = {}
    for source, (boxes, found) in box_sources.items():
        if len(boxes) != n_meas or len(found) != n_meas:
            raise ValueError(f"box source {source!r} has {len(boxes)} boxes for {n_meas} measurements")
        out[source] = {"status": np.full(n_meas, "ok", dtype=object), "points": np.zeros(n_meas, int),
                       "distance_cm": np.full(n_meas, np.nan), "grip_pos": np.full((n_meas, 3), np.nan),
                       "plane_distance_m": np.full(n_meas, np.nan), "front_standoff_m": np.full(n_meas, np.nan)}
    for i in range(n_meas):
        cam_pos, cam_mat = arrays["camera_pos"][i].astype(np.float64), arrays["camera_mat"][i].astype(np.float64)
        depth = noisy_depth(arrays["depth_m"][i], config.depth_noise_std_m_per_m2, np.random.default_rng([seed, i]))
        try:
            n, c, plane_distance = door_plane_world(intr, depth, cam_pos, cam_mat)
        except door_plane.NoDoorPlane:
            n = None
        for source, (boxes, found) in box_sources.items():
            r, box = out[source], np.asarray(boxes[i], dtype=np.float64)
            if not found[i]:
                r["status"][i] = "no_box"
                continue
            if arrays["clipped"][i]:  # the handle is cut by the image's border (as `analyse` leaves out)
                r["status"][i] = "clipped"
                continue
            if n is None:
                r["status"][i] = "no_door_plane"
                continue
            points = handle_depth.handle_points(intr, depth, box, cam_pos, cam_mat, n, c)
            r["points"][i] = len(points)
            if len(points) < handle_depth.MIN_POINTS:
                r["status"][i] = "too_few_points"
                continue
            # The protocol's lever points from its pivot along +x of its body (-x when mirrored).
            tip_dir = handle_depth.lever_axis(n, 1.0 - 2.0 * float(arrays["mirror"][i]))
            lever = handle_depth.lever_from_points(points, n, c, tip_dir, handle_scene.LEVER_RADIUS_M)
            r["distance_cm"][i] = 100.0 * (plane_distance - lever.front_standoff_m)
            r["grip_pos"][i] = lever.middle
            r["plane_distance_m"][i] = plane_distance
            r["front_standoff_m"][i] = lever.front_standoff_m
    return out


def _grown_box_holds(boxes, inner, grow: float = 0.2) -> np.ndarray:
    """[N] bool: box i grown by `grow` of its size each way (as `handle_depth.handle_points` grows
    it) holds box `inner[i]`."""
    b, inner = np.asarray(boxes, dtype=np.float64).reshape(-1, 4), np.asarray(inner, dtype=np.float64).reshape(-1, 4)
    du, dv = grow * (b[:, 2] - b[:, 0]), grow * (b[:, 3] - b[:, 1])
    return ((b[:, 0] - du <= inner[:, 0]) & (b[:, 1] - dv <= inner[:, 1])
            & (b[:, 2] + du >= inner[:, 2]) & (b[:, 3] + dv >= inner[:, 3]))


def _signed_spread(x_mm) -> dict:
    x = np.asarray(x_mm, dtype=np.float64)
    return {"median_signed_mm": float(np.median(x)), "median_abs_mm": float(np.median(np.abs(x))),
            "max_abs_mm": float(np.abs(x).max())}


def _depth_errors(d, distance_signed_mm, position_err_mm, components_mm, plane_err_mm, front_err_mm) -> dict:
    """The depth method's error figures over measurements at D [cm]."""
    position = {"overall": _error_summary(position_err_mm, d),
                "components_median_signed_mm": _components(np.median(components_mm, 0)),
                "components_median_abs_mm": _components(np.median(np.abs(components_mm), 0))}
    at50 = _at_50cm(position_err_mm, d, components_mm)
    if at50:
        position["at_50cm"] = at50
    return {"distance_error_mm": {**_error_summary(np.abs(distance_signed_mm), d),
                                  "median_signed_mm": float(np.median(distance_signed_mm))},
            "position_error_mm": position,
            # D = plane distance - front standoff: the two parts of the distance error.
            "door_plane_distance_error_mm": _signed_spread(plane_err_mm),
            "front_standoff_error_mm": _signed_spread(front_err_mm)}


def analyse_depth(sets: dict, estimates: dict, config: ProtocolConfig, box_size: dict | None = None) -> dict:
    """The depth method's errors for one box source: `estimates` name -> that source's
    `depth_estimates` entry for set `name`. Per set and pooled over HONEST_SETS (the figures to
    quote), counted by status (nothing is dropped silently); with `box_size` (`analyse`'s result for
    the same boxes), the box-size method's errors pooled over the same sets beside them."""
    standoff_m = config.shape.standoff_m
    result = {"sets": {}, "raw": {}}
    pooled = {k: [] for k in ("d", "signed", "pos", "comp", "plane", "front")}
    for name, arrays in sets.items():
        e = estimates[name]
        status = np.asarray(e["status"])
        counts = {"total": int(status.size), **{s: int((status == s).sum()) for s in DEPTH_STATUS}}
        ok = status == "ok"
        entry = {"measurements": counts}
        result["raw"][name] = {"status": status.tolist(), "points": np.asarray(e["points"]).tolist()}
        if ok.any():
            d = arrays["distance_cm"][ok]
            signed = 10.0 * (e["distance_cm"][ok] - d)
            delta = e["grip_pos"][ok] - arrays["handle_pos"][ok].astype(np.float64)
            pos = 1000.0 * np.linalg.norm(delta, axis=1)
            # Components in the camera frame: lateral (image right), vertical (image up), depth (backwards).
            comp = 1000.0 * np.einsum("ni,nij->nj", delta, arrays["camera_mat"][ok].astype(np.float64))
            plane = 1000.0 * (e["plane_distance_m"][ok] - arrays["door_distance_cm"][ok] / 100.0)
            front = 1000.0 * (e["front_standoff_m"][ok] - standoff_m)
            entry.update(_depth_errors(d, signed, pos, comp, plane, front))
            result["raw"][name].update(distance_cm=d.tolist(), distance_error_signed_mm=signed.tolist(),
                                       position_error_mm=pos.tolist())
            if name in HONEST_SETS:
                for key, value in zip(pooled, (d, signed, pos, comp, plane, front)):
                    pooled[key].append(value)
        result["sets"][name] = entry
    honest = [name for name in HONEST_SETS if name in sets]
    counts = {k: sum(result["sets"][name]["measurements"][k] for name in honest)
              for k in ("total", *DEPTH_STATUS)}
    result["honest"] = {"sets": honest, "measurements": counts}
    if pooled["d"]:
        cat = {k: np.concatenate(v) for k, v in pooled.items()}
        result["honest"].update(_depth_errors(cat["d"], cat["signed"], cat["pos"], cat["comp"], cat["plane"],
                                              cat["front"]))
        distance_median = result["honest"]["distance_error_mm"]["median_mm"]
        result["targets"] = {"distance_median_le_4mm": bool(distance_median <= DISTANCE_TARGET_MM)}
        at50 = result["honest"]["position_error_mm"].get("at_50cm")
        if at50:
            result["targets"].update(position_at_50cm_median_le_5mm=bool(at50["median_mm"] <= DEPTH_POSITION_TARGET_MM),
                                     position_at_50cm_max_le_5mm=bool(at50["max_mm"] <= DEPTH_POSITION_TARGET_MM))
    if box_size is not None:
        result["box_size_method_same_sets"] = _box_size_pooled(box_size, honest)
    return result


def _box_size_pooled(box_size: dict, names) -> dict:
    """The box-size method's per-image errors (`analyse`'s raw) pooled over sets `names`."""
    raw = [box_size["raw"][name] for name in names if "position_error_mm" in box_size["raw"].get(name, {})]
    if not raw:
        return {}
    d = np.concatenate([r["distance_cm"] for r in raw])
    dist = np.concatenate([r["distance_error_mm"] for r in raw])
    pos = np.concatenate([r["position_error_mm"] for r in raw])
    out = {"sets": [n for n in names if n in box_size["raw"]], "used": int(d.size),
           "distance_error_mm": _error_summary(dist, d), "position_error_mm": {"overall": _error_summary(pos, d)}}
    at50 = _at_50cm(pos, d)
    if at50:
        out["position_error_mm"]["at_50cm"] = at50
    return out


# ---------------------------------------------------------------------------------- figure
def write_figure(result: dict, path, title: str = "") -> Path:
    """The Figure 15 analogue from one box source's result (`analyse`): K against D to the handle's
    front with the fit and the pinhole line; K against D to the door face with its fit and the
    paper's curve; the other sets' distance and 3-D errors against D."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    raw = result["raw"]
    D, K = np.asarray(raw["fit_set"]["distance_cm"]), np.asarray(raw["fit_set"]["K"])
    levels = np.unique(D)
    means = np.array([K[D == d].mean() for d in levels])
    standoff = result["fit_door_face"]["standoff_cm"]
    grid = np.linspace(levels.min(), levels.max(), 200)
    fig = Figure(figsize=(15, 4.2))
    FigureCanvasAgg(fig)
    ax1, ax2, ax3 = fig.subplots(1, 3)
    for ax, shift, fit_key, label in ((ax1, 0.0, "fit", "D to the handle's front [cm]"),
                                      (ax2, standoff, "fit_door_face", "D to the door face [cm]")):
        f = result[fit_key]
        ax.scatter(D + shift, K, s=8, alpha=0.35, color="tab:blue", label="measurements")
        ax.plot(levels + shift, means, "o-", color="tab:blue", ms=3, lw=1, label="mean per distance")
        ax.plot(grid + shift, f["a"] * (grid + shift) ** f["b"], color="tab:red", lw=1.5,
                label=f"fit K = {f['a']:.3f}·D^{f['b']:.3f}")
        ax.set_xlabel(label)
        ax.set_ylabel("K = L / x")
        ax.grid(alpha=0.3)
    p = result["pinhole"]
    ax1.plot(grid, p["a"] * grid ** -1.0, "--", color="gray", lw=1, label=f"flat handle, pinhole K = {p['a']:.3f}/D")
    g = result["geometry"]
    ax1.plot(grid, g["a"] * grid ** g["b"], ":", color="black", lw=1.2,
             label=f"3-D silhouette, no pixels: {g['a']:.3f}·D^{g['b']:.3f}")
    pa, pb = result["paper"]["a"], result["paper"]["b"]
    ax2.plot(grid + standoff, pa * (grid + standoff) ** pb, "--", color="black", lw=1,
             label=f"paper K = {pa:.3f}·D^{pb:.3f}")
    for ax in (ax1, ax2):
        ax.legend(fontsize=8)
    floor_mm = 0.1  # errors below are drawn at the floor of the log axis
    for name, colours in (("check_set", ("tab:blue", "tab:orange")), ("between_set", ("tab:green", "tab:red"))):
        if name not in raw:
            continue
        chk = raw[name]
        Dc = np.asarray(chk["distance_cm"])
        ax3.scatter(Dc, np.maximum(chk["distance_error_mm"], floor_mm), s=8, alpha=0.5, color=colours[0],
                    label=f"distance error ({name.replace('_', ' ')})")
        ax3.scatter(Dc + 0.8, np.maximum(chk["position_error_mm"], floor_mm), s=8, alpha=0.5, marker="x",
                    color=colours[1], label=f"3-D error ({name.replace('_', ' ')})")
    ax3.axhline(DISTANCE_TARGET_MM, color="black", lw=1, ls="--", label="4 mm")
    ax3.axhline(POSITION_TARGET_MM, color="black", lw=1, ls=":", label="1 cm")
    ax3.set_xlabel("D to the handle's front [cm]")
    ax3.set_ylabel("error [mm]")
    ax3.set_yscale("log")
    ax3.set_ylim(bottom=0.8 * floor_mm)
    ax3.grid(alpha=0.3)
    ax3.legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def write_depth_figure(summary: dict, path, title: str = "") -> Path:
    """The distance error and the 3-D error against D, box-size method against depth method, for
    every box source of a run (`run_protocol`'s summary), over the honest sets: each measurement
    and each distance's median."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.2))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    floor_mm = 0.01  # errors below are drawn at the floor of the log axis
    # Line style last: the depth method's two box sources often give the same points (dashed over solid).
    styles = {("exact_boxes", "box size"): ("tab:blue", "o", "-"), ("detector", "box size"): ("tab:orange", "o", "-"),
              ("exact_boxes", "depth"): ("tab:green", "x", "-"), ("detector", "depth"): ("tab:red", "x", "--")}
    for source in ("exact_boxes", "detector"):
        if source not in summary or source not in summary.get("depth_method", {}):
            continue
        box_raw, depth_raw = summary[source]["raw"], summary["depth_method"][source]["raw"]
        for method, raw, keys in (("box size", box_raw, ("distance_error_mm", "position_error_mm")),
                                  ("depth", depth_raw, ("distance_error_signed_mm", "position_error_mm"))):
            parts = [raw[name] for name in HONEST_SETS if "position_error_mm" in raw.get(name, {})]
            if not parts:
                continue
            d = np.concatenate([p["distance_cm"] for p in parts])
            colour, marker, line = styles[(source, method)]
            label = f"{method}, {source.replace('_', ' ')}"
            for ax, key in zip(axes, keys):
                e = np.abs(np.concatenate([p[key] for p in parts]))
                levels = np.unique(d)
                ax.scatter(d, np.maximum(e, floor_mm), s=6, alpha=0.25, color=colour, marker=marker)
                ax.plot(levels, [max(np.median(e[d == v]), floor_mm) for v in levels], line, color=colour, lw=1.2,
                        label=label)
    axes[0].axhline(DISTANCE_TARGET_MM, color="black", lw=1, ls="--", label="4 mm")
    axes[1].axhline(DEPTH_POSITION_TARGET_MM, color="black", lw=1, ls="--", label="5 mm")
    for ax, what in zip(axes, ("distance error [mm]", "3-D error of the grip centre [mm]")):
        ax.set_xlabel("D to the handle's front [cm]")
        ax.set_ylabel(what)
        ax.set_yscale("log")
        ax.set_ylim(bottom=0.8 * floor_mm)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle((title + ": " if title else "") + "check and midway sets, lines: median per distance", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


# ---------------------------------------------------------------------------------- run_protocol
def run_protocol(resolution=DEFAULT_RESOLUTION, handle: str = "lever", per_distance: int = 10, seed: int = 0,
                 detect_fn=None, out_dir=None, *, distances_cm=None, batch: int = 38, renderer=None, log=None,
                 depth_noise_std_m_per_m2: float = 0.0) -> dict:
    """The protocol end to end: render a fit set (`seed`), a check set at the same distances
    (`seed + 1`) and a set midway between them (`seed + 2`: whole-pixel box lengths repeat at a
    distance, so a check on the fit's own grid flatters low resolutions), take boxes from
    segmentation (and from `detect_fn(images_u8) -> [(boxes, scores, classes)]` if given), fit on
    the first and report on all. For the lever, the depth method (`depth_estimates`) measures the
    same images from their depth, with each box source's boxes (`summary["depth_method"]`).
    With `out_dir`, writes `out_dir/positioning_fit_{W}x{H}.png`,
    `out_dir/data/positioning_{exact_boxes|detector}_{W}x{H}.json` (the summary returned) and, for
    the lever, `out_dir/positioning_depth_{W}x{H}.png`; with depth noise every name ends in
    `_depth_noise_{k}` (the box-size figures are the same as without it).

    `renderer` reuses a compiled `make_renderer(config)` whose config must equal this call's (up to
    the depth noise, which rendering does not see).
    """
    if not (isinstance(resolution, (tuple, list)) and len(resolution) == 2):
        raise ValueError(f"resolution must be (width, height) in pixels, got {resolution!r}")
    if detect_fn is not None and not callable(detect_fn):
        raise ValueError(f"detect_fn must be callable (images_u8 -> [(boxes, scores, classes)]), got {detect_fn!r}")
    W, H = resolution
    distances_cm = PAPER_DISTANCES_CM if distances_cm is None else tuple(float(d) for d in distances_cm)
    config = ProtocolConfig(handle=handle, width=W, height=H, per_distance=per_distance, batch=batch,
                            distances_cm=distances_cm, depth_noise_std_m_per_m2=depth_noise_std_m_per_m2)
    check_int("seed", seed, 0, 2**31 - 2)
    with_depth = handle == "lever"  # the depth method knows a lever's shape only
    say = log or (lambda _msg: None)
    t0 = time.perf_counter()
    if renderer is None:
        renderer = make_renderer(config)
    elif dataclasses.replace(renderer.protocol, depth_noise_std_m_per_m2=config.depth_noise_std_m_per_m2) != config:
        raise ValueError(f"renderer was built for {renderer.protocol}, not for this call's {config}")
    t_build = time.perf_counter() - t0
    intr = renderer.intrinsics
    kept, skipped = usable_distances(config, renderer.mj_model, intr)
    if skipped:
        say(f"{handle}: skipping {skipped} cm (the handle does not fit the {W}x{H} view there)")
    midway = [0.5 * (a + b) for a, b in itertools.pairwise(kept)]
    plan = [("fit_set", seed, kept), ("check_set", seed + 1, kept)]
    if midway:
        plan.append(("between_set", seed + 2, midway))
    sets, render_s = {}, {}
    for name, s, distances in plan:
        say(f"{name} (seed {s}): {len(distances)} distances x {per_distance} at {W}x{H}")
        t = time.perf_counter()
        sets[name] = render_protocol(renderer, s, distances, keep_images=detect_fn is not None, log=log,
                                     keep_depth=with_depth)
        render_s[name] = time.perf_counter() - t
    summary = {
        "protocol": "paper §5.1: camera parallel to the door, K = L / x against D, K = a·D^b",
        "config": dataclasses.asdict(config),
        "sets": {name: {"seed": s, "distances_cm": list(distances)} for name, s, distances in plan},
        "intrinsics": {"width": W, "height": H, "fovy_deg": intr.fovy_deg, "focal_px": intr.focal_px},
        "distance_definition": "D = camera to the handle's front (the grip's face towards the camera); "
                               "door face = D + standoff",
        "length_definition": f"L = box extent along the handle's axis ({config.shape.along}), x = image size along it",
        "skipped_distances_cm": skipped,
        "grip_behind_front_m": grip_behind_front_m(renderer.mj_model, handle),
        "exact_boxes": analyse(sets, {name: (a["boxes"], a["has_box"]) for name, a in sets.items()}, config, intr,
                               renderer.mj_model),
    }
    if detect_fn is not None:
        class_index = handle_scene.HANDLE_TYPES.index(handle)
        found_boxes = {}
        t = time.perf_counter()
        for name, arrays in sets.items():
            detections = detect_fn(arrays["images"])
            if len(detections) != len(arrays["images"]):
                raise ValueError(f"detect_fn returned {len(detections)} results for {len(arrays['images'])} images")
            found_boxes[name] = detector_boxes(detections, class_index)
        detect_s = time.perf_counter() - t
        det = analyse(sets, found_boxes, config, intr, renderer.mj_model)
        from door_rl.perception.detector import iou_and_giou  # flax, needed only here

        ious = []
        for name, arrays in sets.items():
            boxes, found = found_boxes[name]
            both = found & arrays["has_box"]
            ious.append(iou_and_giou(boxes[both], arrays["boxes"][both].astype(np.float64), xp=np)[0])
        ious = np.concatenate(ious)
        det["iou_with_exact_box"] = {"median": float(np.median(ious)) if ious.size else None,
                                     "min": float(ious.min()) if ious.size else None}
        det["detect_s"] = detect_s
        summary["detector"] = det
    depth_s = None
    if with_depth:
        t = time.perf_counter()
        sources = {"exact_boxes": {name: (a["boxes"], a["has_box"]) for name, a in sets.items()}}
        if detect_fn is not None:
            sources["detector"] = found_boxes
        seeds = {name: s for name, s, _ in plan}  # the depth noise's too
        per_set = {name: depth_estimates(arrays, {src: b[name] for src, b in sources.items()}, config, intr, seeds[name])
                   for name, arrays in sets.items()}
        if detect_fn is not None:
            # The detector's box only has to hold the lever once grown: how often it holds the exact box.
            held = [_grown_box_holds(found_boxes[name][0][found_boxes[name][1]],
                                     sets[name]["boxes"][found_boxes[name][1]]) for name in HONEST_SETS if name in sets]
            box_cover = {"sets": [name for name in HONEST_SETS if name in sets],
                         "detector_boxes": int(sum(h.size for h in held)),
                         "grown_box_holds_exact_box": int(sum(h.sum() for h in held))}
        summary["depth_method"] = {
            "what": "D and the grip's centre from the depth pixels in the box (grown by a fifth each way) standing "
                    f"{100 * handle_depth.STEP_M:g}-{100 * handle_depth.FAR_M:g} cm out of the door plane fitted to "
                    "the same depth image (door_plane.fit_door_plane); D = plane distance - the lever front's standout "
                    "(95th percentile of the points' standout), grip centre = middle of the lever's ends "
                    "(1st / 99th percentiles along it) on its axis (front - radius) at the points' median height",
            "depth_noise_std_m_per_m2": config.depth_noise_std_m_per_m2,
            "handle_points": {"step_m": handle_depth.STEP_M, "far_m": handle_depth.FAR_M, "box_grown_by": 0.2,
                              "min_points": handle_depth.MIN_POINTS},
            "honest_sets": list(HONEST_SETS),
            **({"detector_box_cover": box_cover} if detect_fn is not None else {}),
            **{src: analyse_depth(sets, {name: per_set[name][src] for name in sets}, config, summary[src])
               for src in sources},
        }
        depth_s = time.perf_counter() - t
    else:
        summary["depth_method"] = {"skipped": f"the depth method is lever-only (it knows a lever's shape), "
                                              f"not run for the {handle}"}
    summary["timing_s"] = {"renderer_build": t_build, **{f"render_{k}": v for k, v in render_s.items()},
                           "images": {name: int(a["distance_cm"].size) for name, a in sets.items()},
                           **({"depth_method": depth_s} if depth_s is not None else {}),
                           "note": "render_fit_set includes compiling the renderer's jit"}
    summary["provenance"] = _provenance()
    if out_dir is not None:
        out = Path(out_dir)
        source = "detector" if detect_fn is not None else "exact_boxes"
        # A run with depth noise has the same box-size figures: its own names keep both runs.
        noise = f"_depth_noise_{config.depth_noise_std_m_per_m2:g}" if config.depth_noise_std_m_per_m2 else ""
        json_path = out / "data" / f"positioning_{source}_{W}x{H}{noise}.json"
        json_path.parent.mkdir(parents=True, exist_ok=True)
        shown = summary.get("detector", summary["exact_boxes"])
        title = f"{handle}, {W}x{H}, {'detector' if detect_fn is not None else 'exact segmentation'} boxes"
        suffix = "_detector" if detect_fn is not None else ""
        png = write_figure(shown, out / f"positioning_fit_{W}x{H}{suffix}{noise}.png", title)
        summary["files"] = {"json": str(json_path), "png": str(png)}
        if with_depth:
            depth_png = write_depth_figure(summary, out / f"positioning_depth_{W}x{H}{noise}.png",
                                           f"{handle}, {W}x{H}, box size against depth"
                                           + (f", depth noise {config.depth_noise_std_m_per_m2:g}·z²" if noise else ""))
            summary["files"]["depth_png"] = str(depth_png)
        json_path.write_text(json.dumps({k: v for k, v in summary.items() if k != "files"}, indent=1))
        say(f"wrote {json_path} and {', '.join(v for k, v in summary['files'].items() if k != 'json')}")
    say(format_summary(summary))
    return summary


def run(*args, **kwargs) -> dict:
    """Deprecated name of `run_protocol` (renamed 2026-12; this alias goes in the release after next)."""
    import warnings

    warnings.warn("door_rl.perception.protocol.run is now run_protocol; the old name goes in a later release",
                  DeprecationWarning, stacklevel=2)
    return run_protocol(*args, **kwargs)


def _provenance() -> dict:
    import os
    import platform

    import jax

    return {"date": datetime.date.today().isoformat(), "jax_backend": jax.default_backend(),
            "device": str(jax.devices()[0].device_kind), "platform": platform.platform(), "cpu_count": os.cpu_count()}


def format_summary(summary: dict) -> str:
    """A few lines of the run's figures."""
    lines = []
    for source in ("exact_boxes", "detector"):
        if source not in summary:
            continue
        r = summary[source]
        d = r["distance_error_mm"]
        lines.append(f"{source}: K = {r['fit']['a']:.3f}·D^{r['fit']['b']:.4f} (D to the handle's front; "
                     f"to the door face: {r['fit_door_face']['a']:.3f}·D^{r['fit_door_face']['b']:.4f}; "
                     f"paper {r['paper']['a']}·D^{r['paper']['b']}; "
                     f"silhouette without pixels b = {r['geometry']['b']:.4f})")
        for name in d:
            e, m = d[name]["per_image"], d[name]["per_distance_mean_K"]
            lines.append(f"  distance error, {name}: per image median {e['median_mm']:.2f} mean {e['mean_mm']:.2f} "
                         f"max {e['max_mm']:.2f} mm; on per-distance means of K: median {m['median_mm']:.2f} "
                         f"max {m['max_mm']:.2f} mm")
            p = r["position_error_mm"].get(name)
            if p is not None:
                at50 = p.get("at_50cm")
                at50_text = f", at 50 cm median {at50['median_mm']:.2f} max {at50['max_mm']:.2f} mm" if at50 else ""
                lines.append(f"  3-D error, {name}: median {p['overall']['median_mm']:.2f} "
                             f"max {p['overall']['max_mm']:.2f} mm{at50_text}")
        lines.append(f"  measurements {r['measurements']}")
        lines.append(f"  targets {r['targets']}")
    depth = summary.get("depth_method", {})
    if "skipped" in depth:
        lines.append(f"depth method: {depth['skipped']}")
    for source in ("exact_boxes", "detector"):
        if source not in depth:
            continue
        h = depth[source]["honest"]
        lines.append(f"depth method, {source} (depth noise {depth['depth_noise_std_m_per_m2']:g}·z², "
                     f"{' + '.join(h['sets'])}): measurements {h['measurements']}")
        if "distance_error_mm" in h:
            d, p = h["distance_error_mm"], h["position_error_mm"]
            at50 = p.get("at_50cm")
            at50_text = f", at 50 cm median {at50['median_mm']:.2f} max {at50['max_mm']:.2f} mm" if at50 else ""
            lines.append(f"  distance error median {d['median_mm']:.2f} p90 {d['p90_mm']:.2f} max {d['max_mm']:.2f} mm; "
                         f"3-D error median {p['overall']['median_mm']:.2f} p90 {p['overall']['p90_mm']:.2f} "
                         f"max {p['overall']['max_mm']:.2f} mm{at50_text}")
            lines.append(f"  targets {depth[source]['targets']}")
    return "\n".join(lines)


def parse_resolution(text: str):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise ValueError(f"resolution must look like 320x240, got {text!r}") from err
    return w, h


def main(argv=None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m door_rl.perception.protocol", description=__doc__.split("\n")[0])
    parser.add_argument("--resolution", action="append", default=None,
                        help="WxH, repeatable (default {}x{})".format(*DEFAULT_RESOLUTION))
    parser.add_argument("--handle", default="lever", choices=handle_scene.HANDLE_TYPES)
    parser.add_argument("--per-distance", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch", type=int, default=38)
    parser.add_argument("--out", default=None, help="folder for the PNG (and data/ for the JSON)")
    parser.add_argument("--depth-noise", type=float, default=0.0, metavar="K",
                        help="the depth method's depth noise: std K·z² per pixel, K in [0, 0.02] 1/m (default 0)")
    args = parser.parse_args(argv)
    for resolution in map(parse_resolution, args.resolution) if args.resolution else [DEFAULT_RESOLUTION]:
        run_protocol(resolution, args.handle, args.per_distance, args.seed, out_dir=args.out, batch=args.batch,
                     log=print, depth_noise_std_m_per_m2=args.depth_noise)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
