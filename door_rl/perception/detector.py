"""A compact single-stage detector of the YOLO family, in Flax, with its losses and decoding.

Architecture (input [B, H, W, 3] in [0, 1]):
- backbone: a stride-2 stem and four stages of (stride-2 conv, cross-stage-partial block), the
  last followed by spatial pyramid pooling (the fast, cascaded form: three 5x5 max pools);
- neck: a top-down then bottom-up feature fusion over strides 8, 16 and 32 (PAN);
- heads: per grid cell of each stride, the box as distances (left, top, right, bottom) from the
  cell centre, an objectness logit and class logits (anchor-free, as in the later YOLO models).
Normalisation is GroupNorm rather than batch norm: nothing to carry between steps, and the
same behaviour for any batch size, at training and at inference.

Targets: a cell of a stride is positive for a ground-truth box when its centre lies inside the
box and within `CENTER_RADIUS` strides of the box centre (the cell holding the box centre always
is), and the box's longer side falls in that stride's size range (`SIZE_RANGES`); a cell claimed
by several boxes takes the smallest.
Losses: GIoU (the paper's §2.1) on positive cells, binary cross-entropy for objectness on all
cells and for the classes on positive cells.

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from door_rl.validation import check_int

STRIDES = (8, 16, 32)
SIZE_RANGES = ((0.0, 64.0), (48.0, 128.0), (96.0, 1e9))  # longer box side [px] handled by each stride
CENTER_RADIUS = 2.5  # strides


@dataclasses.dataclass(frozen=True)
class DetectorConfig:
    """Attributes:
      num_classes: object classes.
      width: channels of the first stage (later stages double, up to 8x).
      depth: bottlenecks per cross-stage-partial block.
      groups: GroupNorm groups.
    """

    num_classes: int = 3
    width: int = 16
    depth: int = 1
    groups: int = 8

    def __post_init__(self):
        for name, lo, hi in (("num_classes", 1, 1000), ("width", 8, 512), ("depth", 1, 8), ("groups", 1, 64)):
            check_int(f"DetectorConfig.{name}", getattr(self, name), lo, hi)
        if self.width % self.groups:
            raise ValueError(f"DetectorConfig.width ({self.width}) must be a multiple of groups ({self.groups})")


class ConvNormAct(nn.Module):
    features: int
    kernel: int = 3
    stride: int = 1
    groups: int = 8

    @nn.compact
    def __call__(self, x):
        x = nn.Conv(self.features, (self.kernel, self.kernel), strides=(self.stride, self.stride), padding="SAME",
                    use_bias=False)(x)
        x = nn.GroupNorm(num_groups=min(self.groups, self.features))(x)
        return nn.silu(x)


class Bottleneck(nn.Module):
    features: int
    groups: int = 8
    residual: bool = True

    @nn.compact
    def __call__(self, x):
        y = ConvNormAct(self.features, 1, groups=self.groups)(x)
        y = ConvNormAct(self.features, 3, groups=self.groups)(y)
        return x + y if self.residual else y


class CSPBlock(nn.Module):
    """Cross-stage partial block: half the channels go through the bottlenecks, half around them."""

    features: int
    depth: int = 1
    groups: int = 8
    residual: bool = True

    @nn.compact
    def __call__(self, x):
        hidden = self.features // 2
        a = ConvNormAct(hidden, 1, groups=self.groups)(x)
        for _ in range(self.depth):
            a = Bottleneck(hidden, self.groups, self.residual)(a)
        b = ConvNormAct(hidden, 1, groups=self.groups)(x)
        return ConvNormAct(self.features, 1, groups=self.groups)(jnp.concatenate([a, b], axis=-1))


class SPPF(nn.Module):
    """Spatial pyramid pooling, fast form: three cascaded 5x5 max pools, concatenated."""

    features: int
    groups: int = 8

    @nn.compact
    def __call__(self, x):
        x = ConvNormAct(self.features // 2, 1, groups=self.groups)(x)
        pool = lambda t: nn.max_pool(t, (5, 5), strides=(1, 1), padding="SAME")
        p1 = pool(x)
        p2 = pool(p1)
        p3 = pool(p2)
        return ConvNormAct(self.features, 1, groups=self.groups)(jnp.concatenate([x, p1, p2, p3], axis=-1))


def _resize_to(x, like):
    return jax.image.resize(x, x.shape[:1] + like.shape[1:3] + x.shape[3:], method="nearest")


class Detector(nn.Module):
    """images [B, H, W, 3] -> list over STRIDES of raw head outputs [B, h, w, 4 + 1 + num_classes]."""

    config: DetectorConfig

    @nn.compact
    def __call__(self, images):
        c, g, d = self.config.width, self.config.groups, self.config.depth
        x = ConvNormAct(c, 3, 2, g)(images)  # stride 2
        feats = []
        for i, mult in enumerate((1, 2, 4, 8)):  # strides 4, 8, 16, 32
            x = ConvNormAct(c * mult, 3, 2, g)(x)
            x = CSPBlock(c * mult, d, g)(x)
            if i == 3:
                x = SPPF(c * mult, g)(x)
            feats.append(x)
        p3, p4, p5 = feats[1], feats[2], feats[3]  # strides 8, 16, 32
        # Top-down.
        t5 = ConvNormAct(c * 4, 1, groups=g)(p5)
        t4 = CSPBlock(c * 4, d, g, residual=False)(jnp.concatenate([_resize_to(t5, p4), p4], axis=-1))
        t4r = ConvNormAct(c * 2, 1, groups=g)(t4)
        n3 = CSPBlock(c * 2, d, g, residual=False)(jnp.concatenate([_resize_to(t4r, p3), p3], axis=-1))
        # Bottom-up.
        n4 = CSPBlock(c * 4, d, g, residual=False)(jnp.concatenate([_resize_to(ConvNormAct(c * 2, 3, 2, g)(n3), t4r), t4r],
                                                                   axis=-1))
        n5 = CSPBlock(c * 8, d, g, residual=False)(jnp.concatenate([_resize_to(ConvNormAct(c * 4, 3, 2, g)(n4), t5), t5],
                                                                   axis=-1))
        outs = []
        for i, f in enumerate((n3, n4, n5)):
            h = ConvNormAct(f.shape[-1], 3, groups=g)(f)
            box = nn.Conv(4, (1, 1), name=f"box_{i}")(h)
            # Objectness starts low (most cells hold nothing), as in the YOLO models' prior.
            obj = nn.Conv(1, (1, 1), bias_init=nn.initializers.constant(-4.0), name=f"obj_{i}")(h)
            cls = nn.Conv(self.config.num_classes, (1, 1), bias_init=nn.initializers.constant(-2.0), name=f"cls_{i}")(h)
            outs.append(jnp.concatenate([box, obj, cls], axis=-1))
        return outs


# ----------------------------------------------------------------------------- geometry
def grid_centres(height: int, width: int, stride: int):
    """Cell centres [h, w, 2] (u, v) in pixels of a stride's grid (SAME-padded convolutions)."""
    h, w = -(-height // stride), -(-width // stride)
    v, u = jnp.meshgrid(jnp.arange(h), jnp.arange(w), indexing="ij")
    return (jnp.stack([u, v], axis=-1).astype(jnp.float32) + 0.5) * stride


def decode_boxes(raw_box, centres, stride: int):
    """Raw distances [..., 4] at cell centres [..., 2] -> boxes (u0, v0, u1, v1) [..., 4] in pixels."""
    dist = jax.nn.softplus(raw_box) * stride
    return jnp.concatenate([centres - dist[..., :2], centres + dist[..., 2:]], axis=-1)


def box_area(b, xp=jnp):
    return xp.clip(b[..., 2] - b[..., 0], 0.0, None) * xp.clip(b[..., 3] - b[..., 1], 0.0, None)


def iou_and_giou(a, b, xp=jnp):
    """IoU and generalised IoU of boxes a and b ([..., 4], broadcasting). `xp=np` on the host."""
    lt = xp.maximum(a[..., :2], b[..., :2])
    rb = xp.minimum(a[..., 2:], b[..., 2:])
    inter = xp.prod(xp.clip(rb - lt, 0.0, None), axis=-1)
    union = box_area(a, xp) + box_area(b, xp) - inter
    iou = inter / xp.maximum(union, 1e-9)
    hull = xp.prod(xp.clip(xp.maximum(a[..., 2:], b[..., 2:]) - xp.minimum(a[..., :2], b[..., :2]), 0.0, None), axis=-1)
    return iou, iou - (hull - union) / xp.maximum(hull, 1e-9)


# ----------------------------------------------------------------------------- targets and loss
def assign_targets(gt_boxes, gt_valid, height: int, width: int, stride: int, level: int):
    """Per cell of one stride: (positive [B, h, w], index of its ground-truth box [B, h, w]).

    gt_boxes [B, M, 4] pixels, gt_valid [B, M] bool.
    """
    c = grid_centres(height, width, stride)[None, :, :, None, :]  # [1, h, w, 1, 2]
    b = gt_boxes[:, None, None, :, :]  # [B, 1, 1, M, 4]
    inside = jnp.all((c >= b[..., :2]) & (c <= b[..., 2:]), axis=-1)
    centre = 0.5 * (b[..., :2] + b[..., 2:])
    near = jnp.all(jnp.abs(c - centre) <= CENTER_RADIUS * stride, axis=-1)
    # The cell holding the box centre is always positive: a box thinner than the stride (a pull
    # bar seen from afar is ~10 px wide at stride 16 or 32) may hold no cell centre at all, and
    # would otherwise never be a target.
    inside = inside | jnp.all(jnp.abs(c - centre) <= 0.5 * stride, axis=-1)
    side = jnp.max(b[..., 2:] - b[..., :2], axis=-1)
    lo, hi = SIZE_RANGES[level]
    fits = (side >= lo) & (side <= hi)
    ok = inside & near & fits & gt_valid[:, None, None, :]
    area = jnp.where(ok, box_area(b), jnp.inf)
    return jnp.any(ok, axis=-1), jnp.argmin(area, axis=-1)


def detection_loss(outputs, gt_boxes, gt_classes, gt_valid, image_hw, num_classes: int,
                   weights=(5.0, 1.0, 1.0)) -> tuple[jax.Array, dict]:
    """Total loss and its terms: GIoU box loss, objectness BCE, class BCE, averaged over positives."""
    height, width = image_hw
    box_sum = obj_sum = cls_sum = 0.0
    n_pos = 0.0
    for level, (out, stride) in enumerate(zip(outputs, STRIDES)):
        pos, idx = assign_targets(gt_boxes, gt_valid, height, width, stride, level)
        centres = grid_centres(height, width, stride)
        pred = decode_boxes(out[..., :4], centres[None], stride)
        B = idx.shape[0]
        flat = idx.reshape(B, -1)
        target = jnp.take_along_axis(gt_boxes, flat[..., None], axis=1).reshape(pred.shape)
        _, giou = iou_and_giou(pred, target)
        p = pos.astype(jnp.float32)
        box_sum += jnp.sum((1.0 - giou) * p)
        obj_sum += jnp.sum(_bce(out[..., 4], p))
        cls_target = jax.nn.one_hot(jnp.take_along_axis(gt_classes, flat, axis=1).reshape(idx.shape), num_classes)
        cls_sum += jnp.sum(jnp.sum(_bce(out[..., 5:], cls_target), axis=-1) * p)
        n_pos += jnp.sum(p)
    n = jnp.maximum(n_pos, 1.0)
    terms = {"box": box_sum / n, "obj": obj_sum / n, "cls": cls_sum / n, "positives": n_pos}
    total = weights[0] * terms["box"] + weights[1] * terms["obj"] + weights[2] * terms["cls"]
    return total, terms


def _bce(logits, targets):
    return jnp.maximum(logits, 0) - logits * targets + jnp.log1p(jnp.exp(-jnp.abs(logits)))


# ----------------------------------------------------------------------------- inference
def predictions(outputs, image_hw):
    """Flat candidate boxes [B, N, 4], scores [B, N] (objectness x class) and classes [B, N]."""
    height, width = image_hw
    boxes, scores, classes = [], [], []
    for out, stride in zip(outputs, STRIDES):
        b = decode_boxes(out[..., :4], grid_centres(height, width, stride)[None], stride)
        prob = jax.nn.sigmoid(out[..., 4:5]) * jax.nn.sigmoid(out[..., 5:])
        boxes.append(b.reshape(b.shape[0], -1, 4))
        scores.append(jnp.max(prob, axis=-1).reshape(b.shape[0], -1))
        classes.append(jnp.argmax(prob, axis=-1).reshape(b.shape[0], -1))
    return jnp.concatenate(boxes, 1), jnp.concatenate(scores, 1), jnp.concatenate(classes, 1)


def nms(boxes, scores, classes, iou_threshold: float = 0.5, score_threshold: float = 0.05, max_detections: int = 20):
    """Greedy per-class non-maximum suppression of one image's candidates (numpy).

    Returns (boxes [k, 4], scores [k], classes [k]) sorted by score.
    """
    boxes, scores, classes = (np.asarray(a) for a in (boxes, scores, classes))
    keep_idx = np.nonzero(scores >= score_threshold)[0]
    order = keep_idx[np.argsort(-scores[keep_idx], kind="stable")]
    kept = []
    while order.size and len(kept) < max_detections:
        i = order[0]
        kept.append(i)
        rest = order[1:]
        iou, _ = iou_and_giou(boxes[i][None], boxes[rest], xp=np)
        same = classes[rest] == classes[i]
        order = rest[~(same & (iou > iou_threshold))]
    kept = np.array(kept, dtype=int)
    return boxes[kept].reshape(-1, 4), scores[kept], classes[kept]


# ----------------------------------------------------------------------------- evaluation
def average_precision(detections: Sequence, ground_truth: Sequence, num_classes: int,
                      iou_thresholds=tuple(np.round(np.arange(0.5, 0.96, 0.05), 2))) -> dict:
    """COCO-style AP: per class and IoU threshold, 101-point interpolated precision over recall.

    detections: per image (boxes [k, 4], scores [k], classes [k]); ground_truth: per image
    (boxes [m, 4], classes [m]). Returns {"map50", "map50_95", "per_class": {c: {"ap50", "ap50_95"}},
    "pr50": {c: (recall, precision)}}.
    """
    ap = np.full((num_classes, len(iou_thresholds)), np.nan)
    pr50 = {}
    points = np.linspace(0, 1, 101)
    for c in range(num_classes):
        gt_c = [np.asarray(g[0]).reshape(-1, 4)[np.asarray(g[1]) == c] for g in ground_truth]
        n_gt = sum(len(g) for g in gt_c)
        if n_gt == 0:
            continue
        dets = [(float(s), i, np.asarray(b)) for i, (bx, sc, cl) in enumerate(detections)
                for b, s, k in zip(np.asarray(bx), np.asarray(sc), np.asarray(cl)) if k == c]
        dets.sort(key=lambda t: -t[0])
        # Each detection's IoU with its image's boxes of this class, once for all thresholds.
        ious = [iou_and_giou(box[None], gt_c[img], xp=np)[0] for _, img, box in dets]
        for ti, thr in enumerate(iou_thresholds):
            used = [np.zeros(len(g), bool) for g in gt_c]
            tp = np.zeros(len(dets))
            for di, (_, img, _) in enumerate(dets):
                if not len(gt_c[img]):
                    continue
                iou = np.where(used[img], -1.0, ious[di])
                j = int(np.argmax(iou))
                if iou[j] >= thr:
                    used[img][j] = True
                    tp[di] = 1.0
            ctp = np.cumsum(tp)
            recall = ctp / n_gt
            precision = ctp / np.arange(1, len(dets) + 1)
            if len(dets):
                # Precision envelope, sampled at 101 recall points (0 beyond the last recall reached).
                env = np.maximum.accumulate(precision[::-1])[::-1]
                idx = np.searchsorted(recall, points, side="left")
                sampled = np.where(idx < len(env), env[np.minimum(idx, len(env) - 1)], 0.0)
                ap[c, ti] = float(np.mean(sampled))
            else:
                ap[c, ti] = 0.0
            if abs(thr - 0.5) < 1e-9:
                pr50[c] = (recall, precision)
    mean = lambda a: float(np.mean(a[np.isfinite(a)])) if np.any(np.isfinite(a)) else float("nan")
    return {"map50": mean(ap[:, 0]), "map50_95": mean(ap),
            "per_class": {c: {"ap50": float(ap[c, 0]), "ap50_95": mean(ap[c])} for c in range(num_classes)},
            "pr50": pr50}


def init(config: DetectorConfig, key, image_hw) -> dict:
    h, w = image_hw
    # Jitted: Flax's init traced op by op is slow for a network of this many small layers.
    return jax.jit(lambda k: Detector(config).init(k, jnp.zeros((1, h, w, 3)))["params"])(key)


def apply(config: DetectorConfig, params, images):
    return Detector(config).apply({"params": params}, images)
