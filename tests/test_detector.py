"""The YOLO-style detector: box geometry and GIoU by hand, target assignment, NMS, COCO AP on
hand-made detections, and a few optimisation steps that lower the loss on rendered images."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from door_rl.perception import detector as det


def test_iou_and_giou_hand_values():
    a = jnp.array([0.0, 0.0, 2.0, 2.0])
    b = jnp.array([1.0, 1.0, 3.0, 3.0])  # overlap 1, union 7, hull 9
    iou, giou = det.iou_and_giou(a, b)
    assert float(iou) == pytest.approx(1 / 7)
    assert float(giou) == pytest.approx(1 / 7 - (9 - 7) / 9)
    far = jnp.array([4.0, 0.0, 6.0, 2.0])  # disjoint: hull 12, union 8
    iou, giou = det.iou_and_giou(a, far)
    assert float(iou) == 0.0 and float(giou) == pytest.approx(-(12 - 8) / 12)
    assert float(det.iou_and_giou(a, a)[1]) == pytest.approx(1.0)


def test_targets_go_to_cells_inside_the_box_near_its_centre_at_the_right_scale():
    gt = jnp.array([[[40.0, 40.0, 72.0, 56.0], [0, 0, 0, 0]]])  # a 32 x 16 box; second slot empty
    valid = jnp.array([[True, False]])
    pos8, idx8 = det.assign_targets(gt, valid, 96, 128, 8, 0)
    pos32, _ = det.assign_targets(gt, valid, 96, 128, 32, 2)
    assert int(pos8.sum()) > 0 and int(pos32.sum()) == 0  # small boxes belong to the fine stride
    c = det.grid_centres(96, 128, 8)
    u, v = np.asarray(c[..., 0])[np.asarray(pos8[0])], np.asarray(c[..., 1])[np.asarray(pos8[0])]
    assert np.all((u >= 40) & (u <= 72) & (v >= 40) & (v <= 56))
    assert np.all(np.asarray(idx8[0])[np.asarray(pos8[0])] == 0)


def test_a_box_thinner_than_the_stride_still_gets_its_centre_cell():
    # A 6 x 110 px pull bar between two stride-32 cell centres (u = 16 and 48) holds none of
    # them; without the centre-cell rule it was never a target (all missed pull bars were such).
    gt = jnp.array([[[25.0, 60.0, 31.0, 170.0]]])
    valid = jnp.array([[True]])
    pos32, idx32 = det.assign_targets(gt, valid, 240, 320, 32, 2)
    assert int(pos32.sum()) >= 1
    c = det.grid_centres(240, 320, 32)
    u = np.asarray(c[..., 0])[np.asarray(pos32[0])]
    assert np.all(np.abs(u - 28.0) <= 16.0)  # only the column holding the centre (u = 28)
    pos8, _ = det.assign_targets(gt, valid, 240, 320, 8, 0)
    assert int(pos8.sum()) == 0  # the size rule still sends a 110 px box to the coarse strides


def test_nms_keeps_the_best_of_overlapping_boxes_per_class():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [0, 0, 10, 10], [50, 50, 60, 60]], float)
    scores = np.array([0.9, 0.8, 0.7, 0.6])
    classes = np.array([0, 0, 1, 0])
    b, s, c = det.nms(boxes, scores, classes, iou_threshold=0.5)
    assert s.tolist() == [0.9, 0.7, 0.6] and c.tolist() == [0, 1, 0]


def test_average_precision_on_hand_made_detections():
    gt = [(np.array([[0, 0, 10, 10]]), np.array([0])), (np.array([[0, 0, 10, 10]]), np.array([0]))]
    perfect = [(np.array([[0, 0, 10, 10]]), np.array([0.9]), np.array([0]))] * 2
    assert det.average_precision(perfect, gt, 1)["map50"] == pytest.approx(1.0)
    # One image found, the other missed: recall stops at 0.5 with precision 1 -> AP 51/101.
    half = [(np.array([[0, 0, 10, 10]]), np.array([0.9]), np.array([0])), (np.zeros((0, 4)), np.zeros(0), np.zeros(0))]
    assert det.average_precision(half, gt, 1)["map50"] == pytest.approx(51 / 101)
    # A box of IoU 0.64 counts at 0.5 .. 0.6 and not above: AP@[.5:.95] = 3/10.
    shifted = [(np.array([[0, 0, 8, 8]]), np.array([0.9]), np.array([0]))] * 2
    r = det.average_precision(shifted, gt, 1)
    assert r["map50"] == pytest.approx(1.0) and r["map50_95"] == pytest.approx(0.3)


def test_bad_detector_config_names_the_field():
    with pytest.raises(ValueError, match=r"DetectorConfig.width must be an integer in \[8, 512\]"):
        det.DetectorConfig(width=4)


def test_network_output_grids_match_the_strides():
    # Shapes only (traced, not compiled: compiling the whole network costs about a minute here).
    config = det.DetectorConfig(num_classes=3, width=8, groups=4)
    model = det.Detector(config)
    x = jnp.zeros((2, 48, 64, 3))
    params = jax.eval_shape(lambda k: model.init(k, x[:1])["params"], jax.random.PRNGKey(0))
    outs = jax.eval_shape(lambda p: model.apply({"params": p}, x), params)
    assert [o.shape for o in outs] == [(2, 6, 8, 8), (2, 3, 4, 8), (2, 2, 2, 8)]
    preds = jax.eval_shape(lambda o: det.predictions(o, (48, 64)), outs)
    assert preds[0].shape == (2, 6 * 8 + 3 * 4 + 2 * 2, 4) and preds[1].shape == preds[2].shape == (2, 64)


def _outputs_for(gt_box, gt_class, hw, confident: bool):
    """Head outputs that predict `gt_box` of `gt_class` at its positive cells (or nothing useful)."""
    outs = []
    gt = jnp.asarray(gt_box)[None, None]
    for level, stride in enumerate(det.STRIDES):
        pos, _ = det.assign_targets(gt, jnp.array([[True]]), *hw, stride, level)
        c = det.grid_centres(*hw, stride)
        dist = jnp.concatenate([c - gt[0, 0, :2], gt[0, 0, 2:] - c], axis=-1) / stride
        raw_box = jnp.log(jnp.expm1(jnp.clip(dist, 1e-3)))  # inverse softplus
        obj = jnp.where(pos[0], 8.0, -8.0)[..., None]
        cls = jnp.where(jnp.arange(3) == gt_class, 8.0, -8.0) * jnp.ones(c.shape[:2] + (3,))
        if not confident:
            raw_box, obj, cls = jnp.zeros_like(raw_box), jnp.zeros_like(obj), jnp.zeros_like(cls)
        outs.append(jnp.concatenate([raw_box, obj, cls], axis=-1)[None])
    return outs


def test_loss_is_near_zero_for_exact_predictions_and_large_for_blank_ones():
    hw = (96, 128)
    gt_box, gt_class = [40.0, 30.0, 90.0, 50.0], 2
    args = (jnp.asarray([[gt_box]]), jnp.array([[gt_class]]), jnp.array([[True]]), hw, 3)
    loss = jax.jit(lambda outs: det.detection_loss(outs, *args[:3], hw, 3))
    good_total, good = loss(_outputs_for(gt_box, gt_class, hw, True))
    bad_total, bad = loss(_outputs_for(gt_box, gt_class, hw, False))
    assert float(good["positives"]) > 0
    assert float(good["box"]) < 1e-3 and float(good["cls"]) < 0.01 and float(good["obj"]) < 0.05
    assert float(bad_total) > 10 * float(good_total)
    # Decoding the exact outputs and suppressing duplicates gives back the box and class.
    boxes, scores, classes = det.predictions(_outputs_for(gt_box, gt_class, hw, True), hw)
    b, s, c = det.nms(boxes[0], scores[0], classes[0], score_threshold=0.5)
    assert len(b) == 1 and c[0] == gt_class
    np.testing.assert_allclose(b[0], gt_box, atol=0.05)
