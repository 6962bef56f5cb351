"""Cross-checks against the reference implementations: COCO mAP against pycocotools, the IQM
and its stratified bootstrap against rliable, GAE against a loop written from its definition.

Each reference is computed here, from pycocotools, rliable or numpy, never from the door_rl
function it checks; door_rl only produces the number under test. pycocotools and rliable are
dev dependencies and are imported unconditionally: a missing one is an error, not a skip.
(rliable 1.2.0's `library` imports arch, and arch 7.2 does not import under pandas 3.)

What "the same" means in each case is in the tests' docstrings.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval
from rliable import library as rly
from rliable import metrics as rly_metrics

from door_rl.algos.gae import compute_gae
from door_rl.perception import detector as det
from door_rl.training import stats

KEPT_DETECTOR = Path(__file__).resolve().parent.parent / "trained" / "handle_detector"


# ----------------------------------------------------------------------------- COCO mAP
def _coco_map(detections, ground_truth, num_classes):
    """pycocotools' AP of door_rl-style inputs (per image: boxes (u0, v0, u1, v1), scores,
    classes; ground truth: boxes, classes), with bbox IoU, iscrowd 0, area range 'all' and
    maxDets 100. Returns (mAP@0.5, mAP@0.5:0.95, {class: (AP@0.5, AP@0.5:0.95)}), the classes
    without ground truth left out, as COCOeval leaves them out of its means."""
    def xywh(b):
        return [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])]

    gt = {"images": [{"id": i + 1} for i in range(len(ground_truth))],
          "categories": [{"id": c + 1} for c in range(num_classes)], "annotations": []}
    for i, (boxes, classes) in enumerate(ground_truth):
        for b, c in zip(np.asarray(boxes, np.float64).reshape(-1, 4), classes):
            x, y, w, h = xywh(b)
            gt["annotations"].append({"id": len(gt["annotations"]) + 1, "image_id": i + 1, "category_id": int(c) + 1,
                                      "bbox": [x, y, w, h], "area": w * h, "iscrowd": 0})
    results = [{"image_id": i + 1, "category_id": int(c) + 1, "bbox": xywh(b), "score": float(s)}
               for i, (boxes, scores, classes) in enumerate(detections)
               for b, s, c in zip(np.asarray(boxes, np.float64).reshape(-1, 4), scores, classes)]
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools reports progress on stdout
        coco_gt = COCO()
        coco_gt.dataset = gt
        coco_gt.createIndex()
        ev = COCOeval(coco_gt, coco_gt.loadRes(results), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    p = ev.params
    assert p.areaRngLbl[0] == "all" and p.maxDets[-1] == 100 and len(p.recThrs) == 101 and len(p.iouThrs) == 10
    precision = ev.eval["precision"][:, :, :, 0, -1]  # [IoU threshold, recall point, class] at 'all', 100
    per_class = {}
    for c in range(num_classes):
        if np.all(precision[:, :, c] > -1):
            ap = precision[:, :, c].mean(axis=1)
            per_class[c] = (float(ap[0]), float(ap.mean()))
        else:
            assert np.all(precision[:, :, c] == -1)  # no ground truth of this class
    return float(ev.stats[1]), float(ev.stats[0]), per_class


def _iou_matrix(a, b):
    a, b = np.asarray(a, np.float64).reshape(-1, 1, 4), np.asarray(b, np.float64).reshape(1, -1, 4)
    w = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    h = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    area = lambda x: (x[..., 2] - x[..., 0]) * (x[..., 3] - x[..., 1])
    return w * h / (area(a) + area(b) - w * h)


def _assert_comparable(detections, ground_truth):
    """The two AP implementations differ only where a detection's IoU with a box lies on an IoU
    threshold (door_rl compares with 0.9, pycocotools with np.linspace's 0.8999999999999999,
    and both read an IoU computed in their own rounding) or ties between two boxes of its class
    (door_rl matches the first, pycocotools the last). Cases used here must avoid both."""
    thresholds = np.linspace(0.5, 0.95, 10)
    for (boxes, _, classes), (gt_boxes, gt_classes) in zip(detections, ground_truth):
        for b, c in zip(np.asarray(boxes).reshape(-1, 4), classes):
            same = np.asarray(gt_boxes).reshape(-1, 4)[np.asarray(gt_classes) == c]
            if not len(same):
                continue
            iou = _iou_matrix(b, same)[0]
            assert np.min(np.abs(iou[:, None] - thresholds[None])) > 1e-6, (b, iou)
            top = np.sort(iou)[::-1]
            assert len(top) < 2 or top[0] < 0.5 or top[0] - top[1] > 1e-6, (b, iou)


def _assert_same_ap(detections, ground_truth, num_classes):
    _assert_comparable(detections, ground_truth)
    ours = det.average_precision(detections, ground_truth, num_classes)
    map50, map50_95, per_class = _coco_map(detections, ground_truth, num_classes)
    assert ours["map50"] == pytest.approx(map50, abs=1e-12)
    assert ours["map50_95"] == pytest.approx(map50_95, abs=1e-12)
    for c in range(num_classes):
        if c in per_class:
            assert (ours["per_class"][c]["ap50"], ours["per_class"][c]["ap50_95"]) == pytest.approx(per_class[c], abs=1e-12), c
        else:  # a class without ground truth is out of the mean in both
            assert np.isnan(ours["per_class"][c]["ap50"]) and np.isnan(ours["per_class"][c]["ap50_95"]), c
    return ours


def _boxes(*rows):
    return np.array(rows, np.float64).reshape(-1, 4)


# Five images, four classes (class 3 has detections but no ground truth). Detections are listed
# out of score order on purpose: both implementations must sort them.
HAND_GT = [
    (_boxes([10, 10, 60, 40], [100, 50, 130, 80]), np.array([0, 1])),
    (_boxes([50, 20, 65, 120], [150, 60, 210, 90]), np.array([2, 0])),
    (_boxes([30, 30, 62, 62], [80, 30, 112, 62]), np.array([1, 1])),  # the second knob is never found
    (_boxes(), np.zeros(0, int)),  # no object
    (_boxes([20, 100, 90, 125]), np.array([0])),  # no detection at all
]
HAND_DETECTIONS = [
    (_boxes([14, 8, 58, 44], [12, 11, 61, 42], [102, 52, 129, 83], [200, 150, 240, 190]),
     np.array([0.60, 0.95, 0.90, 0.30]), np.array([0, 0, 1, 2])),  # a duplicate of the lever, a stray pull bar
    (_boxes([51, 25, 66, 118], [160, 62, 214, 93], [150, 60, 210, 90], [10, 10, 40, 40]),
     np.array([0.85, 0.70, 0.40, 0.20]), np.array([2, 0, 1, 3])),  # a loose lever, the lever called a knob
    (_boxes([0, 0, 20, 20], [33, 28, 65, 60]), np.array([0.65, 0.88]), np.array([1, 1])),
    (_boxes([100, 100, 150, 130], [40, 40, 60, 140]), np.array([0.97, 0.55]), np.array([0, 2])),  # the best-scored lever is false
    (_boxes(), np.zeros(0), np.zeros(0, int)),
]


def test_coco_map_of_hand_made_boxes_matches_pycocotools():
    """mAP@0.5, mAP@0.5:0.95 and every class's AP of `detector.average_precision` equal
    COCOeval's (bbox, iscrowd 0, area 'all', maxDets 100, 101 recall points) to 1e-12, on boxes
    with true and false positives, a duplicate, a wrong class, a miss, an image without objects,
    an image without detections and a class with detections but no ground truth. The lever's
    best-scored detection is false, so its precision rises after it: the envelope matters.

    The definitions are the same; the only differences (an IoU exactly on a threshold, an IoU
    tie between two boxes) are kept out of the cases by `_assert_comparable`."""
    ours = _assert_same_ap(HAND_DETECTIONS, HAND_GT, num_classes=4)
    # Not a degenerate case: some, but not all, detections count, differently per threshold.
    assert 0.3 < ours["map50_95"] < ours["map50"] < 1.0


def test_coco_map_of_random_boxes_matches_pycocotools():
    """The same comparison on 40 seeded random scenes (0-4 objects, 0-2 jittered detections of
    each, stray boxes, about one detection in seven of the wrong class)."""
    rng = np.random.default_rng(2024)
    checked = 0
    while checked < 40:
        gts, dets = [], []
        for _ in range(int(rng.integers(1, 6))):
            m = int(rng.integers(0, 5))
            corner = rng.uniform(0, 200, (m, 2))
            gt_boxes = np.concatenate([corner, corner + rng.uniform(8, 60, (m, 2))], axis=1)
            gt_classes = rng.integers(0, 3, m)
            boxes, classes = [], []
            for b, c in zip(gt_boxes, gt_classes):
                for _ in range(int(rng.integers(0, 3))):
                    boxes.append(b + rng.normal(0, 4, 4))
                    classes.append(c if rng.random() < 0.85 else rng.integers(0, 3))
            for _ in range(int(rng.integers(0, 3))):
                corner = rng.uniform(0, 200, 2)
                boxes.append(np.concatenate([corner, corner + rng.uniform(8, 60, 2)]))
                classes.append(rng.integers(0, 3))
            boxes = np.array(boxes, np.float64).reshape(-1, 4)
            boxes[:, 2:] = np.maximum(boxes[:, 2:], boxes[:, :2] + 1.0)
            gts.append((gt_boxes, gt_classes))
            dets.append((boxes, rng.uniform(0, 1, len(boxes)), np.array(classes, int)))
        if not any(len(g[1]) for g in gts) or not any(len(d[1]) for d in dets):
            continue  # COCOeval needs a box of each kind
        _assert_same_ap(dets, gts, num_classes=3)
        checked += 1


@pytest.fixture(scope="module")
def kept_detector_predictions():
    """The kept detector's candidates on its three sample images and their mirror images (six
    renders it was not trained on), with ground truth from the samples' labels."""
    from PIL import Image

    from door_rl.perception import train_detector

    record = json.loads((KEPT_DETECTOR / "config.json").read_text())
    class_names = record["data"]["index"]["classes"]
    labels = json.loads((KEPT_DETECTOR / "samples" / "labels.json").read_text())
    images = np.stack([np.asarray(Image.open(KEPT_DETECTOR / "samples" / l["image"]).convert("RGB")) for l in labels])
    width = images.shape[2]
    boxes = np.array([l["box"] for l in labels], np.float64)
    mirrored = np.stack([width - boxes[:, 2], boxes[:, 1], width - boxes[:, 0], boxes[:, 3]], axis=1)
    classes = np.array([class_names.index(l["class"]) for l in labels])
    images = np.concatenate([images, images[:, :, ::-1]])
    truth = [(b[None], np.array([c])) for b, c in zip(np.concatenate([boxes, mirrored]), np.concatenate([classes, classes]))]
    config, params = train_detector.load(KEPT_DETECTOR)
    # One compile of the network and its decoding; NMS runs on the host afterwards.
    forward = jax.jit(lambda p, x: det.predictions(det.apply(config, p, x.astype(jnp.float32) / 255.0), x.shape[1:3]))
    candidates = jax.device_get(forward(params, jnp.asarray(images)))
    return candidates, truth, config.num_classes


