"""Training and evaluating the handle detector on the synthetic dataset.

    door-rl detect dataset --out data/handles_train --images 20000 --seed 0
    door-rl detect dataset --out data/handles_test --images 2000 --seed 1
    door-rl detect train --data data/handles_train --out runs/detector --steps 3000
    door-rl detect eval runs/detector --data data/handles_test

A run directory holds `config.json`, `metrics.csv` (loss terms per logging step),
`summary.json` and `checkpoints/` (parameters and optimizer state, written by
`door_rl.io.checkpoint`: atomic, with fallback to the last good one; the file names are
that module's, shared with the policy's runs). Evaluation reports precision and recall at a score threshold,
mAP@0.5 and mAP@0.5:0.95 (COCO), overall, per handle type and per distance band.

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from door_rl.io import checkpoint
from door_rl.io.checkpoint import CHECKPOINTS_DIR, CONFIG_FILE, METRICS_FILE, SUMMARY_FILE
from door_rl.perception import dataset
from door_rl.perception import detector as det
from door_rl.perception.config import DetectorTrainConfig  # noqa: F401  (its home until 2026-12: here)
from door_rl.validation import check_int, check_range, read_json

DISTANCE_BANDS_CM = ((10, 25), (25, 50), (50, 75), (75, 100.0001))


def _targets(arrays, idx):
    boxes = jnp.asarray(arrays["boxes"][idx])[:, None, :]
    classes = jnp.asarray(arrays["classes"][idx])[:, None]
    valid = jnp.asarray(arrays["has_box"][idx])[:, None]
    return boxes, classes, valid


def make_step(model_config: det.DetectorConfig, tx, image_hw):
    def loss_fn(params, images, boxes, classes, valid):
        outs = det.apply(model_config, params, images)
        return det.detection_loss(outs, boxes, classes, valid, image_hw, model_config.num_classes)

    @jax.jit
    def step(params, opt_state, images_u8, boxes, classes, valid):
        images = images_u8.astype(jnp.float32) / 255.0
        (loss, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, images, boxes, classes, valid)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, {**terms, "total": loss}

    return step


def train(data_dir, out_dir, config: DetectorTrainConfig = DetectorTrainConfig(), log=print) -> dict:
    """Trains a detector on a written dataset; returns a summary (also in summary.json)."""
    arrays, index = dataset.read(data_dir)
    out = Path(out_dir)
    if (out / CONFIG_FILE).exists():
        raise ValueError(f"{out} already holds a detector run; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    width, height = index["image_size"]
    model_config = det.DetectorConfig(num_classes=len(index["classes"]), width=config.width)
    (out / CONFIG_FILE).write_text(json.dumps({"train": dataclasses.asdict(config),
                                               "model": dataclasses.asdict(model_config),
                                               "data": {"dir": str(data_dir), "index": index}}, indent=2))
    schedule = optax.warmup_cosine_decay_schedule(0.0, config.learning_rate, min(200, config.steps // 10 + 1),
                                                  config.steps)
    tx = optax.chain(optax.clip_by_global_norm(10.0), optax.adamw(schedule, weight_decay=config.weight_decay))
    key = jax.random.PRNGKey(config.seed)
    params = det.init(model_config, key, (height, width))
    opt_state = tx.init(params)
    step = make_step(model_config, tx, (height, width))
    rng = np.random.default_rng(config.seed)
    n = arrays["images"].shape[0]
    rows, t0 = [], time.perf_counter()
    compile_s = None
    with open(out / METRICS_FILE, "w", newline="") as f:
        writer = None
        for i in range(1, config.steps + 1):
            idx = rng.integers(0, n, config.batch_size)
            images = jnp.asarray(arrays["images"][idx])
            params, opt_state, terms = step(params, opt_state, images, *_targets(arrays, idx))
            if compile_s is None:
                jax.block_until_ready(terms["total"])
                compile_s = time.perf_counter() - t0
            if i % config.log_every == 0 or i == config.steps:
                row = {"step": i, "wall_s": round(time.perf_counter() - t0, 2),
                       **{f"loss/{k}": float(v) for k, v in terms.items()}}
                if writer is None:
                    writer = csv.DictWriter(f, fieldnames=list(row))
                    writer.writeheader()
                writer.writerow(row)
                f.flush()
                rows.append(row)
                log(f"step {i:>7d}/{config.steps}  loss {row['loss/total']:.4f}  box {row['loss/box']:.4f}  "
                    f"obj {row['loss/obj']:.4f}  cls {row['loss/cls']:.4f}  {row['wall_s']:.0f} s")
            if i % config.checkpoint_every == 0 or i == config.steps:
                checkpoint.save(out / CHECKPOINTS_DIR, i, {"params": jax.device_get(params),
                                                           "opt_state": jax.device_get(opt_state)}, keep=2)
    summary = {"steps": config.steps, "wall_s": time.perf_counter() - t0, "compile_s": compile_s,
               "device": jax.devices()[0].device_kind, "final": rows[-1] if rows else None}
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=2))
    return summary


def _run_record(run_dir) -> dict:
    """A detector run's config.json, checked for the sections `load` and `predict` read."""
    path = Path(run_dir) / CONFIG_FILE
    if not Path(run_dir).is_dir():
        raise ValueError(f"{run_dir}: no such detector run directory")
    record = read_json(path, "detector config")
    try:
        record["model"], record["data"]["index"]["image_size"], record["data"]["index"]["classes"]
    except (KeyError, TypeError) as err:
        raise ValueError(f"{path}: not a detector run's config (missing {err})") from None
    return record


