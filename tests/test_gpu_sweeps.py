"""experiments/gpu_sweeps.py's archives: a sweep folder packed with its checkpoints comes back
into a fresh state folder (a device machine that went back between calls), is not unpacked over
a folder still there (a warm machine's is newer), and an archive of anything else is refused."""

import sys
import tarfile
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

import gpu_sweeps  # noqa: E402


def _sweep_folder(root: Path, text: str) -> Path:
    folder = root / "paper_regime1_trpo_long"
    (folder / "points" / "a" / "checkpoints" / "step_000000025").mkdir(parents=True)
    (folder / "points" / "a" / "checkpoints" / "step_000000025" / "state.npz").write_text(text)
    (folder / "points" / "a" / "config.json").write_text("{}")
    return folder


def test_a_packed_sweep_with_checkpoints_is_restored_into_a_fresh_state(tmp_path):
    folder = _sweep_folder(tmp_path / "call1", "chunk 25")
    gpu_sweeps.pack(tmp_path / "sweep.tar.gz", folder, skip=None)
    without = tmp_path / "without.tar.gz"
    gpu_sweeps.pack(without, folder, skip="checkpoints")
    assert not any("checkpoints" in m.name for m in tarfile.open(without).getmembers())

    state = tmp_path / "state"
    state.mkdir()
    gpu_sweeps.restore(state, [tmp_path / "sweep.tar.gz"])
    restored = state / "paper_regime1_trpo_long" / "points" / "a" / "checkpoints" / "step_000000025" / "state.npz"
    assert restored.read_text() == "chunk 25"

    restored.write_text("chunk 50")  # the warm machine went on: its folder is kept
    gpu_sweeps.restore(state, [tmp_path / "sweep.tar.gz"])
    assert restored.read_text() == "chunk 50"


def test_an_archive_of_several_folders_is_refused(tmp_path):
    for name in ("one", "two"):
        (tmp_path / "src" / name).mkdir(parents=True)
    with tarfile.open(tmp_path / "two.tar.gz", "w:gz") as tar:
        for name in ("one", "two"):
            tar.add(tmp_path / "src" / name, arcname=name)
    with pytest.raises(SystemExit, match="want one sweep folder at its top"):
        gpu_sweeps.restore(tmp_path / "state", [tmp_path / "two.tar.gz"])
