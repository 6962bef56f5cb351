"""A door-front scene for rendering handle images: wall, door panel, three handle types,
distractor objects, two lights and a camera on a mocap body (its pose is per world).

Everything randomized per image is a model field (colours, handle and distractor placement,
light position and brightness) or the camera's mocap pose, so one compiled renderer draws a
batch of different scenes. The handle types not shown in an image are parked behind the wall.

Frame: the door's front face is the plane y = 0 (facing -y), x to the right as seen by the
camera, z up; the camera looks along +y.

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import dataclasses

import numpy as np

# mujoco is imported inside the functions that build the model, so that the constants here (and
# the dataset's config) can be read without loading MuJoCo (the command line needs that).

HANDLE_TYPES = ("lever", "knob", "pull_bar")
PANEL_HALF_THICKNESS_M = 0.02
NUM_DISTRACTORS = 3


@dataclasses.dataclass(frozen=True)
class HandleShape:
    """A handle type's geometry: its geoms' names, the box extent [m] and the axis it lies along."""

    name: str
    geoms: tuple[str, ...]
    extent_m: float  # the handle's visible length along `along`
    along: str  # "x" (image width) or "y" (image height)
    standoff_m: float  # how far the handle's front stands out of the door face


LEVER_HALF_LENGTH_M, LEVER_RADIUS_M = 0.065, 0.011
LEVER_ROSE_RADIUS_M = 0.03
KNOB_RADIUS_M, KNOB_ROSE_RADIUS_M = 0.03, 0.032
BAR_HALF_LENGTH_M, BAR_RADIUS_M = 0.125, 0.012
# Extents are of everything a box around the handle holds, seen from the front: the lever from
# the far edge of its rose to the tip of its bar, the knob's rose (wider than the ball), the
# bar's grip from end to end.
SHAPES = {
    "lever": HandleShape("lever", ("lever_rose", "lever_neck", "lever_bar"),
                         LEVER_ROSE_RADIUS_M + 2 * LEVER_HALF_LENGTH_M + LEVER_RADIUS_M, "x", 0.05 + 2 * LEVER_RADIUS_M),
    "knob": HandleShape("knob", ("knob_rose", "knob_neck", "knob_ball"), 2 * KNOB_ROSE_RADIUS_M, "x",
                        0.045 + 2 * KNOB_RADIUS_M),
    "pull_bar": HandleShape("pull_bar", ("bar_post_top", "bar_post_bottom", "bar_grip"),
                            2 * BAR_HALF_LENGTH_M, "y", 0.05 + 2 * BAR_RADIUS_M),
}


def build_spec():
    """The scene. Handles, distractors, the key light and the camera sit on mocap bodies: their
    poses are per-world data (MuJoCo Warp precomputes the poses of geoms fixed to the world, so
    moving those through model fields would not show)."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = "handle_scene"
    wb = spec.worldbody
    box, cyl, cap, sph = (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE,
                          mujoco.mjtGeom.mjGEOM_SPHERE)
    t = PANEL_HALF_THICKNESS_M
    wb.add_geom(name="wall", type=box, size=[3.0, 0.05, 2.0], pos=[0, 0.3, 1.0], rgba=[0.8, 0.8, 0.75, 1])
    wb.add_geom(name="floor", type=box, size=[3.0, 3.0, 0.01], pos=[0, 0, -0.01], rgba=[0.5, 0.5, 0.5, 1])
    wb.add_geom(name="door_panel", type=box, size=[0.45, t, 1.0], pos=[0, t, 1.0], rgba=[0.6, 0.45, 0.3, 1])
    metal = [0.7, 0.7, 0.72, 1]
    # Each handle's body origin is the point of the door face it is mounted at; local -y is out
    # of the door. The grip (the last geom) is what positioning aims at.
    lever = wb.add_body(name="lever", mocap=True, pos=[0, 0, 1.0])
    lever.add_geom(name="lever_rose", type=cyl, size=[LEVER_ROSE_RADIUS_M, 0.005, 0], pos=[0, -0.005, 0], euler=[90, 0, 0], rgba=metal)
    lever.add_geom(name="lever_neck", type=cyl, size=[0.012, 0.025, 0], pos=[0, -0.025, 0], euler=[90, 0, 0], rgba=metal)
    lever.add_geom(name="lever_bar", type=cap, size=[LEVER_RADIUS_M, LEVER_HALF_LENGTH_M, 0],
                   pos=[LEVER_HALF_LENGTH_M, -0.05 - LEVER_RADIUS_M, 0], euler=[0, 90, 0], rgba=metal)
    knob = wb.add_body(name="knob", mocap=True, pos=[0, 0, 1.0])
    knob.add_geom(name="knob_rose", type=cyl, size=[KNOB_ROSE_RADIUS_M, 0.005, 0], pos=[0, -0.005, 0], euler=[90, 0, 0], rgba=metal)
    knob.add_geom(name="knob_neck", type=cyl, size=[0.01, 0.0225, 0], pos=[0, -0.0225, 0], euler=[90, 0, 0], rgba=metal)
    knob.add_geom(name="knob_ball", type=sph, size=[KNOB_RADIUS_M, 0, 0], pos=[0, -0.045 - KNOB_RADIUS_M, 0], rgba=metal)
    bar = wb.add_body(name="pull_bar", mocap=True, pos=[0, 0, 1.0])
    for name, dz in (("bar_post_top", 0.1), ("bar_post_bottom", -0.1)):
        bar.add_geom(name=name, type=cyl, size=[0.009, 0.025, 0], pos=[0, -0.025, dz], euler=[90, 0, 0], rgba=metal)
    bar.add_geom(name="bar_grip", type=cap, size=[BAR_RADIUS_M, BAR_HALF_LENGTH_M - BAR_RADIUS_M, 0],
                 pos=[0, -0.05 - BAR_RADIUS_M, 0], rgba=metal)
    for i in range(NUM_DISTRACTORS):
        b = wb.add_body(name=f"distractor_{i}", mocap=True, pos=[0.3, 0, 0.5 + 0.2 * i])
        b.add_geom(name=f"distractor_{i}", type=box, size=[0.03, 0.01, 0.03], pos=[0, -0.01, 0], rgba=[0.2, 0.3, 0.8, 1])
    key = wb.add_body(name="key_light_body", mocap=True, pos=[0.5, -1.5, 2.0])
    key.add_light(name="key_light", pos=[0, 0, 0], dir=[-0.2, 0.6, -0.6], diffuse=[0.8, 0.8, 0.8])
    wb.add_light(name="fill_light", pos=[-1.0, -1.0, 1.5], dir=[0.5, 0.5, -0.3], diffuse=[0.3, 0.3, 0.3])
    cam_body = wb.add_body(name="camera_body", mocap=True, pos=[0, -0.5, 1.0])
    cam_body.add_camera(name="camera", pos=[0, 0, 0], xyaxes=[1, 0, 0, 0, 0, 1], fovy=60.0)
    return spec


