"""Training the handle detector end to end on the CPU (render, train, checkpoint, load, evaluate)
must learn, and bad inputs to `detect` and `dataset.read` must fail with a clear ValueError."""

import csv
import json

import jax
import numpy as np
import pytest

from door_rl.perception import dataset
from door_rl.perception import detector as det
from door_rl.perception import train_detector as td
from door_rl.io import checkpoint

# Tiny images and the narrowest network keep compilation (most of this file's time) short. The
# camera stays within 15-50 cm of the handle so that handles span about 10-60 pixels at this size:
# from the paper's 10-100 cm most boxes would be 3-15 pixels, too few cells for a short run.
DATA = dataset.DatasetConfig(width=64, height=48, batch=64, distance_cm=(15.0, 50.0))
# 128 held-out images (the first 128 of the 256 this file held out before: seed 1 renders the same
# images first): each evaluation below takes half as long, and the score moves little (0.38 on
# these 128 against 0.40 on the 256). The training set and steps set what the detector learns and
# the threshold below, so they stay.
TRAIN_IMAGES, TEST_IMAGES = 512, 128
TRAIN = td.DetectorTrainConfig(steps=200, batch_size=16, learning_rate=1e-2, width=8, seed=0, log_every=50,
                               checkpoint_every=200)
# Measured on this CPU (mAP@0.5 on 256 held-out images): 0.40 here, 0.39-0.46 over three
# training / held-out dataset pairs and two initialisations; 0.04-0.09 after the first 50 of
# these steps and 0.21-0.32 after 100. On the 128 held out now: 0.38 here. The mean-box
# predictor below scores 0, and so does the untrained detector.
MIN_MAP50 = 0.2


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """(train dir, test dir, run dir, training summary): datasets rendered and a detector trained once."""
    root = tmp_path_factory.mktemp("detector")
    # On the CPU, XLA compiles many random draws in one function very slowly with JAX's default
    # partitionable threefry (the detector's initialiser: about 30 s here, against 10 s without;
    # the renderer's scene draws: 16 s against 10 s). The other mode gives other draws, just as
    # deterministic: other scenes and initial weights, from the same distributions.
    with jax.threefry_partitionable(False):
        renderer = dataset.Renderer(DATA)
        train_dir = dataset.write(root / "train", renderer, seed=0, count=TRAIN_IMAGES, shard_size=256)
        # Held-out images come from another seed: other scenes, colours and camera poses.
        test_dir = dataset.write(root / "test", renderer, seed=1, count=TEST_IMAGES)
        summary = td.train(train_dir, root / "run", TRAIN, log=lambda line: None)
    return train_dir, test_dir, root / "run", summary


def test_evaluating_a_kept_detector_leaves_its_folder_as_it_is(trained_run, tmp_path, monkeypatch):
    from door_rl import cli

    _, test_dir, run, _ = trained_run
    kept = td.keep(run, tmp_path / "kept")
    meta = checkpoint.latest_meta(kept / "checkpoints")
    assert meta["kept"] is True and "params_only" not in meta and meta["step"] == TRAIN.steps
    before = {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(kept.rglob("*")) if p.is_file()}
    monkeypatch.chdir(tmp_path)
    assert cli.main(["detect", "eval", str(kept), "--data", str(test_dir)]) == 0
    after = {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(kept.rglob("*")) if p.is_file()}
    assert after == before
    result = json.loads((tmp_path / "runs" / "eval" / "kept" / f"eval_{test_dir.name}.json").read_text())
    assert result["overall"]["images"] == TEST_IMAGES


def _mean_box_map50(train_dir, test_dir):
    """mAP@0.5 of a detector that ignores the image: every image gets the training set's mean box
    with its most common class (what the labels' statistics alone give)."""
    train, _ = dataset.read(train_dir)
    test, _ = dataset.read(test_dir)
    box = train["boxes"][train["has_box"]].mean(axis=0)
    cls = np.bincount(train["classes"][train["has_box"]]).argmax()
    guesses = [(box[None], np.ones(1), np.array([cls]))] * len(test["images"])
    none = (np.zeros((0, 4)), np.zeros(0, int))
    truth = [(test["boxes"][i][None], test["classes"][i][None]) if test["has_box"][i] else none
             for i in range(len(test["images"]))]
    return det.average_precision(guesses, truth, len(dataset.CLASSES))["map50"]


