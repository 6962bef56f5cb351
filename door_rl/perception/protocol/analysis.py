"""The box-size method's analysis: boxes from a detector's output, K = L / x, the fit K = a·D^b and
its distance and 3-D position errors on every set (`analyse`), and the error figures the depth
method reports the same way (`error_summary`, `components`, `at_50cm`).

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import itertools

import numpy as np

from door_rl.perception import positioning
from door_rl.perception import scene as handle_scene
from door_rl.perception.camera import CameraIntrinsics, camera_to_world
from door_rl.perception.protocol.config import (BAND_EDGES_CM, DISTANCE_TARGET_MM, POSITION_TARGET_MM,
                                                ProtocolConfig)
from door_rl.perception.protocol.geometry import geometric_ratio, grip_behind_front_m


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


def error_summary(errors_mm, distance_cm) -> dict:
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


def components(x) -> dict:
    """Camera-frame components [3] by name: lateral (image right), vertical (image up), depth (backwards)."""
    return dict(zip(("lateral", "vertical", "depth"), np.asarray(x).tolist()))


def at_50cm(errors_mm, distance_cm, components_mm=None, p90: bool = True) -> dict:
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
        out["components_median_signed_mm"] = components(np.median(np.asarray(components_mm)[at50], 0))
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
                     "power_law_misfit_mm": error_summary(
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
        result["distance_error_mm"][name] = {"per_image": error_summary(distance_err, d),
                                            "per_distance_mean_K": error_summary(mean_err, levels)}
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
        position = {"overall": error_summary(err_mm, d),
                    "components_median_signed_mm": components(np.median(comp_mm, 0)),
                    "components_median_abs_mm": components(np.median(np.abs(comp_mm), 0))}
        at50 = at_50cm(err_mm, d, comp_mm, p90=False)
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