def image_size(run_dir) -> tuple[int, int]:
    """(width, height) [px] of the images a detector run was trained on (and takes)."""
    width, height = _run_record(run_dir)["data"]["index"]["image_size"]
    return width, height


def load(run_dir):
    """(DetectorConfig, params) of a detector run's newest usable checkpoint."""
    record = _run_record(run_dir)
    model_config = det.DetectorConfig(**record["model"])
    width, height = record["data"]["index"]["image_size"]
    template = jax.eval_shape(lambda k: det.init(model_config, k, (height, width)), jax.random.PRNGKey(0))
    arrays, _, _ = checkpoint.restore_latest(Path(run_dir) / CHECKPOINTS_DIR)
    picked = {k: v for k, v in arrays.items() if k.startswith("params.")}
    params = checkpoint.unflatten({"params": template}, picked)["params"]
    return model_config, jax.tree_util.tree_map(jnp.asarray, params)


@functools.partial(jax.jit, static_argnums=0)
def _forward(model_config, params, images_u8):
    """Scored candidate boxes of a batch; one compile per model and image shape, shared by every
    `detect` call (evaluation, prediction and the protocol call it repeatedly)."""
    return det.predictions(det.apply(model_config, params, images_u8.astype(jnp.float32) / 255.0), images_u8.shape[1:3])


def detect(model_config, params, images_u8, batch: int = 64, score_threshold: float = 0.05):
    """Per image (boxes [k, 4], scores [k], classes [k]) after NMS of images uint8 [N, H, W, 3].

    Raises ValueError, before anything is compiled, for images of another rank, channel count
    or dtype (the network expects 0-255 RGB, as the dataset stores it).
    """
    if not (hasattr(images_u8, "shape") and hasattr(images_u8, "dtype")):
        images_u8 = np.asarray(images_u8)
    if images_u8.ndim != 4 or images_u8.shape[-1] != 3:
        raise ValueError(f"detect: images must be [N, H, W, 3] RGB, got shape {tuple(images_u8.shape)}")
    if images_u8.dtype != np.uint8:
        raise ValueError(f"detect: images must be uint8 (0-255, as the dataset stores them), got {images_u8.dtype}; "
                         "convert floats in [0, 1] with (x * 255).round().astype(np.uint8)")
    if min(images_u8.shape[1:3]) < 1:
        raise ValueError(f"detect: images must be at least 1 x 1 pixels, got shape {tuple(images_u8.shape)}")
    check_int("detect batch", batch, 1, 1 << 20)
    check_range("detect score_threshold", score_threshold, 0.0, 1.0)
    out = []
    for s in range(0, images_u8.shape[0], batch):
        boxes, scores, classes = jax.device_get(_forward(model_config, params, jnp.asarray(images_u8[s:s + batch])))
        for b, sc, c in zip(boxes, scores, classes):
            out.append(det.nms(b, sc, c, score_threshold=score_threshold))
    return out


