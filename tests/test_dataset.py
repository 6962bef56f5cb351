"""The synthetic handle dataset: deterministic from a seed, labels that agree with the camera
model and the scene's geometry, and a disk format that reads back."""

import numpy as np
import pytest

from door_rl.perception import camera, dataset
from door_rl.perception import scene as handle_scene

CONFIG = dataset.DatasetConfig(width=64, height=48, batch=8)


@pytest.fixture(scope="module")
def renderer():
    return dataset.Renderer(CONFIG)


@pytest.fixture(scope="module")
def images(renderer):
    return dataset.generate(renderer, seed=3, count=16)


def test_same_seed_same_images_and_labels_whatever_the_batching(renderer, images):
    again = dataset.generate(renderer, seed=3, count=8, start=8)
    for k in images:
        np.testing.assert_array_equal(images[k][8:], again[k], err_msg=k)
    other = dataset.generate(renderer, seed=4, count=8)
    assert not np.array_equal(other["images"], images["images"][:8])


def test_every_class_and_a_range_of_distances_appear(images):
    assert set(images["classes"].tolist()) == {0, 1, 2}
    assert images["distance_cm"].min() >= 10 and images["distance_cm"].max() <= 100
    assert images["distance_cm"].max() - images["distance_cm"].min() > 30
    assert images["images"].dtype == np.uint8 and images["images"].shape == (16, 48, 64, 3)


def test_boxes_agree_with_the_camera_model_and_the_geometry(renderer, images):
    intr = renderer.intrinsics
    checked = 0
    for i in range(16):
        if not images["has_box"][i]:
            continue
        u0, v0, u1, v1 = images["boxes"][i]
        assert 0 <= u0 < u1 <= intr.width and 0 <= v0 < v1 <= intr.height
        p_cam = camera.world_to_camera(images["handle_pos"][i], images["camera_pos"][i], images["camera_mat"][i])
        u, v, depth = camera.project(intr, p_cam)
        # The grip's centre lies in the box (a pixel of slack for rasterisation).
        assert u0 - 1 <= u <= u1 + 1 and v0 - 1 <= v <= v1 + 1, (i, (u, v), images["boxes"][i])
        # The drawn distance is to the handle's front, which stands `standoff_m` out of the door; the
        # grip's centre stands `grip_out` out of it (small angle errors aside).
        shape = handle_scene.SHAPES[dataset.CLASSES[images["classes"][i]]]
        grip_out = -images["handle_pos"][i][1]
        expected = images["distance_cm"][i] / 100 + shape.standoff_m - grip_out
        assert depth == pytest.approx(expected, abs=0.01 + 0.002 * depth)
        assert 0.0 <= shape.standoff_m - grip_out < 0.05  # the grip's centre is just behind the front
        assert shape.extent_m > 0
        checked += 1
    assert checked >= 12


def test_written_dataset_reads_back(renderer, tmp_path):
    dataset.write(tmp_path / "ds", renderer, seed=5, count=10, shard_size=6)
    arrays, index = dataset.read(tmp_path / "ds")
    assert index["count"] == 10 and len(index["shards"]) == 2 and index["classes"] == list(dataset.CLASSES)
    direct = dataset.generate(renderer, seed=5, count=10)
    for k in arrays:
        np.testing.assert_array_equal(arrays[k], direct[k], err_msg=k)
    with pytest.raises(ValueError, match="not a dataset"):
        dataset.read(tmp_path)


def test_bad_dataset_config_names_the_field():
    with pytest.raises(ValueError, match=r"DatasetConfig.distance_cm\[0\] must be in \[5, 300\]"):
        dataset.DatasetConfig(distance_cm=(1.0, 50.0))
    with pytest.raises(ValueError, match="DatasetConfig.batch"):
        dataset.DatasetConfig(batch=0)
    with pytest.raises(ValueError, match="CameraIntrinsics.width"):
        dataset.DatasetConfig(width=0)