def test_a_short_run_learns_to_find_handles_on_held_out_images(trained_run):
    train_dir, test_dir, run, summary = trained_run
    assert summary["steps"] == TRAIN.steps
    with open(run / "metrics.csv", newline="") as f:
        losses = [float(row["loss/total"]) for row in csv.DictReader(f)]  # steps 50, 100, 150, 200
    # One batch's loss is noisy: the last two rows against the first.
    assert np.mean(losses[-2:]) < 0.8 * losses[0], losses
    result = td.evaluate(run, test_dir)  # loads the checkpoint written at the last step
    overall = result["overall"]
    chance = _mean_box_map50(train_dir, test_dir)
    print(f"mAP@0.5 {overall['map50']:.3f} (mean box {chance:.3f}), mAP@0.5:0.95 {overall['map50_95']:.3f}, "
          f"precision {overall['precision']:.3f}, recall {overall['recall']:.3f} at score 0.5")
    assert overall["images"] == TEST_IMAGES
    assert overall["map50"] >= MIN_MAP50, result
    assert overall["map50"] >= chance + 0.1, (overall["map50"], chance)


# ----------------------------------------------------------------------------- bad input to detect
@pytest.fixture(scope="module")
def abstract_model():
    # Shapes only: the checks must fire before anything is traced or compiled, so no weights are needed.
    config = det.DetectorConfig(num_classes=3, width=8)
    params = jax.eval_shape(lambda k: det.Detector(config).init(k, np.zeros((1, 48, 64, 3), np.float32))["params"],
                            jax.random.PRNGKey(0))
    return config, params


@pytest.mark.parametrize("shape", [(48, 64, 3), (2, 48, 64), (2, 48, 64, 4), (2, 3, 48, 64)],
                         ids=["no batch axis", "no channel axis", "RGBA", "channels first"])
def test_detect_rejects_images_of_the_wrong_shape(abstract_model, shape):
    with pytest.raises(ValueError, match=r"detect: images must be \[N, H, W, 3\] RGB, got shape"):
        td.detect(*abstract_model, np.zeros(shape, np.uint8))


def test_detect_rejects_float_images(abstract_model):
    with pytest.raises(ValueError, match="detect: images must be uint8 .* got float32"):
        td.detect(*abstract_model, np.zeros((2, 48, 64, 3), np.float32))


def test_detect_rejects_bad_batch_and_threshold(abstract_model):
    images = np.zeros((2, 48, 64, 3), np.uint8)
    with pytest.raises(ValueError, match="detect batch must be an integer"):
        td.detect(*abstract_model, images, batch=0)
    with pytest.raises(ValueError, match="detect score_threshold must be in"):
        td.detect(*abstract_model, images, score_threshold=1.5)


# ----------------------------------------------------------------------------- bad datasets on disk
def _write_fake_dataset(out, count=4, width=8, height=6):
    """A dataset in write()'s format, made by hand (no rendering): one shard of blank images."""
    out.mkdir(parents=True)
    arrays = {"images": np.zeros((count, height, width, 3), np.uint8), "boxes": np.zeros((count, 4), np.float32),
              "has_box": np.zeros(count, bool), "classes": np.zeros(count, np.int32),
              "distance_cm": np.full(count, 50.0, np.float32)}
    np.savez_compressed(out / "shard_00000.npz", **arrays)
    index = {"format_version": dataset.FORMAT_VERSION, "seed": 0, "count": count, "classes": list(dataset.CLASSES),
             "image_size": [width, height], "arrays": {k: "" for k in arrays},
             "shards": [{"file": "shard_00000.npz", "first_image": 0, "count": count}]}
    (out / "index.json").write_text(json.dumps(index))
    return out


def _edit_index(out, **fields):
    index = json.loads((out / "index.json").read_text())
    index.update(fields)
    (out / "index.json").write_text(json.dumps(index))


@pytest.fixture
def fake(tmp_path):
    out = _write_fake_dataset(tmp_path / "ds")
    # It reads back as it is: each test below breaks one thing, and only that can make it fail.
    arrays, index = dataset.read(out)
    assert arrays["images"].shape == (4, 6, 8, 3) and index["count"] == 4
    return out


def test_read_rejects_a_missing_or_empty_folder(tmp_path):
    with pytest.raises(ValueError, match="is not a dataset .no such folder"):
        dataset.read(tmp_path / "nowhere")
    with pytest.raises(ValueError, match=r"is not a dataset \(no index.json\)"):
        dataset.read(tmp_path)


