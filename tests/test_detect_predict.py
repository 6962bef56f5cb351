"""`door-rl detect predict` with the detector kept in trained/handle_detector: it finds the
handles of the kept sample images (held-out renders, labels alongside), and bad input is named."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from door_rl import cli
from door_rl.perception import detector as det
from door_rl.perception import train_detector

KEPT = Path(__file__).resolve().parent.parent / "trained" / "handle_detector"
SAMPLES = KEPT / "samples"


def test_the_kept_detector_finds_the_sample_handles(tmp_path, capsys):
    labels = json.loads((SAMPLES / "labels.json").read_text())
    out = tmp_path / "detections.json"
    rc = cli.main(["detect", "predict", str(KEPT), *[str(SAMPLES / l["image"]) for l in labels],
                   "--out", str(out), "--draw", str(tmp_path / "drawn")])
    assert rc == 0
    results = {r["image"]: r for r in json.loads(out.read_text())}
    for label in labels:
        r = results[label["image"]]
        assert r["classes"][:1] == [label["class"]], r
        iou, _ = det.iou_and_giou(np.array(r["boxes"][:1]), np.array([label["box"]]), xp=np)
        assert float(np.ravel(iou)[0]) > 0.8, (label, r)
    assert len(list((tmp_path / "drawn").glob("*.png"))) == len(labels)
    assert "lever" in capsys.readouterr().out


def test_predict_names_bad_input(tmp_path):
    (tmp_path / "not_an_image.png").write_text("garbage")
    with pytest.raises(ValueError, match="not_an_image.png"):
        train_detector.predict(KEPT, [tmp_path / "not_an_image.png"])
    with pytest.raises(ValueError, match="no such image"):
        train_detector.predict(KEPT, [tmp_path / "missing.png"])
    from PIL import Image

    Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(tmp_path / "small.png")
    with pytest.raises(ValueError, match="320x240"):
        train_detector.predict(KEPT, [tmp_path / "small.png"])
    assert cli.main(["detect", "predict", str(KEPT), str(tmp_path / "small.png")]) == 2
