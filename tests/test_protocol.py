"""The rendered positioning protocol (§5.1): the scene it renders is the one it defines, the exact
boxes agree with the handle's geometry, the fit's exponent is the one the 3-D lever predicts,
the inverted fit and the box give the distance and the grip's position to within what the
resolution allows, a detector's boxes go through the same analysis, and bad arguments are named.

One small renderer (160x120, 5 distances x 2 measurements) serves the whole file."""

import json

import numpy as np
import pytest

from door_rl.perception import camera, positioning, protocol
from door_rl.perception import scene as handle_scene

CONFIG = protocol.ProtocolConfig(width=160, height=120, per_distance=2, batch=10,
                                 distances_cm=(10.0, 25.0, 50.0, 75.0, 100.0))


@pytest.fixture(scope="module")
def renderer():
    return protocol.make_renderer(CONFIG)


@pytest.fixture(scope="module")
def sets(renderer):
    # The fit set, the check set and the set midway between the distances, as `run(seed=0)` renders them.
    return {"fit_set": protocol.render_protocol(renderer, seed=0),
            "check_set": protocol.render_protocol(renderer, seed=1),
            "between_set": protocol.render_protocol(renderer, seed=2, distances_cm=[17.5, 37.5, 62.5, 87.5])}


@pytest.fixture(scope="module")
def fitted(renderer, sets):
    fit_set = sets["fit_set"]
    K = protocol.length_ratio(fit_set["boxes"], "lever", renderer.intrinsics)
    return positioning.fit_power_law(fit_set["distance_cm"], K)


def _camera_frame(points, arrays):
    return np.stack([camera.world_to_camera(p, arrays["camera_pos"][i], arrays["camera_mat"][i])
                     for i, p in enumerate(points)])


def test_the_view_check_follows_the_handles_geometry(renderer):
    m, intr = renderer.mj_model, renderer.intrinsics
    kept, skipped = protocol.usable_distances(CONFIG, m, intr)
    assert kept == list(CONFIG.distances_cm) and skipped == []
    # The lever fits at 10 cm with the protocol's 3 mm placement error there, not with 1 cm.
    assert protocol.handle_fits_view(m, intr, "lever", 10.0, float(CONFIG.offset_bound_m(10.0)), 0.5)
    assert not protocol.handle_fits_view(m, intr, "lever", 10.0, 0.01, 0.5)
    # The 25 cm pull bar, upright in a 4:3 image, is cut below 25 cm.
    bar = protocol.ProtocolConfig(handle="pull_bar", width=160, height=120)
    _, bar_skipped = protocol.usable_distances(bar, m, intr)
    assert bar_skipped == [10.0, 15.0, 20.0]


def test_the_rendered_scene_is_the_protocols(renderer, sets):
    fit_set = sets["fit_set"]
    D = fit_set["distance_cm"]
    np.testing.assert_array_equal(D, np.repeat(CONFIG.distances_cm, 2))
    standoff_cm = 100 * handle_scene.SHAPES["lever"].standoff_m
    np.testing.assert_allclose(fit_set["door_distance_cm"], D + standoff_cm, atol=1e-3)
    # The grip's centre lies D plus the bar's radius in front of the camera, near the optical axis.
    grip = _camera_frame(fit_set["handle_pos"], fit_set)
    behind = protocol.grip_behind_front_m(renderer.mj_model, "lever")
    assert behind == pytest.approx(handle_scene.LEVER_RADIUS_M)
    np.testing.assert_allclose(-grip[:, 2], D / 100 + behind, atol=2e-4)
    assert np.all(np.abs(grip[:, :2]) <= CONFIG.offset_bound_m(D)[:, None] + 0.01 * -grip[:, 2:])
    # Looking straight at the door up to the sub-degree pose error.
    turn = np.max(np.abs(fit_set["camera_mat"] - protocol.STRAIGHT_CAMERA_MAT))
    assert turn < 1.5 * np.radians(CONFIG.angle_error_deg)
    assert fit_set["has_box"].all() and not fit_set["clipped"].any()


def test_exact_box_lengths_agree_with_the_silhouette_geometry(renderer, sets):
    # Whole-pixel segmentation boxes against the exact silhouette of the rose, neck and bar:
    # a box's two edges each round by less than a pixel (and the pose errors move them a little).
    for arrays in sets.values():
        K = protocol.length_ratio(arrays["boxes"], "lever", renderer.intrinsics)
        K_geometry = protocol.geometric_ratio(renderer.mj_model, renderer.intrinsics, "lever", arrays["distance_cm"])
        assert np.max(np.abs(K - K_geometry)) * CONFIG.width <= 1.5


