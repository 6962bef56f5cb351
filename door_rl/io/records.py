"""The records a run, a benchmark or an experiment writes: values made JSON-ready (`to_jsonable`),
JSON written atomically (`write_json`), GitHub markdown tables (`markdown_table`) and the stamp
of where and when a record was made (`provenance`: command, machine, date; `today`, `machine`).

One owner for these, so that every script's files read alike: the benchmarks in benchmarks/, the
experiments in experiments/, and the training layer's run folders.

Layer: io (imports nothing of door_rl; numpy and the standard library only, no jax, so that any
layer allowed to import door_rl.io may use it without pulling in the training stack).
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import platform
import sys
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

__all__ = ["machine", "markdown_table", "provenance", "to_jsonable", "today", "write_json"]


# ----------------------------------------------------------------------------- JSON values
def to_jsonable(obj, *, nan_to_null: bool = False):
    """`obj` as plain JSON types: dicts (keys as `json.dumps` writes them), lists, str, int,
    float, bool and None.

    Tuples become lists; numpy scalars and arrays (and anything else with `tolist`, such as a jax
    array) their Python values and nested lists; dataclass instances dicts of their fields;
    paths and anything else their `str`. NaN and ±Inf stay floats (`json.dumps` writes them as
    NaN / Infinity, as the records have always held them) unless `nan_to_null`, which makes them
    None, for files that must stay strict JSON (the runner's logs).
    """
    if obj is None or isinstance(obj, bool):
        return obj
    if isinstance(obj, str):  # np.str_ or a str Enum: the text itself, as json.dumps writes it
        return str.__str__(obj)
    if isinstance(obj, int):  # an IntEnum or other int subclass: its value, as json.dumps writes it
        return int(obj)
    if isinstance(obj, float):  # np.float64 is a float too
        v = float(obj)
        return None if nan_to_null and not math.isfinite(v) else v
    if isinstance(obj, dict):
        return {_key(k): to_jsonable(v, nan_to_null=nan_to_null) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, nan_to_null=nan_to_null) for v in obj]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        # Fields one level at a time (not dataclasses.asdict): asdict deep-copies every value,
        # which numpy arrays and jax arrays inside a config do not need.
        return {f.name: to_jsonable(getattr(obj, f.name), nan_to_null=nan_to_null) for f in dataclasses.fields(obj)}
    if isinstance(obj, (np.generic, np.ndarray)) or hasattr(obj, "tolist"):
        return to_jsonable(obj.tolist(), nan_to_null=nan_to_null)
    return str(obj)  # a path, an enum, a set: their text, as the converters before this one wrote them


def _key(k) -> str:
    """A dict key as `json.dumps` writes it, so that the record in memory and the one read back
    from its file agree (json turns 1 into "1", True into "true", None into "null")."""
    if isinstance(k, str):
        return k
    if k is None or isinstance(k, (bool, np.bool_)):
        return json.dumps(None if k is None else bool(k))
    if isinstance(k, (int, float, np.integer, np.floating)):
        return json.dumps(k.item() if isinstance(k, np.generic) else k)
    return str(k)


def write_json(path, record, *, indent: int | None = 2, end: str = "", **dumps) -> Path:
    """Writes `record` as JSON to `path` atomically: serialised first, written to a temporary file
    beside it, then renamed into place, so that neither a value JSON cannot hold nor a process
    killed midway leaves a half-written file (the old one stays as it was).

    `indent` and the other `json.dumps` arguments (`default=`, `allow_nan=`, ...) as json takes
    them; `end` is written after the JSON (e.g. "\\n").
    """
    path = Path(path)
    text = json.dumps(record, indent=indent, **dumps) + end
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


# ----------------------------------------------------------------------------- markdown
def markdown_table(header: Sequence, rows: Iterable[Sequence]) -> str:
    """The text of a GitHub markdown table: the header's cells, a `|---|` rule, one line per row
    (no newline after the last).

    Cells are written with `str` as they are (a `|` in one is not escaped); an empty cell is
    written as a single space between its bars. Every row has the header's number of cells.
    """
    header = [str(c) for c in header]
    lines = [_line(header), "|" + "---|" * len(header)]
    for i, row in enumerate(rows):
        cells = [str(c) for c in row]
        if len(cells) != len(header):
            raise ValueError(f"markdown_table: row {i} has {len(cells)} cells, the header {len(header)}")
        lines.append(_line(cells))
    return "\n".join(lines)


def _line(cells: list[str]) -> str:
    return "|" + "|".join(f" {c} " if c else " " for c in cells) + "|"


# ----------------------------------------------------------------------------- provenance
def today() -> str:
    """Today's date in UTC, ISO format (2026-12-31): what every record's "date" holds."""
    return datetime.datetime.now(datetime.timezone.utc).date().isoformat()


def machine(device: str | None = None) -> str:
    """The machine a record was made on, in the records' words: `device` where given (a GPU's
    name, as jax's device_kind or nvidia-smi gives it), else the CPU's architecture and count,
    "x86_64, 2 CPUs"."""
    if device:
        return str(device)
    return f"{platform.machine()}, {os.cpu_count()} CPUs"


def provenance(command: str | None = None, *, device: str | None = None) -> dict:
    """{"command", "machine", "date"} of a record: `command` (by default this process's command
    line, "python " and sys.argv), `machine(device)` and `today()`."""
    if command is None:
        command = " ".join(["python", *sys.argv])
    return {"command": command, "machine": machine(device), "date": today()}
