"""Input checks that fail early with a message naming the field and the allowed range.

Layer: validation (the bottom: imports nothing of door_rl, and no jax).
"""

from __future__ import annotations


def check_int(name: str, value, lo: int, hi: int) -> None:
    """Raises ValueError unless `value` is an int (not a bool) in [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")


def check_range(name: str, value, lo: float, hi: float) -> None:
    """Raises ValueError unless `value` is a number in [lo, hi] (NaN fails)."""
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a number in [{lo:g}, {hi:g}], got {value!r}") from err
    if not (lo <= v <= hi):
        raise ValueError(f"{name} must be in [{lo:g}, {hi:g}], got {v:g}")


def read_json(path, what: str = "file"):
    """The parsed JSON of `path`; a missing, unreadable or invalid file is a ValueError naming it."""
    import json
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{what} {path}: no such file")
    try:
        return json.loads(path.read_text())
    except UnicodeDecodeError as err:
        raise ValueError(f"{what} {path}: not a text file ({err.reason})") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{what} {path}: invalid JSON at line {err.lineno}, column {err.colno} ({err.msg})") from None
    except OSError as err:
        raise ValueError(f"{what} {path}: cannot be read ({err.strerror})") from None


def check_known_fields(owner: str, given, known) -> None:
    """Raises ValueError naming the fields of `given` (a mapping) that `owner` does not have."""
    if not isinstance(given, dict):
        raise ValueError(f"{owner} must be a mapping of field names to values, got {type(given).__name__}")
    unknown = sorted(set(given) - set(known))
    if unknown:
        raise ValueError(f"unknown {owner} field(s) {unknown}; known: {sorted(known)}")


def parse_assignments(items, option: str = "--env-set") -> dict:
    """{name: value} of NAME=VALUE strings (a repeatable command-line option such as --env-set).

    Values are parsed as JSON where they can be (numbers, true / false, null, lists, objects) and
    kept as strings otherwise; a later item overrides an earlier one with the same name. An item
    without "=" or without a name is a ValueError naming `option` and the item.
    """
    import json

    out = {}
    for item in items or ():
        name, sep, value = str(item).partition("=")
        if not sep or not name.strip():
            raise ValueError(f"{option} expects name=value, got {item!r}")
        try:
            out[name.strip()] = json.loads(value)
        except ValueError:  # json.JSONDecodeError is a ValueError: not JSON, so the text itself
            out[name.strip()] = value
    return out
