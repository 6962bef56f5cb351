"""The versions door_rl was tested with, and one warning when an installed one lies outside them.

The simulator stack moves fast and its releases change behaviour without an error: mujoco-mjx
4.2 changed what its step returns and DoorOpen silently stopped opening doors until door_rl
caught up (docs/versions.md). So `pyproject.toml` bounds the fast movers (`FAST_MOVERS`) on both
sides by the versions the suite passed with, and this module reads those bounds back from the
installed package's metadata (or from `pyproject.toml` itself when door_rl runs from a source
tree): one place holds the range.

`check_tested_range()` runs once per process when door_rl is imported. Where pip was told to
ignore the bounds (`--no-deps`, a later `pip install mujoco==...`), it warns in one line naming
each installed version and the tested range. Packages that are not installed are not checked:
the robot runner (door_rl.deploy) needs none of them. Set DOOR_RL_NO_VERSION_CHECK=1 to skip it.

Layer: versions (imports nothing of door_rl, nor jax: it reads package metadata only).
"""

from __future__ import annotations

import os
import warnings
from importlib import metadata
from pathlib import Path

__all__ = ["FAST_MOVERS", "UntestedVersionWarning", "check_tested_range", "outside_tested_range", "tested_ranges"]

# The packages whose releases have changed door_rl's physics, speed or imports between two
# installs (docs/versions.md): bounded above by the newest version tested.
FAST_MOVERS = ("jax", "mujoco", "mujoco-mjx", "mujoco-warp", "warp-lang")

_checked = False


class UntestedVersionWarning(UserWarning):
    """An installed simulator-stack package is outside the range door_rl was tested with."""


def _canonical(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def _requirement_lines() -> list[str]:
    """door_rl's own dependency lines: the source tree's pyproject.toml where door_rl runs from one
    (an editable install's metadata is as old as its install), else the installed metadata."""
    pyproject = Path(__file__).resolve().parent.parent / "pyproject.toml"
    if pyproject.is_file():
        import tomllib

        project = tomllib.loads(pyproject.read_text()).get("project", {})
        if project.get("name") == "door_rl":
            return list(project.get("dependencies", []))
    try:
        lines = metadata.requires("door_rl") or []
    except metadata.PackageNotFoundError:
        return []
    return [line for line in lines if "extra ==" not in line]


def tested_ranges() -> dict:
    """{package name: its version specifier (packaging.specifiers.SpecifierSet)} for `FAST_MOVERS`."""
    from packaging.requirements import InvalidRequirement, Requirement

    out = {}
    for line in _requirement_lines():
        try:
            req = Requirement(line)
        except InvalidRequirement:
            continue
        name = _canonical(req.name)
        if name in FAST_MOVERS and req.specifier:
            out[name] = req.specifier
    return out


def outside_tested_range() -> list[tuple[str, str, str]]:
    """[(package, installed version, tested range)] for each installed fast mover outside its range."""
    out = []
    for name, spec in tested_ranges().items():
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
        if not spec.contains(installed, prereleases=True):
            out.append((name, installed, _describe(spec)))
    return out


def _describe(spec) -> str:
    """'>=4.0.1,<=4.2.0': the lower bound first."""
    return ",".join(sorted((str(s) for s in spec), key=lambda s: (not s.startswith(">"), s)))


def check_tested_range() -> list[tuple[str, str, str]]:
    """Warns once per process, in one line, when `outside_tested_range()` finds anything; returns what it found."""
    global _checked
    if _checked or os.environ.get("DOOR_RL_NO_VERSION_CHECK", "") not in ("", "0"):
        return []
    _checked = True
    try:
        found = outside_tested_range()
    except Exception:  # noqa: BLE001 (a check that cannot read the metadata must never stop door_rl)
        return []
    if found:
        parts = ", ".join(f"{name} {installed} (tested: {spec})" for name, installed, spec in found)
        warnings.warn(f"door_rl was not tested with {parts}; results may differ: see docs/versions.md and "
                      ".ci/newest", UntestedVersionWarning, stacklevel=3)
    return found
