"""The tested range of the simulator stack (door_rl/versions.py): read from pyproject.toml, the
tested set inside it, and one warning line, once per process, for an installed version outside it."""

from __future__ import annotations

import subprocess
import sys
import tomllib
import warnings
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from door_rl import versions

ROOT = Path(__file__).resolve().parents[1]


def _pinned() -> dict:
    lines = [ln.strip() for ln in (ROOT / "constraints.txt").read_text().splitlines()]
    pairs = (ln.split("==") for ln in lines if ln and not ln.startswith("#"))
    return {versions._canonical(name): version for name, version in pairs}


def test_the_range_is_pyprojects_and_bounds_every_fast_mover_on_both_sides():
    ranges = versions.tested_ranges()
    assert set(ranges) == set(versions.FAST_MOVERS)
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    declared = {versions._canonical(r.name): r.specifier for r in map(Requirement, deps)}
    for name, spec in ranges.items():
        assert spec == declared[name]
        ops = {s.operator for s in spec}
        assert ops & {">=", "=="} and ops & {"<=", "=="}, (name, str(spec))  # bounded below and above
    # The tested set (constraints.txt, what .ci/run installs) lies inside the range.
    pinned = _pinned()
    for name, spec in ranges.items():
        assert spec.contains(pinned[name], prereleases=True), (name, pinned[name], str(spec))


def test_an_installed_version_outside_the_range_warns_once_in_one_line(monkeypatch):
    real = metadata.version
    monkeypatch.setattr(versions.metadata, "version", lambda name: "9.9.0" if name == "mujoco-mjx" else real(name))
    monkeypatch.setattr(versions, "_checked", False)
    monkeypatch.delenv("DOOR_RL_NO_VERSION_CHECK", raising=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = versions.check_tested_range()
        assert versions.check_tested_range() == []  # once per process
    spec = versions._describe(versions.tested_ranges()["mujoco-mjx"])
    assert found == [("mujoco-mjx", "9.9.0", spec)]
    lines = [str(w.message) for w in caught if issubclass(w.category, versions.UntestedVersionWarning)]
    assert len(lines) == 1 and "\n" not in lines[0]
    assert f"mujoco-mjx 9.9.0 (tested: {spec})" in lines[0] and spec.startswith(">=")


def test_no_warning_in_the_tested_set_and_none_for_a_package_not_installed(monkeypatch):
    pinned = _pinned()
    monkeypatch.setattr(versions.metadata, "version", lambda name: pinned[versions._canonical(name)])
    assert versions.outside_tested_range() == []

    def missing(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(versions.metadata, "version", missing)  # the robot runner's install: numpy only
    assert versions.outside_tested_range() == []


def test_importing_door_rl_checks_the_range_without_importing_jax():
    code = ("import sys, door_rl; from door_rl import versions; "
            "assert versions._checked; assert 'jax' not in sys.modules and 'mujoco' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
