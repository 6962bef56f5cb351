"""The protocol end to end (`run_protocol`): render the sets, take boxes from segmentation and a
detector, analyse both methods, write the JSON summary and the figures; `format_summary` is its
few lines of figures.

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import dataclasses
import datetime
import itertools
import json
import time
from pathlib import Path

import numpy as np

from door_rl.perception import handle_depth
from door_rl.perception import scene as handle_scene
from door_rl.perception.protocol.analysis import analyse, detector_boxes
from door_rl.perception.protocol.config import DEFAULT_RESOLUTION, PAPER_DISTANCES_CM, ProtocolConfig
from door_rl.perception.protocol.depth import HONEST_SETS, analyse_depth, depth_estimates, grown_box_holds
from door_rl.perception.protocol.figures import write_depth_figure, write_figure
from door_rl.perception.protocol.geometry import grip_behind_front_m, usable_distances
from door_rl.perception.protocol.render import make_renderer, render_protocol
from door_rl.validation import check_int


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
            held = [grown_box_holds(found_boxes[name][0][found_boxes[name][1]],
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
