"""Loading MJCF files: clear errors for missing or malformed files; XML ships with the package."""

import importlib.metadata
import json

import pytest

from door_rl.robot import assets
from door_rl.sim import DoorScene


def test_missing_xml_names_the_file(tmp_path):
    path = tmp_path / "nope.xml"
    with pytest.raises(assets.ModelLoadError, match="nope.xml"):
        assets.load_model(path)


def test_malformed_xml_names_the_file_and_line(tmp_path):
    path = tmp_path / "broken.xml"
    path.write_text("<mujoco>\n  <worldbody>\n    <body name='a'><geom type='sphere'/></bodyy>\n</mujoco>\n")
    with pytest.raises(assets.ModelLoadError, match=r"broken\.xml") as info:
        assets.load_model(path)
    assert "line" in str(info.value).lower()


def test_xml_that_is_not_a_scene_names_what_is_missing(tmp_path):
    path = tmp_path / "ball.xml"
    path.write_text("<mujoco><worldbody><body><freejoint/><geom type='sphere' size='0.1'/></body></worldbody></mujoco>")
    with pytest.raises(ValueError, match="door bodies"):
        DoorScene(assets.load_model(path))


def test_directory_instead_of_file(tmp_path):
    with pytest.raises(assets.ModelLoadError, match="not a file"):
        assets.load_model(tmp_path)


def test_scene_contact_pairs_are_pruned(scene):
    m = scene.model
    # Only explicit pairs collide: no geom takes part in MuJoCo's all-pairs broad phase.
    assert (m.geom_contype == 0).all() and (m.geom_conaffinity == 0).all()
    assert 0 < m.npair <= 8


def test_installed_wheel_carries_the_xml():
    try:
        dist = importlib.metadata.distribution("door_rl")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("door_rl is not installed (running from a source tree)")
    direct_url = dist.read_text("direct_url.json")
    if direct_url and json.loads(direct_url).get("dir_info", {}).get("editable"):
        pytest.skip("editable install: the XML is read from the source tree")
    files = {str(f).replace("\\", "/") for f in dist.files or []}
    for name in (assets.SCENE_XML, assets.ARM_XML, assets.DOOR_XML):
        assert f"door_rl/xml/{name}" in files, f"the wheel does not ship door_rl/xml/{name}"
