"""door_rl.io.records: JSON-ready values as the three converters it replaced made them, the
atomic JSON writer, the markdown table's exact text and the provenance stamp."""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from door_rl.deploy.runner import jsonable as runner_jsonable
from door_rl.io import records


def _standin_eval_jsonable(x):
    """sim.standin_eval's converter before records: a round trip through json."""
    return json.loads(json.dumps(x, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))


def _run_dir_jsonable(x):
    """training.run_dir's converter before records: tuples to lists, everything else as it was."""
    if isinstance(x, dict):
        return {k: _run_dir_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_run_dir_jsonable(v) for v in x]
    return x


@dataclasses.dataclass
class Inner:
    gains: tuple = (0.8, 1.2)
    offset: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.5, -1.0], np.float32))


@dataclasses.dataclass
class Outer:
    name: str = "door"
    steps: np.int64 = np.int64(7)
    inner: Inner = dataclasses.field(default_factory=Inner)
    folder: Path = Path("runs/a")


SAMPLE = {"f32": np.float32(0.25), "f64": np.float64(1.5), "i": np.int64(-3), "u8": np.uint8(200), "b": np.bool_(True),
          "arr": np.arange(3), "mat": np.array([[1.0, 2.5], [3.0, 4.0]]), "bools": np.array([True, False]),
          "tuple": (1, (2.0, "x")), "nested": [{"k": (np.float32(0.5),)}], "none": None, "s": "text", "py": 2,
          "path": Path("a/b.json"), "nan": float("nan"), "inf": np.float64(np.inf), "nan_arr": np.array([np.nan, 1.0])}


def _text(x) -> str:  # NaN != NaN: compare what json writes
    return json.dumps(x, sort_keys=True)


def test_numpy_values_become_python_ones():
    out = records.to_jsonable(SAMPLE)
    assert out["f32"] == 0.25 and type(out["f32"]) is float
    assert out["i"] == -3 and type(out["i"]) is int and out["u8"] == 200 and type(out["u8"]) is int
    assert out["b"] is True and out["bools"] == [True, False]
    assert out["arr"] == [0, 1, 2] and out["mat"] == [[1.0, 2.5], [3.0, 4.0]]
    assert out["tuple"] == [1, [2.0, "x"]] and out["nested"] == [{"k": [0.5]}]
    assert out["path"] == str(Path("a/b.json")) and out["none"] is None and out["s"] == "text"
    assert math.isnan(out["nan"]) and out["inf"] == math.inf and math.isnan(out["nan_arr"][0])
    assert json.loads(json.dumps(out)) is not None  # plain types only: json needs no default


def test_the_same_output_as_the_converters_it_replaced():
    # sim.standin_eval's round trip through json: NaN and Inf kept as floats.
    assert _text(records.to_jsonable(SAMPLE)) == _text(_standin_eval_jsonable(SAMPLE))
    # The runner's: NaN and Inf as null, the log strict JSON.
    strict = records.to_jsonable(SAMPLE, nan_to_null=True)
    assert strict["nan"] is None and strict["inf"] is None and strict["nan_arr"] == [None, 1.0]
    assert _text(strict) == _text(runner_jsonable(SAMPLE))
    json.dumps(strict, allow_nan=False)
    # training.run_dir's (an env config's fields: plain values and tuples), NaN kept.
    fields = {"impl": "warp", "dt": 0.02, "steps": 500, "on": False, "speed": (0.125, 0.25), "limit": float("nan"),
              "nested": {"range": (1.0, 6.0)}, "none": None}
    assert _text(records.to_jsonable(fields)) == _text(_run_dir_jsonable(fields))


def test_dict_keys_are_written_as_json_writes_them():
    x = {1: "a", 2.5: "b", None: "c", "s": "d", np.int64(4): "e", False: "f"}
    assert records.to_jsonable(x) == json.loads(json.dumps({1: "a", 2.5: "b", None: "c", "s": "d", 4: "e", False: "f"}))
    assert records.to_jsonable(x) == {"1": "a", "2.5": "b", "null": "c", "s": "d", "4": "e", "false": "f"}


def test_nested_dataclasses_become_dicts_of_their_fields():
    out = records.to_jsonable(Outer())
    assert out == {"name": "door", "steps": 7, "inner": {"gains": [0.8, 1.2], "offset": [0.5, -1.0]},
                   "folder": str(Path("runs/a"))}
    assert out == records.to_jsonable(dataclasses.asdict(Outer()))
    assert records.to_jsonable([Outer()])[0] == out


def test_write_json_writes_the_record_and_its_options(tmp_path):
    path = tmp_path / "r.json"
    assert records.write_json(path, {"a": (1, 2)}) == path
    assert path.read_text() == json.dumps({"a": [1, 2]}, indent=2)
    records.write_json(path, {"a": 1}, indent=1, end="\n")
    assert path.read_text() == '{\n "a": 1\n}\n'
    records.write_json(path, {"v": np.float32(0.5)}, default=float)
    assert json.loads(path.read_text()) == {"v": 0.5}


def test_a_failed_write_leaves_the_old_file_intact(tmp_path, monkeypatch):
    path = tmp_path / "r.json"
    records.write_json(path, {"old": True})
    before = path.read_text()
    with pytest.raises(TypeError):  # json cannot serialise it: nothing is written
        records.write_json(path, {"new": object()})
    assert path.read_text() == before
    with pytest.raises(ValueError):
        records.write_json(path, {"nan": float("nan")}, allow_nan=False)
    assert path.read_text() == before

    def fail(self, target):  # killed between writing the temporary file and renaming it
        raise OSError("disk gone")

    monkeypatch.setattr(Path, "replace", fail)
    with pytest.raises(OSError, match="disk gone"):
        records.write_json(path, {"new": 1})
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]  # no temporary file left behind


def test_checkpoint_writes_json_with_the_same_writer():
    from door_rl.io import checkpoint

    assert checkpoint.write_json is records.write_json


def test_markdown_table_text():
    text = records.markdown_table(["run", "s", "note"], [["a", 1.5, "—"], ["b", 2, ""]])
    assert text == "| run | s | note |\n|---|---|---|\n| a | 1.5 | — |\n| b | 2 | |"
    assert records.markdown_table(["x"], []) == "| x |\n|---|"
    with pytest.raises(ValueError, match="row 1 has 1 cells, the header 2"):
        records.markdown_table(["a", "b"], [[1, 2], [3]])


def test_provenance_stamps_command_machine_and_date():
    before = datetime.datetime.now(datetime.timezone.utc).date().isoformat()
    p = records.provenance("python experiments/x.py --out y")
    after = datetime.datetime.now(datetime.timezone.utc).date().isoformat()
    assert list(p) == ["command", "machine", "date"]
    assert p["command"] == "python experiments/x.py --out y"
    assert p["date"] in (before, after) and p["date"] == records.today()
    assert p["machine"] == records.machine() and p["machine"].endswith(" CPUs")
    assert records.provenance(device="NVIDIA H100 80GB HBM3")["machine"] == "NVIDIA H100 80GB HBM3"
    assert records.provenance()["command"].startswith("python ")


def test_records_imports_no_jax():
    code = "import sys, door_rl.io.records; print(sorted(m for m in ('jax', 'jaxlib', 'orbax') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