def _missed(detection, truth, score_threshold: float) -> bool:
    """Whether an image's handle has no detection of its class with IoU >= 0.5 above the threshold."""
    (b, s, c), (gb, gc) = detection, truth
    if not len(gb):
        return False
    keep = (s >= score_threshold) & (c == gc[0])
    return not (keep.any() and det.iou_and_giou(gb[:1], b[keep], xp=np)[0].max() >= 0.5)


def evaluate(run_dir, data_dir, score_threshold: float = 0.5, figures_dir=None, examples: int = 8) -> dict:
    """Precision / recall at `score_threshold`, mAP@0.5 and mAP@0.5:0.95, overall, per class and per distance band.

    With `figures_dir`: also `pr_curve.png` (precision against recall at IoU 0.5 per class) and
    `examples.png` (the first `examples` images with detections and ground truth) and
    `misses.png` (up to `examples` images whose handle was not found); the indices of all missed
    images go into the result.
    """
    arrays, index = dataset.read(data_dir)
    model_config, params = load(run_dir)
    detections = detect(model_config, params, arrays["images"])
    truth = [(arrays["boxes"][i][None] if arrays["has_box"][i] else np.zeros((0, 4)),
              arrays["classes"][i][None] if arrays["has_box"][i] else np.zeros(0, int)) for i in range(len(detections))]

    def summary(sel):
        d = [detections[i] for i in sel]
        g = [truth[i] for i in sel]
        ap = det.average_precision(d, g, model_config.num_classes)
        tp = fp = fn = 0
        for (b, s, c), (gb, gc) in zip(d, g):
            keep = s >= score_threshold
            b, c = b[keep], c[keep]
            matched = np.zeros(len(gb), bool)
            for box, cls in zip(b, c):
                if len(gb):
                    iou = det.iou_and_giou(box[None], gb, xp=np)[0]
                    j = int(np.argmax(np.where(matched | (gc != cls), -1, iou)))
                    if iou[j] >= 0.5 and not matched[j] and gc[j] == cls:
                        matched[j] = True
                        tp += 1
                        continue
                fp += 1
            fn += int((~matched).sum())
        return {"images": len(sel), "precision": tp / max(tp + fp, 1), "recall": tp / max(tp + fn, 1),
                "map50": ap["map50"], "map50_95": ap["map50_95"]}

    all_idx = list(range(len(detections)))
    result = {"score_threshold": score_threshold, "overall": summary(all_idx), "per_class": {}, "per_distance_cm": {}}
    for c, name in enumerate(index["classes"]):
        result["per_class"][name] = summary([i for i in all_idx if arrays["classes"][i] == c])
    for lo, hi in DISTANCE_BANDS_CM:
        sel = [i for i in all_idx if lo <= arrays["distance_cm"][i] < hi]
        if sel:
            result["per_distance_cm"][f"{lo:g}-{min(hi, 100):g}"] = summary(sel)
    all_missed = [i for i in all_idx if _missed(detections[i], truth[i], score_threshold)]
    result["missed_images"] = [int(i) for i in all_missed]
    if figures_dir is not None:
        from door_rl.perception import figures

        out = Path(figures_dir)
        out.mkdir(parents=True, exist_ok=True)
        ap = det.average_precision(detections, truth, model_config.num_classes)
        o = result["overall"]
        figures.pr_curves(ap["pr50"], index["classes"], out / "pr_curve.png",
                          title=f"{o['images']} held-out images: mAP@0.5 {o['map50']:.3f}, mAP@0.5:0.95 {o['map50_95']:.3f}",
                          ap50={c: v["ap50"] for c, v in ap["per_class"].items()})
        n = min(examples, len(detections))
        figures.examples_grid(arrays["images"][:n], detections[:n], truth[:n], index["classes"], out / "examples.png",
                              score_threshold=score_threshold)
        missed = all_missed[:examples]
        if missed:
            figures.examples_grid(arrays["images"][missed], [detections[i] for i in missed], [truth[i] for i in missed],
                                  index["classes"], out / "misses.png", score_threshold=score_threshold)
    return result


