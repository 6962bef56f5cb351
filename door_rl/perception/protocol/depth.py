"""The depth method on the protocol's images (lever only): the depth sensor's noise, the door plane
fitted to each depth image, D and the grip's centre from the handle's points in the box
(`depth_estimates`), and their errors (`analyse_depth`).

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import numpy as np

from door_rl.perception import door_plane, handle_depth
from door_rl.perception import scene as handle_scene
from door_rl.perception.camera import CameraIntrinsics
from door_rl.perception.protocol.analysis import at_50cm, components, error_summary
from door_rl.perception.protocol.config import DEPTH_POSITION_TARGET_MM, DISTANCE_TARGET_MM, ProtocolConfig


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


def grown_box_holds(boxes, inner, grow: float = 0.2) -> np.ndarray:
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
    position = {"overall": error_summary(position_err_mm, d),
                "components_median_signed_mm": components(np.median(components_mm, 0)),
                "components_median_abs_mm": components(np.median(np.abs(components_mm), 0))}
    at50 = at_50cm(position_err_mm, d, components_mm)
    if at50:
        position["at_50cm"] = at50
    return {"distance_error_mm": {**error_summary(np.abs(distance_signed_mm), d),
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
           "distance_error_mm": error_summary(dist, d), "position_error_mm": {"overall": error_summary(pos, d)}}
    at50 = at_50cm(pos, d)
    if at50:
        out["position_error_mm"]["at_50cm"] = at50
    return out