def test_coco_map_of_the_kept_detectors_predictions_matches_pycocotools(kept_detector_predictions):
    """The kept detector's real boxes and scores: once after the NMS `train_detector.detect`
    applies (IoU 0.5, score >= 0.05, 20 boxes), once after a loose one (IoU 0.9, score >= 0.001,
    100 boxes) that keeps near-duplicates, some of which are false positives at the lower IoU
    thresholds and true ones where the first box falls short. Same equality as above."""
    candidates, truth, num_classes = kept_detector_predictions
    detected = [det.nms(b, s, c) for b, s, c in zip(*candidates)]
    loose = [det.nms(b, s, c, iou_threshold=0.9, score_threshold=0.001, max_detections=100) for b, s, c in zip(*candidates)]
    assert sum(len(d[1]) for d in loose) > sum(len(d[1]) for d in detected) >= len(truth)
    for detections in (detected, loose):
        ours = _assert_same_ap(detections, truth, num_classes)
        assert ours["map50"] > 0.9 and 0.3 < ours["map50_95"] < 1.0  # the detector works, and IoUs vary


# ----------------------------------------------------------------------------- IQM and bootstrap
def _rliable_iqm(x):
    return np.array([rly_metrics.aggregate_iqm(x)])


def _rliable_curve_iqm(x):  # x [runs, 1 task, points]
    return np.array([rly_metrics.aggregate_iqm(x[..., p]) for p in range(x.shape[-1])])