def keep(run_dir, dest) -> Path:
    """Copies a detector run's config, logs, summaries and a parameters-only checkpoint to `dest`
    (`checkpoint.keep_run`: small enough to keep in a repository; `load` and
    `door-rl detect eval|predict` read it)."""
    src = Path(run_dir)
    arrays, _, path = checkpoint.restore_latest(src / CHECKPOINTS_DIR)
    step = int(path.name.split("_")[-1])
    params = {k[len("params."):]: v for k, v in arrays.items() if k.startswith("params.")}
    return checkpoint.keep_run(src, dest, {"params": params}, step, path, what="detector run")


def read_images(paths) -> tuple[np.ndarray, list[str]]:
    """Images as uint8 [N, H, W, 3] with their names: image files (PNG, JPEG, ...) or dataset
    folders (door-rl detect dataset). All must have one size."""
    from PIL import Image

    images, names = [], []
    for p in map(Path, paths):
        if p.is_dir():
            arrays, _ = dataset.read(p)
            images.extend(arrays["images"])
            names.extend(f"{p.name}[{i}]" for i in range(len(arrays["images"])))
        elif p.is_file():
            try:
                with Image.open(p) as im:
                    images.append(np.asarray(im.convert("RGB")))
            except OSError as err:
                raise ValueError(f"{p}: not a readable image ({err})") from None
            names.append(p.name)
        else:
            raise ValueError(f"{p}: no such image file or dataset folder")
    if not images:
        raise ValueError("no images given")
    shapes = {im.shape for im in images}
    if len(shapes) > 1:
        raise ValueError(f"images must all have one size, got {sorted(shapes)}")
    return np.stack(images).astype(np.uint8), names


def predict(run_dir, paths, score_threshold: float = 0.5, draw_dir=None) -> list[dict]:
    """Detections for image files or dataset folders: per image its name and boxes (u0, v0, u1,
    v1 in pixels), scores and class names above `score_threshold`; optionally drawn to `draw_dir`."""
    check_range("score_threshold", score_threshold, 0.0, 1.0)
    record = _run_record(run_dir)
    width, height = record["data"]["index"]["image_size"]
    class_names = record["data"]["index"]["classes"]
    images, names = read_images(paths)
    if images.shape[1:3] != (height, width):
        raise ValueError(f"the detector was trained on {width}x{height} images; got {images.shape[2]}x{images.shape[1]}")
    model_config, params = load(run_dir)
    results = []
    for name, (b, s, c) in zip(names, detect(model_config, params, images)):
        keep_ = s >= score_threshold
        results.append({"image": name, "boxes": np.round(b[keep_], 2).tolist(), "scores": np.round(s[keep_], 4).tolist(),
                        "classes": [class_names[int(k)] for k in c[keep_]]})
    if draw_dir is not None:
        from door_rl.perception import figures

        out = Path(draw_dir)
        out.mkdir(parents=True, exist_ok=True)
        for image, r in zip(images, results):
            stem = r["image"].replace("[", "_").replace("]", "").rsplit(".", 1)[0]
            figures.draw_boxes(image, r["boxes"], r["classes"], r["scores"]).save(out / f"{stem}_detections.png")
    return results