@dataclasses.dataclass(frozen=True)
class SceneIds:
    """Geom, light and mocap indices of the handle scene, looked up once by name."""

    wall: int
    door_panel: int
    handle_geoms: dict  # type -> np.array of geom ids
    handle_mocap: dict  # type -> mocap index of its body
    distractors: np.ndarray  # geom ids
    distractor_mocap: np.ndarray
    lights: np.ndarray  # key, fill
    key_light_mocap: int
    camera: int
    camera_mocap: int

    @classmethod
    def of(cls, m) -> "SceneIds":
        mocap = lambda body: int(m.body_mocapid[m.body(body).id])
        return cls(
            wall=m.geom("wall").id,
            door_panel=m.geom("door_panel").id,
            handle_geoms={t: np.array([m.geom(g).id for g in SHAPES[t].geoms]) for t in HANDLE_TYPES},
            handle_mocap={t: mocap(t) for t in HANDLE_TYPES},
            distractors=np.array([m.geom(f"distractor_{i}").id for i in range(NUM_DISTRACTORS)]),
            distractor_mocap=np.array([mocap(f"distractor_{i}") for i in range(NUM_DISTRACTORS)]),
            lights=np.array([m.light("key_light").id, m.light("fill_light").id]),
            key_light_mocap=mocap("key_light_body"),
            camera=m.camera("camera").id,
            camera_mocap=int(m.body_mocapid[m.body("camera_body").id]),
        )


def build_model():
    return build_spec().compile()