def test_read_rejects_shards_without_an_index(fake):
    (fake / "index.json").unlink()
    with pytest.raises(ValueError, match=r"ds is not a dataset \(no index.json\)"):
        dataset.read(fake)


def test_read_rejects_an_index_that_is_not_json(fake):
    (fake / "index.json").write_text('{"format_version": 1, "count": ')
    with pytest.raises(ValueError, match=r"index.json: not valid JSON"):
        dataset.read(fake)
    (fake / "index.json").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ValueError, match=r"index.json: not valid JSON"):
        dataset.read(fake)
    (fake / "index.json").write_text("[1, 2, 3]")
    with pytest.raises(ValueError, match=r"index.json: expected a JSON object, got list"):
        dataset.read(fake)


def test_read_names_the_fields_an_index_lacks(fake):
    index = json.loads((fake / "index.json").read_text())
    del index["shards"], index["image_size"]
    (fake / "index.json").write_text(json.dumps(index))
    with pytest.raises(ValueError, match=r"index.json: missing field\(s\) image_size, shards"):
        dataset.read(fake)


@pytest.mark.parametrize("fields, message", [
    ({"format_version": 99}, "format_version 99 is not"),
    ({"image_size": [8]}, r"image_size must be \[width, height\]"),
    ({"shards": []}, "shards must be a non-empty list"),
    ({"shards": [{"count": 4}]}, r"shards\[0\] must have a file name and a count"),
    ({"count": 5}, "4 images on disk, index says 5"),
    ({"count": "4"}, "count must be an integer, got '4'"),
    ({"arrays": ["images"]}, "arrays must map array names to descriptions"),
    ({"image_size": [16, 12]}, r"images are uint8 \(4, 6, 8, 3\), index.json says uint8 \[N, 12, 16, 3\]"),
    ({"arrays": {"images": "", "boxes": "", "has_box": "", "classes": "", "handle_pos": ""}},
     "shard_00000.npz: missing array.s. handle_pos"),
], ids=["version", "image_size", "no shards", "shard entry", "count", "count type", "arrays type", "image size",
        "array listed"])
def test_read_rejects_an_index_that_disagrees_with_the_format_or_the_shards(fake, fields, message):
    _edit_index(fake, **fields)
    with pytest.raises(ValueError, match=message):
        dataset.read(fake)


def test_read_rejects_missing_truncated_or_garbage_shards(fake):
    shard = fake / "shard_00000.npz"
    good = shard.read_bytes()
    shard.write_bytes(good[: len(good) // 2])
    with pytest.raises(ValueError, match=r"shard_00000.npz: cannot read the shard"):
        dataset.read(fake)
    shard.write_bytes(b"not an npz file at all" * 10)
    with pytest.raises(ValueError, match=r"shard_00000.npz: cannot read the shard"):
        dataset.read(fake)
    shard.unlink()
    with pytest.raises(ValueError, match=r"shard_00000.npz: shard listed in index.json is missing"):
        dataset.read(fake)


def test_read_rejects_shards_whose_arrays_disagree(fake):
    shard = fake / "shard_00000.npz"
    with np.load(shard) as z:
        arrays = {k: z[k] for k in z.files}
    np.savez_compressed(shard, **{**arrays, "boxes": arrays["boxes"][:3]})
    with pytest.raises(ValueError, match=r"array boxes has shape \(3, 4\), index.json says 4 images"):
        dataset.read(fake)
    np.savez_compressed(shard, **{**arrays, "images": arrays["images"].astype(np.float32)})
    with pytest.raises(ValueError, match=r"images are float32"):
        dataset.read(fake)
    del arrays["classes"]
    np.savez_compressed(shard, **arrays)
    with pytest.raises(ValueError, match=r"missing array.s. classes"):
        dataset.read(fake)


def test_read_rejects_shards_with_different_arrays(fake):
    # A second shard with an array the first lacks (depth kept in one and not the other).
    with np.load(fake / "shard_00000.npz") as z:
        arrays = {k: z[k] for k in z.files}
    np.savez_compressed(fake / "shard_00001.npz", **arrays, depth_m=np.zeros((4, 6, 8), np.float32))
    _edit_index(fake, count=8, shards=[{"file": "shard_00000.npz", "first_image": 0, "count": 4},
                                       {"file": "shard_00001.npz", "first_image": 4, "count": 4}])
    with pytest.raises(ValueError, match=r"shard_00001.npz: arrays .*depth_m.* differ from the first shard's"):
        dataset.read(fake)
