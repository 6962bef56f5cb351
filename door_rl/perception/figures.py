"""Pictures of the detector's results: boxes drawn on images, precision-recall curves, example grids.

Boxes are drawn with Pillow (a dependency of the package); the curves use matplotlib, imported
only when one is drawn.

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# One colour per handle class (lever, knob, pull bar, then cycling), ground truth in white.
CLASS_COLOURS = ((255, 80, 60), (60, 200, 255), (255, 210, 40), (160, 255, 120), (220, 120, 255))
TRUTH_COLOUR = (255, 255, 255)


def draw_boxes(image_u8, boxes, labels, scores=None, truth_boxes=(), class_names=None, scale: int = 2):
    """A Pillow image of `image_u8` [H, W, 3] enlarged `scale` times, with detections (coloured by
    label, with their scores) and ground-truth boxes (white, dashed look by a thin outline)."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(np.asarray(image_u8, np.uint8)).resize(
        (image_u8.shape[1] * scale, image_u8.shape[0] * scale), Image.NEAREST)
    draw = ImageDraw.Draw(im)
    for b in truth_boxes:
        draw.rectangle([v * scale for v in b], outline=TRUTH_COLOUR, width=1)
    names = list(class_names) if class_names is not None else None
    for i, (b, label) in enumerate(zip(boxes, labels)):
        k = names.index(label) if names and label in names else (label if isinstance(label, (int, np.integer)) else 0)
        colour = CLASS_COLOURS[int(k) % len(CLASS_COLOURS)]
        draw.rectangle([v * scale for v in b], outline=colour, width=2)
        text = str(label) if scores is None else f"{label} {scores[i]:.2f}"
        draw.text((b[0] * scale + 2, max(0, b[1] * scale - 11)), text, fill=colour)
    return im


def examples_grid(images, detections, truth, class_names, path, columns: int = 4, scale: int = 2,
                  score_threshold: float = 0.5):
    """A PNG grid of images with detections above `score_threshold` and ground-truth boxes."""
    from PIL import Image

    tiles = []
    for image, (b, s, c), (gb, _) in zip(images, detections, truth):
        keep = np.asarray(s) >= score_threshold
        tiles.append(draw_boxes(image, np.asarray(b)[keep], [class_names[int(k)] for k in np.asarray(c)[keep]],
                                np.asarray(s)[keep], truth_boxes=gb, scale=scale, class_names=class_names))
    if not tiles:
        raise ValueError("no images to draw")
    w, h = tiles[0].size
    rows = -(-len(tiles) // columns)
    grid = Image.new("RGB", (columns * w, rows * h), (0, 0, 0))
    for i, tile in enumerate(tiles):
        grid.paste(tile, ((i % columns) * w, (i // columns) * h))
    grid.save(path)
    return Path(path)


def pr_curves(pr50: dict, class_names, path, title: str | None = None, ap50: dict | None = None):
    """Precision against recall at IoU 0.5, one curve per class (`average_precision`'s "pr50")."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.8, 4.0))
    for c, (recall, precision) in sorted(pr50.items()):
        label = class_names[c] + (f" (AP50 {ap50[c]:.3f})" if ap50 and c in ap50 else "")
        ax.plot(np.concatenate([[0.0], recall]), np.concatenate([[1.0], precision]), label=label,
                color=np.array(CLASS_COLOURS[c % len(CLASS_COLOURS)]) / 255.0 * 0.85)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1.01)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return Path(path)