def test_the_fit_has_the_exponent_the_3d_lever_predicts(renderer, sets, fitted):
    fit_set = sets["fit_set"]
    levels = np.array(CONFIG.distances_cm)
    K_geometry = protocol.geometric_ratio(renderer.mj_model, renderer.intrinsics, "lever", levels)
    b_geometry = positioning.fit_power_law(levels, K_geometry).b
    # Rendered fits over seeds 0-6 gave b in [-0.937, -0.927] against -0.933 for the silhouette:
    # whole pixels move b by about 0.005 here; 0.02 leaves room for the check of other seeds.
    assert fitted.b == pytest.approx(b_geometry, abs=0.02)
    # Near the pinhole's -1 but above it: the rose, 6 cm behind the bar, widens the box more
    # (relative to its length) far away than close up.
    assert -1.0 < fitted.b < -0.9
    # Measured to the door face instead, K ~ 1 / (D_door - standoff) steepens the power law.
    K = protocol.length_ratio(fit_set["boxes"], "lever", renderer.intrinsics)
    door_fit = positioning.fit_power_law(fit_set["door_distance_cm"], K)
    assert door_fit.b < -1.1


@pytest.mark.parametrize("name", ["check_set", "between_set"])
def test_the_inverted_fit_returns_the_distances(renderer, sets, fitted, name):
    arrays = sets[name]
    D = arrays["distance_cm"]
    K = protocol.length_ratio(arrays["boxes"], "lever", renderer.intrinsics)
    errors_mm = positioning.distance_errors_mm(fitted, D, K)
    one_px_mm = protocol.one_pixel_mm(fitted, D, CONFIG.width)
    # The bound is a pixel of box length (4.4 mm at 25 cm, 66 mm at 1 m at 160 px); over seeds
    # 0-6 the worst error was 1.9 pixels' worth (a pixel of box error, the power law's misfit of
    # the real curve, up to 5 mm at 50 cm, and the fit's own error from ten whole-pixel boxes).
    assert np.all(errors_mm <= 2.0 * one_px_mm + 2.0), (errors_mm, one_px_mm)
    if name == "check_set":  # at 10 cm a pixel is 0.7 mm, and the fit set has the same distance
        assert np.all(errors_mm[D == 10.0] < 1.0)


def test_the_grips_position_from_its_exact_box(renderer, sets, fitted):
    check_set = sets["check_set"]
    D = check_set["distance_cm"]
    behind = protocol.grip_behind_front_m(renderer.mj_model, "lever")
    est = protocol.positions_world(check_set["boxes"], check_set, fitted, "lever", renderer.intrinsics, behind)
    truth = check_set["handle_pos"].astype(np.float64)
    err_mm = 1000 * (_camera_frame(est, check_set) - _camera_frame(truth, check_set))
    truth_mm = 1000 * _camera_frame(truth, check_set)
    # The check set has offsets large enough that a wrong sign would show (checked on the data).
    assert np.abs(truth_mm[D <= 50, 0]).max() > 5 and np.abs(truth_mm[:, 1]).max() > 8
    # Lateral: the box centre is the middle of rose-to-tip, up to 9.5 mm towards the rose from the
    # bar's centre far away, none at 10 cm where the rose projects inside the bar.
    assert np.all(np.abs(err_mm[:, 0]) < 12) and np.all(np.abs(err_mm[D <= 25, 0]) < 4)
    assert np.all(err_mm[D >= 50, 0] < 0)  # the rose's side of the grip (a lever pointing +x)
    assert np.all(np.abs(err_mm[:, 1]) < 5)
    # Depth: the inverted fit's distance error, bounded as in the test above.
    one_px_mm = protocol.one_pixel_mm(fitted, D, CONFIG.width)
    assert np.all(np.abs(err_mm[:, 2]) <= 2.0 * one_px_mm + 3.0)
    assert np.all(np.linalg.norm(err_mm[D <= 25], axis=1) < 10)


