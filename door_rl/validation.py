"""Input checks that fail early with a message naming the field and the allowed range."""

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