# Scores of 10 runs on 3 tasks of very different scales, with a per-run offset shared by the
# tasks: a bootstrap that pooled the tasks or drew whole runs across tasks would give wider
# intervals than the stratified one.
_rng = np.random.default_rng(7)
SCORES = (_rng.normal(0, 1, (10, 3)) * np.array([1.0, 3.0, 0.5]) + np.array([0.0, 10.0, 4.0])
          + _rng.normal(0, 1, (10, 1)))
CURVES = np.cumsum(_rng.normal(0.5, 1.0, (9, 6)), axis=1)  # 9 runs, 6 points
IQM_SAMPLES = [np.arange(1.0, 9.0), np.array([3.0, -1.0, 2.0, 2.0, 7.0, 2.0, -5.0]),
               np.array([0.1, 0.1, 0.1, 0.9, 0.5, 0.3, 0.2, 0.7, 0.0, 1.0]), _rng.normal(size=13), SCORES,
               _rng.normal(size=(4, 3, 2)), np.array([42.0])]


def test_iqm_matches_rliables_aggregate_iqm():
    """`stats.iqm` (any shape, pooled) and `stats.iqm_over_axis` equal rliable's
    `aggregate_iqm` (scipy's trim_mean(x, 0.25) of the flattened scores) to float rounding, for
    sizes with and without a remainder mod 4, ties and negative scores."""
    for x in IQM_SAMPLES:
        assert stats.iqm(x) == pytest.approx(float(rly_metrics.aggregate_iqm(x)), rel=1e-13, abs=1e-13), x
    by_point = stats.iqm_over_axis(CURVES, axis=0)
    np.testing.assert_allclose(by_point, [rly_metrics.aggregate_iqm(CURVES[:, p]) for p in range(CURVES.shape[1])],
                               rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(stats.iqm_over_axis(CURVES.T, axis=1), by_point, rtol=1e-13, atol=1e-13)


def _recording_draws(monkeypatch, fn, *args, **kwargs):
    """Runs `fn` with numpy's default_rng replaced by one that records every `integers` draw."""
    real, draws = np.random.default_rng, []

    class Recorder:
        def __init__(self, seed=None):
            self._rng = real(seed)

        def integers(self, *a, **k):
            out = self._rng.integers(*a, **k)
            draws.append(np.array(out))
            return out

    with monkeypatch.context() as m:
        m.setattr(np.random, "default_rng", Recorder)
        result = fn(*args, **kwargs)
    return result, draws


def _assert_drawn_as_rliable_draws(draws, runs):
    """Run indices [reps, runs, ...] (axis 1: the slots of one replicate) drawn as rliable draws
    them, np.random.choice(runs, shape, replace=True): independent and uniform over the runs.
    Checked by three frequencies, each within 5 standard deviations of its exact expectation:
    how often each run is drawn, how many distinct runs a replicate holds (with replacement
    about 6.5 of 10, without it all 10) and, with several tasks, how often two tasks draw the
    same run in the same slot (1 / runs if independent, 1 for whole runs drawn across tasks)."""
    draws = np.asarray(draws)
    assert draws.min() >= 0 and draws.max() < runs
    n = draws.size
    counts = np.bincount(draws.reshape(-1), minlength=runs)
    assert np.all(np.abs(counts - n / runs) < 5 * np.sqrt(n / runs * (1 - 1 / runs))), counts
    columns = np.moveaxis(draws, 1, -1).reshape(-1, runs)
    distinct = 1 + np.sum(np.diff(np.sort(columns, axis=1), axis=1) != 0, axis=1)
    q1, q2 = (1 - 1 / runs) ** runs, (1 - 2 / runs) ** runs  # a given run missed; two given runs missed
    mean = runs * (1 - q1)
    var = runs * q1 + runs * (runs - 1) * q2 - (runs * q1) ** 2
    assert abs(distinct.mean() - mean) < 5 * np.sqrt(var / len(distinct)), (distinct.mean(), mean)
    if draws.ndim == 3 and draws.shape[2] > 1:
        same = np.mean(draws[..., 0] == draws[..., 1])
        assert abs(same - 1 / runs) < 5 * np.sqrt((1 / runs) * (1 - 1 / runs) / draws[..., 0].size), same


def _rliable_on_given_draws(monkeypatch, scores, func, index_sets):
    """rliable's get_interval_estimates (percentile, 95 %) with its run indices taken from
    `index_sets` (one [runs, tasks, ...] array per replicate) instead of its own np.random.choice:
    its stratification, resampling, statistic and percentiles are its own."""
    sets = iter(index_sets)

    def choice(a, size=None, replace=True, p=None):
        assert (a, tuple(size), replace, p) == (scores.shape[0], scores.shape, True, None)
        return next(sets)

    with monkeypatch.context() as m:
        m.setattr(np.random, "choice", choice)
        point, interval = rly.get_interval_estimates({"x": scores}, func, method="percentile", reps=len(index_sets),
                                                     confidence_interval_size=0.95)
    assert next(sets, None) is None
    return point["x"], interval["x"]


def test_iqm_ci_on_the_same_resamples_matches_rliable(monkeypatch):
    """`stats.iqm_ci` against rliable run on the very run indices stats drew (recorded from its
    generator): the point estimate and both interval ends agree to float rounding. With equal
    draws the only freedom left is what is done with them: the stratification (each task's
    runs drawn apart), the IQM of the pooled draw, the percentile interval. The draws
    themselves are checked to follow rliable's law (`_assert_drawn_as_rliable_draws`)."""
    reps = 4000
    (value, lo, hi), draws = _recording_draws(monkeypatch, stats.iqm_ci, SCORES, reps=reps, seed=3)
    runs, tasks = SCORES.shape
    assert len(draws) == 1 and draws[0].shape == (reps, runs, tasks), [d.shape for d in draws]
    _assert_drawn_as_rliable_draws(draws[0], runs)
    point, interval = _rliable_on_given_draws(monkeypatch, SCORES, _rliable_iqm, list(draws[0]))
    assert value == pytest.approx(float(point[0]), rel=1e-13)
    np.testing.assert_allclose([lo, hi], interval[:, 0], rtol=1e-12)
    assert lo < value < hi


def test_curve_iqm_ci_on_the_same_resamples_matches_rliable(monkeypatch):
    """`stats.curve_iqm_ci` against rliable on curves given as [runs, 1 task, points], run on
    the indices stats drew. stats draws one set of runs per replicate for the whole curve,
    rliable one per point (its index array has the scores' full shape), so the recorded draw
    is handed to rliable repeated over the points: the per-point intervals are the same in
    distribution either way (each point's runs are drawn uniformly with replacement), and on
    equal draws they must agree to float rounding. (stats' module docstring says rliable draws
    the same runs for every point; rliable 1.2.0 does not.)"""
    reps = 800
    (mid, lo, hi), draws = _recording_draws(monkeypatch, stats.curve_iqm_ci, CURVES, reps=reps, seed=5)
    runs, points = CURVES.shape
    assert len(draws) == 1 and draws[0].shape == (reps, runs), [d.shape for d in draws]
    _assert_drawn_as_rliable_draws(draws[0], runs)
    scores = CURVES[:, None, :]
    index_sets = [np.broadcast_to(d[:, None, None], scores.shape).copy() for d in draws[0]]
    point, interval = _rliable_on_given_draws(monkeypatch, scores, _rliable_curve_iqm, index_sets)
    np.testing.assert_allclose(mid, point, rtol=1e-13)
    np.testing.assert_allclose(lo, interval[0], rtol=1e-12)
    np.testing.assert_allclose(hi, interval[1], rtol=1e-12)


def test_bootstrap_intervals_match_rliables_own_resampling_in_distribution(monkeypatch):
    """With their own random draws, the intervals of `stats.iqm_ci` and `stats.curve_iqm_ci`
    (100,000 replicates: Monte Carlo error about 0.2 % of the interval's width) and rliable's
    (3,000 replicates, its np.random.choice seeded) end within 6 % of the interval's width of
    each other. The tolerance is 5 standard deviations of rliable's ends at 3,000 replicates on
    these scores (1.2 % of the width, measured over 24 seeds; the largest deviation 4.4 %): the
    IQM of ten runs takes few values, so its percentiles are coarse. This catches gross errors
    (pooling the tasks moves the ends by more than 100 % of the width; drawing without
    replacement gives no width at all); subtler ones in the draws are caught by
    `_assert_drawn_as_rliable_draws` in the tests above."""
    _, lo, hi = stats.iqm_ci(SCORES, reps=100_000, seed=11)
    with monkeypatch.context() as m:
        m.setattr(np.random, "choice", np.random.RandomState(0).choice)
        _, interval = rly.get_interval_estimates({"x": SCORES}, _rliable_iqm, reps=3000)
    width = hi - lo
    assert abs(interval["x"][0, 0] - lo) < 0.06 * width and abs(interval["x"][1, 0] - hi) < 0.06 * width, \
        (lo, hi, interval["x"][:, 0])

    _, lo, hi = stats.curve_iqm_ci(CURVES[:, :3], reps=100_000, seed=12)
    with monkeypatch.context() as m:
        m.setattr(np.random, "choice", np.random.RandomState(1).choice)
        _, interval = rly.get_interval_estimates({"x": CURVES[:, None, :3]}, _rliable_curve_iqm, reps=3000)
    width = hi - lo
    assert np.all(np.abs(interval["x"][0] - lo) < 0.06 * width) and np.all(np.abs(interval["x"][1] - hi) < 0.06 * width), \
        (lo, hi, interval["x"])


# ----------------------------------------------------------------------------- GAE
def _gae_by_definition(rewards, values, next_values, terminated, truncated, gamma, lam):
    """One environment's advantages and value targets, from the definition, backwards in time:
      delta_t = r_t + gamma V(s'_t) (1 - terminated_t) - V(s_t), where s'_t is the observation
        step t reached (the true final observation at a truncation, not the reset one);
      A_t = delta_t + gamma lam (1 - ended_t) A_{t+1}, ended = terminated or truncated, A_T = 0."""
    advantages = np.zeros(len(rewards))
    following = 0.0
    for t in reversed(range(len(rewards))):
        bootstrap = 0.0 if terminated[t] else gamma * next_values[t]
        delta = rewards[t] + bootstrap - values[t]
        ended = terminated[t] or truncated[t]
        following = delta + (0.0 if ended else gamma * lam * following)
        advantages[t] = following
    return advantages, advantages + values


def _discounted_return(rewards, next_values, terminated, truncated, gamma, t):
    """The lam = 1 target by its definition, summed forward: the discounted rewards from t to
    the end of t's episode, plus the discounted value of the observation reached there unless
    the episode terminated (a truncation and the rollout's end bootstrap)."""
    total, k = 0.0, t
    while True:
        total += gamma ** (k - t) * rewards[k]
        if terminated[k]:
            return total
        if truncated[k] or k == len(rewards) - 1:
            return total + gamma ** (k - t + 1) * next_values[k]
        k += 1


@pytest.mark.parametrize("gae_lambda", [0.0, 0.9, 1.0])
def test_gae_matches_a_loop_written_from_the_definition(gae_lambda):
    """`compute_gae` on a 12-step rollout of three environments: (0) an episode truncated at
    step 3, one terminated at step 8 and one still running at the end; (1) one episode
    throughout; (2) an episode truncated after one step, one both terminated and truncated at
    step 5 (success at the time limit: a termination, no bootstrap) and one terminated at the
    last step. V(s'_t) at a truncation is the true final observation's value, different from
    the next step's (reset) value; at a termination it is a nonzero value that must not count.
    Advantages and targets equal the loop's; at lam = 1 the targets are the discounted returns
    and at lam = 0 the one-step targets."""
    T, gamma = 12, 0.97
    rng = np.random.default_rng(5)
    rewards = rng.normal(0.0, 1.0, (T, 3))
    values = rng.normal(2.0, 1.0, (T + 1, 3))  # row T: the observation after the rollout
    terminated, truncated = np.zeros((T, 3)), np.zeros((T, 3))
    truncated[3, 0] = terminated[8, 0] = 1.0
    truncated[0, 2] = terminated[5, 2] = truncated[5, 2] = terminated[T - 1, 2] = 1.0
    next_values = values[1:].copy()
    ended = np.maximum(terminated, truncated) > 0
    next_values[ended] = rng.normal(-3.0, 1.0, int(ended.sum()))  # V(final observation) != V(reset observation)
    values = values[:T]

    adv, targets = compute_gae(*(jnp.asarray(a, jnp.float32) for a in (rewards, values, next_values, terminated, truncated)),
                               gamma=gamma, gae_lambda=gae_lambda)
    adv, targets = np.asarray(adv), np.asarray(targets)
    assert adv.shape == targets.shape == (T, 3)
    for env in range(3):
        args = (rewards[:, env], values[:, env], next_values[:, env], terminated[:, env], truncated[:, env])
        want_adv, want_targets = _gae_by_definition(*args, gamma, gae_lambda)
        np.testing.assert_allclose(adv[:, env], want_adv, rtol=1e-5, atol=1e-5, err_msg=f"env {env}")
        np.testing.assert_allclose(targets[:, env], want_targets, rtol=1e-5, atol=1e-5, err_msg=f"env {env}")
        if gae_lambda == 1.0:
            returns = [_discounted_return(rewards[:, env], next_values[:, env], terminated[:, env],
                                          truncated[:, env], gamma, t) for t in range(T)]
            np.testing.assert_allclose(targets[:, env], returns, rtol=1e-5, atol=1e-5, err_msg=f"env {env}")
        if gae_lambda == 0.0:
            one_step = rewards[:, env] + gamma * (1.0 - terminated[:, env]) * next_values[:, env]
            np.testing.assert_allclose(targets[:, env], one_step, rtol=1e-5, atol=1e-5, err_msg=f"env {env}")