def test_detector_boxes_run_through_the_same_analysis(renderer, sets, tmp_path):
    lever, knob = handle_scene.HANDLE_TYPES.index("lever"), handle_scene.HANDLE_TYPES.index("knob")
    stored = [(a["images"][i], a["boxes"][i]) for a in sets.values() for i in range(len(a["boxes"]))]
    calls = []

    def detect_fn(images):
        # A detector that pads the exact box by a pixel a side, also sees a "knob" with a higher
        # score and a worse lever box, and misses the first image of the check set.
        calls.append(len(images))
        out = []
        for image in images:
            box = next(b for im, b in stored if np.array_equal(im, image))
            if len(calls) == 2 and not out:
                out.append((np.zeros((0, 4)), np.zeros(0), np.zeros(0, int)))
                continue
            boxes = np.stack([box + [-1, -1, 1, 1], box + [-20, 0, -20, 0], [0, 0, 5, 5]])
            out.append((boxes, np.array([0.8, 0.3, 0.99]), np.array([lever, lever, knob])))
        return out

    summary = protocol.run_protocol((160, 120), "lever", per_distance=2, seed=0, detect_fn=detect_fn, out_dir=tmp_path,
                                    distances_cm=CONFIG.distances_cm, batch=CONFIG.batch, renderer=renderer)
    # The fit set, the check set and the set midway between the distances (17.5, 37.5, ... cm).
    assert calls == [10, 10, 8]
    assert summary["sets"]["between_set"]["distances_cm"] == [17.5, 37.5, 62.5, 87.5]
    exact, det = summary["exact_boxes"], summary["detector"]
    assert det["measurements"]["fit_set"]["missing"] == 0 and det["measurements"]["check_set"]["missing"] == 1
    assert det["measurements"]["check_set"]["used"] == 9 and exact["measurements"]["check_set"]["used"] == 10
    # The padded box was taken (not the knob, not the lower-scoring lever box): two pixels longer.
    np.testing.assert_allclose(det["raw"]["fit_set"]["K"], np.array(exact["raw"]["fit_set"]["K"]) + 2 / 160, atol=1e-9)
    assert 0.5 < det["iou_with_exact_box"]["min"] < det["iou_with_exact_box"]["median"] < 1.0
    # Padding adds a constant to L, which flattens the power law (b towards 0), as documented.
    assert det["fit"]["b"] > exact["fit"]["b"]
    written = json.loads((tmp_path / "data" / "positioning_detector_160x120.json").read_text())
    assert written["detector"]["fit"] == det["fit"] and written["skipped_distances_cm"] == []
    png = (tmp_path / "positioning_fit_160x120_detector.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    # The depth method on the same images with both box sources, every measurement counted. The
    # renderer's depth is exact, so D (door plane fitted to the depth, less the lever front's
    # standout) is good to well under a millimetre to 1 m (past the 1 m the parent's depth read
    # would clamp at), and the grip's centre to a few (30 handle points at 1 m at 160 px).
    depth = written["depth_method"]
    assert depth["depth_noise_std_m_per_m2"] == 0.0 and depth["honest_sets"] == ["check_set", "between_set"]
    for source, missing in (("exact_boxes", 0), ("detector", 1)):
        honest = depth[source]["honest"]
        assert honest["measurements"] == {"total": 18, "ok": 18 - missing, "no_box": missing, "clipped": 0,
                                          "no_door_plane": 0, "too_few_points": 0}
        assert honest["distance_error_mm"]["max_mm"] < 1.0
        assert honest["position_error_mm"]["overall"]["max_mm"] < 5.0
        assert depth[source]["targets"]["distance_median_le_4mm"]
        # The box-size method's errors on the same sets, beside it.
        same = depth[source]["box_size_method_same_sets"]
        assert same["used"] == 18 - missing and same["distance_error_mm"]["median_mm"] > 1.0
    # The padded boxes, grown by a fifth, hold the exact ones (the 17 found in the check and midway sets).
    assert depth["detector_box_cover"] == {"sets": ["check_set", "between_set"], "detector_boxes": 17,
                                           "grown_box_holds_exact_box": 17}
    assert (tmp_path / "positioning_depth_160x120.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="ProtocolConfig.handle must be one of"):
        protocol.run_protocol(handle="door_knocker")
    with pytest.raises(ValueError, match=r"ProtocolConfig.per_distance must be an integer in \[1, 10000\]"):
        protocol.run_protocol(per_distance=0)
    with pytest.raises(ValueError, match="resolution must be"):
        protocol.run_protocol(resolution="320x240")
    with pytest.raises(ValueError, match="CameraIntrinsics.width"):
        protocol.run_protocol(resolution=(0, 240))
    with pytest.raises(ValueError, match="detect_fn must be callable"):
        protocol.run_protocol(detect_fn="yolo")
    with pytest.raises(ValueError, match=r"ProtocolConfig.distances_cm\[1\] must be in \[5, 300\]"):
        protocol.ProtocolConfig(distances_cm=(10.0, 1.0))
    with pytest.raises(ValueError, match="seed must be"):
        protocol.run_protocol(seed=-1)


def test_the_old_name_run_still_works_with_a_deprecation_warning():
    # protocol.run was renamed run_protocol; the alias stays for one release.
    with pytest.warns(DeprecationWarning, match="run_protocol"), pytest.raises(ValueError, match="seed must be"):
        protocol.run(seed=-1)


def test_a_set_without_boxes_is_counted_and_a_fit_needs_two_distances(renderer, sets):
    boxes = {name: (a["boxes"], a["has_box"]) for name, a in sets.items()}
    boxes["between_set"] = (np.zeros_like(sets["between_set"]["boxes"]), np.zeros(8, bool))
    result = protocol.analyse(sets, boxes, CONFIG, renderer.intrinsics, renderer.mj_model)
    assert result["measurements"]["between_set"] == {"used": 0, "missing": 8, "clipped": 0}
    assert "between_set" not in result["distance_error_mm"] and "check_set" in result["position_error_mm"]
    only_10cm = sets["fit_set"]["distance_cm"] == 10.0
    boxes["fit_set"] = (sets["fit_set"]["boxes"], only_10cm)
    with pytest.raises(ValueError, match="2 usable boxes in the fit set: need boxes at two distances"):
        protocol.analyse(sets, boxes, CONFIG, renderer.intrinsics, renderer.mj_model)
