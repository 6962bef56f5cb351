"""The render-only scene of one episode (see `door_rl.sim.video`): `RenderScene`, a copy of the
physics model's MJCF with inert decorations placed from the door's pose and width, and its camera,
fixed for the episode (`CameraPlacement`, fitted by `fit_camera`); `RenderOptions` sets the image
quality; `DEFAULT_WIDTH` x `DEFAULT_HEIGHT` is the videos' size. What the decorations are and
where the camera stands: the package's docstring (`door_rl.sim.video`).

Layer: sim (plain MuJoCo on the CPU). May import door_rl.robot, door_rl.expert, door_rl.deploy,
door_rl.validation, mujoco, numpy and PIL; no jax of its own, nothing of the MJX tasks.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import mujoco
import numpy as np

from door_rl.robot import assets, door
from door_rl.robot.scene_model import BASE_JOINTS, SceneIds
from door_rl.sim.video.rollout import Snapshot

DEFAULT_WIDTH, DEFAULT_HEIGHT = 640, 480


# ----------------------------------------------------------------------------- the render scene
@dataclasses.dataclass(frozen=True)
class RenderOptions:
    """Image quality. Shadows (one shadow-casting light) and multisampling cost most on a
    software renderer (Mesa llvmpipe): 640x480 took ~20 ms a frame with a 1024 shadow map and no
    multisampling, ~50 ms with 4x multisampling, ~90 ms with MuJoCo's default 4096 map."""

    shadows: bool = True
    shadow_size: int = 1024
    multisample: int = 0
    font_px: int | None = None  # caption font size; default height / 28


_WALL_RGBA = (0.9, 0.9, 0.88, 1.0)  # xml/door.xml's walls: the continued wall matches them
_ROOM_RGBA = (0.80, 0.83, 0.86, 1.0)
_FAR_RGBA = (0.70, 0.78, 0.86, 1.0)
_WALL_X = (-0.12, 0.0)  # the door's walls span this in the door frame (door.xml: pos -0.06, half 0.06)
_WALL_TOP_M = 2.6
# Door-frame extents of the door's own walls (xml/door.xml, the nominal left-hinged door; the
# latch side moves with the width, as door.DoorLayout shifts wall_latch_side).
_HINGE_WALL_END_Y = -1.285
_LATCH_WALL_END_Y = 2.135
_HEADER_TOP_Z = 2.1
_POST_OUTER_Y = (-0.085, 0.935)
# The room in the door's frame: the hinge-side wall, the latch-side wall's distance past the door's
# wall, the back wall. The fitted camera stands inside for any robot that stays near its door; a
# wall it stands behind is made transparent (`RenderScene._camera`).
_ROOM_HINGE_Y = -5.0
_ROOM_LATCH_MARGIN = 3.5
_ROOM_DEPTH = 7.0


@dataclasses.dataclass(frozen=True)
class CameraPlacement:
    """How the fixed camera looks at the scene, in the door's frame (x: the door's outward normal,
    toward the robot; u: along the closed panel from the hinge toward the latch edge, mirrored
    with the door, so one placement suits left- and right-hinged doors; z up).

    The camera looks down at `elevation_deg` from a heading `hinge_side_deg` off the door's
    normal toward the hinge side; its look-at point and distance are then fitted so that
    everything to be seen stays in the picture (`margin` of it free at the edges): the door frame,
    the panel in every frame (so its whole swing), and the robot in every frame. Why the hinge
    side: the panel opens toward the robot, and the robot keeps to the panel's front face as it
    swings, ending in front of the hinge-side wall; seen from the hinge side the panel's front
    face, the handle and the arm stay in view through the whole swing and the panel never comes
    between the camera and the robot (from the latch side it would, and is seen edge-on).
    """

    hinge_side_deg: float = 30.0
    elevation_deg: float = -38.0
    fovy_deg: float = 45.0
    margin: float = 0.06
    min_distance_m: float = 1.5


def _yaw_of(quat) -> float:
    w, x, y, z = (float(v) for v in quat)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def fit_camera(points: np.ndarray, forward: np.ndarray, fovy_deg: float, aspect: float, margin: float = 0.06,
               min_distance_m: float = 0.5) -> tuple[np.ndarray, float]:
    """(look-at point, distance) of a camera looking along `forward` whose picture (vertical field
    of view `fovy_deg`, width / height `aspect`) holds all `points` [n, 3] inside `margin` of its edges."""
    f = np.asarray(forward, np.float64) / np.linalg.norm(forward)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    up = np.cross(r, f)
    ty = math.tan(math.radians(fovy_deg) / 2.0) * (1.0 - margin)
    tx = ty * aspect
    pts = np.asarray(points, np.float64)
    c = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    for _ in range(6):
        rel = pts - c
        a, b, e = rel @ r, rel @ up, rel @ f
        d = max(float(np.max(np.abs(a) / tx - e)), float(np.max(np.abs(b) / ty - e)), min_distance_m)
        x, y = a / (d + e), b / (d + e)
        c = c + d * (r * 0.5 * (x.max() + x.min()) + up * 0.5 * (y.max() + y.min()))
    rel = pts - c
    a, b, e = rel @ r, rel @ up, rel @ f
    d = max(float(np.max(np.abs(a) / tx - e)), float(np.max(np.abs(b) / ty - e)), min_distance_m)
    return c, d


class RenderScene:
    """The render-only model for one door and door pose, its data, and the camera fixed for the
    snapshots `snaps` (an episode of one door).

    Built from the same MJCF as `assets.build_model(mobile_base)` (base joints removed unless
    mobile), plus decorations placed from the door's pose and width (see the module's docstring).
    `set_state(snapshot)` puts a snapshot's qpos, door and mocap pose into the data.
    """

    def __init__(self, snaps: Sequence[Snapshot], mobile_base: bool, width: int = DEFAULT_WIDTH,
                 height: int = DEFAULT_HEIGHT, options: RenderOptions = RenderOptions(),
                 camera: CameraPlacement = CameraPlacement()):
        snaps = [snaps] if isinstance(snaps, Snapshot) else list(snaps)
        first = snaps[0]
        self.mobile_base, self.width, self.height, self.options = bool(mobile_base), width, height, options
        self.door_params = first.door_params
        self.door_pos = np.asarray(first.mocap_pos, np.float64).copy()
        self.door_quat = np.asarray(first.mocap_quat, np.float64).copy()
        self.model = self._spec().compile()
        self.ids = SceneIds.from_model(self.model)
        self.layout = door.DoorLayout.from_model(self.model)
        door.apply_door_params(self.model, self.layout, self.door_params)
        self._applied = self.door_params
        self.data = mujoco.MjData(self.model)
        if len(first.qpos) != self.model.nq:
            raise ValueError(f"snapshot qpos has {len(first.qpos)} entries; the model with the base "
                             f"{'mobile' if mobile_base else 'welded'} has {self.model.nq}")
        self.camera = self._camera(camera, snaps)
        self.set_state(first)

    # -- the model copy
    def _spec(self) -> mujoco.MjSpec:
        spec = mujoco.MjSpec.from_file(str(assets.xml_path(assets.SCENE_XML)))
        if not self.mobile_base:  # as assets.build_model(False)
            for name in BASE_JOINTS:
                spec.delete(spec.joint(name))
                spec.delete(spec.actuator(name))
        g = spec.visual.global_
        g.offwidth, g.offheight = max(g.offwidth, self.width), max(g.offheight, self.height)
        spec.visual.quality.shadowsize = int(self.options.shadow_size)
        spec.visual.quality.offsamples = int(self.options.multisample)
        spec.visual.headlight.ambient = [0.32, 0.32, 0.32]
        spec.visual.headlight.diffuse = [0.38, 0.38, 0.38]
        spec.visual.headlight.specular = [0.05, 0.05, 0.05]
        spec.add_texture(name="video_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.62, 0.74, 0.9], rgb2=[0.15, 0.18, 0.25],
                         width=256, height=256)
        spec.add_texture(name="video_floor", type=mujoco.mjtTexture.mjTEXTURE_2D,
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, rgb1=[0.6, 0.58, 0.54], rgb2=[0.53, 0.51, 0.47],
                         mark=mujoco.mjtMark.mjMARK_EDGE, markrgb=[0.46, 0.44, 0.41], width=256, height=256)
        floor_mat = spec.add_material(name="video_floor", texrepeat=[24, 24], reflectance=0.05)
        floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "video_floor"
        floor = spec.geom("floor")  # contype = conaffinity = 0 already: a picture only
        floor.material, floor.rgba = "video_floor", [1.0, 1.0, 1.0, 1.0]
        floor.size = [12.0, 12.0, 0.1]  # 24 m square, the texture (2 x 2 squares) 24 times: 0.5 m squares

        # Decorations in the door's frame, mirrored (y -> -y) with the door.
        s = -1.0 if self.door_params.hinge_side == "right" else 1.0
        dw = self.door_params.door_width_m - door.NOMINAL_WIDTH_M
        yaw = _yaw_of(self.door_quat)
        c, sn = math.cos(yaw), math.sin(yaw)
        quat = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        to_world = lambda x, y: (self.door_pos[0] + c * x - sn * s * y, self.door_pos[1] + sn * x + c * s * y)

        def box(name, x, y, z, rgba):
            """A box spanning [x0, x1] x [y0, y1] x [z0, z1] of the (left-hinged) door frame."""
            wx, wy = to_world(0.5 * (x[0] + x[1]), 0.5 * (y[0] + y[1]))
            half = [0.5 * abs(x[1] - x[0]), 0.5 * abs(y[1] - y[0]), 0.5 * abs(z[1] - z[0])]
            spec.worldbody.add_geom(name=f"video_{name}", type=mujoco.mjtGeom.mjGEOM_BOX, size=half,
                                    pos=[wx, wy, self.door_pos[2] + 0.5 * (z[0] + z[1])], quat=quat, rgba=list(rgba),
                                    contype=0, conaffinity=0)

        latch_end = _LATCH_WALL_END_Y + dw
        hinge_room, latch_room, depth, far = _ROOM_HINGE_Y, latch_end + _ROOM_LATCH_MARGIN, _ROOM_DEPTH, -2.6
        top = _WALL_TOP_M
        box("lintel", _WALL_X, (_POST_OUTER_Y[0], _POST_OUTER_Y[1] + dw), (_HEADER_TOP_Z, top), _WALL_RGBA)
        box("wall_hinge_ext", _WALL_X, (hinge_room, _HINGE_WALL_END_Y), (0.0, top), _WALL_RGBA)
        box("wall_latch_ext", _WALL_X, (latch_end, latch_room), (0.0, top), _WALL_RGBA)
        box("room_hinge_side", (0.0, depth), (hinge_room - 0.12, hinge_room), (0.0, top), _ROOM_RGBA)
        box("room_latch_side", (0.0, depth), (latch_room, latch_room + 0.12), (0.0, top), _ROOM_RGBA)
        box("room_back", (depth, depth + 0.12), (hinge_room - 0.12, latch_room + 0.12), (0.0, top), _ROOM_RGBA)
        box("far_back", (far - 0.12, far), (-2.0, 3.0 + dw), (0.0, top), _FAR_RGBA)
        box("far_hinge_side", (far, _WALL_X[0]), (-2.12, -2.0), (0.0, top), _FAR_RGBA)
        box("far_latch_side", (far, _WALL_X[0]), (3.0 + dw, 3.12 + dw), (0.0, top), _FAR_RGBA)

        def light(name, x, y, z, tx, ty, tz, diffuse):
            px, py = to_world(x, y)
            qx, qy = to_world(tx, ty)
            d = np.array([qx - px, qy - py, tz - z])
            spec.worldbody.add_light(name=f"video_{name}", pos=[px, py, z], dir=list(d / np.linalg.norm(d)),
                                     type=mujoco.mjtLightType.mjLIGHT_SPOT, cutoff=70.0, exponent=2.0,
                                     diffuse=list(diffuse), specular=[0.1, 0.1, 0.1], castshadow=False)

        light("key", 2.6, -0.6, 2.5, 0.4, 0.4, 0.8, (0.45, 0.45, 0.42))
        light("fill", 1.6, 2.6 + dw, 2.3, 0.5, 0.4, 0.8, (0.2, 0.21, 0.24))
        light("far", far + 0.6, 0.4, 2.4, -0.2, 0.4, 0.3, (0.3, 0.32, 0.36))
        if not self.options.shadows:
            for lt in spec.lights:
                lt.castshadow = False
        return spec

    # -- the fixed camera
    def _door_axes(self):
        """World door-frame origin, outward normal and hinge-to-latch direction (mirrored with the door)."""
        yaw = _yaw_of(self.door_quat)
        ex = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        ey = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        s = -1.0 if self.door_params.hinge_side == "right" else 1.0
        return self.door_pos.copy(), ex, s * ey

    def _framed_points(self, snaps: Sequence[Snapshot]) -> np.ndarray:
        """World points the camera keeps in view: the door frame, the panel's corners and the robot's
        geoms (their bounding spheres) in every snapshot (at most 60 of them)."""
        m, d, ids = self.model, self.data, self.ids
        origin, ex, u = self._door_axes()
        W = self.door_params.door_width_m
        pts = [origin + b * u + np.array([0.0, 0.0, h]) for b in (-0.1, W + 0.1) for h in (0.0, _HEADER_TOP_Z + 0.1)]
        panel = ids.panel_geom
        corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], np.float64)
        robot_root = int(m.body_rootid[m.body("link1").id])
        robot_geoms = np.nonzero(m.body_rootid[m.geom_bodyid] == robot_root)[0]
        sphere = np.concatenate([np.eye(3), -np.eye(3)])  # 6 points on each geom's bounding sphere
        step = max(1, len(snaps) // 60)
        for snap in list(snaps[::step]) + [snaps[-1]]:
            self.set_state(snap)
            rot = d.geom_xmat[panel].reshape(3, 3)
            pts.extend(d.geom_xpos[panel] + (corners * m.geom_size[panel]) @ rot.T)
            for g in robot_geoms:
                pts.extend(d.geom_xpos[g] + m.geom_rbound[g] * sphere)
        return np.array(pts)

    def _camera(self, place: CameraPlacement, snaps: Sequence[Snapshot]) -> mujoco.MjvCamera:
        _, ex, u = self._door_axes()
        h = math.radians(place.hinge_side_deg)
        # Looking at the door: against its normal, turned so the camera stands on the hinge side.
        back = math.cos(h) * ex - math.sin(h) * u  # from the scene toward the camera, horizontally
        el = math.radians(place.elevation_deg)
        forward = -math.cos(el) * back + math.sin(el) * np.array([0.0, 0.0, 1.0])
        self.model.vis.global_.fovy = place.fovy_deg
        target, dist = fit_camera(self._framed_points(snaps), forward, place.fovy_deg, self.width / self.height,
                                  place.margin, place.min_distance_m)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = target
        cam.distance = dist
        cam.azimuth = math.degrees(math.atan2(forward[1], forward[0]))
        cam.elevation = place.elevation_deg
        self.eye = target - dist * forward
        origin, ex, u = self._door_axes()
        eye_x, eye_u = float((self.eye - origin) @ ex), float((self.eye - origin) @ u)
        latch_room = _LATCH_WALL_END_Y + self.door_params.door_width_m - door.NOMINAL_WIDTH_M + _ROOM_LATCH_MARGIN
        for name, behind in (("room_back", eye_x > _ROOM_DEPTH), ("room_hinge_side", eye_u < _ROOM_HINGE_Y),
                             ("room_latch_side", eye_u > latch_room)):
            if behind:  # the camera stands outside the room: that wall would hide everything
                self.model.geom_rgba[self.model.geom(f"video_{name}").id, 3] = 0.0
        return cam

    # -- state
    def matches(self, snap: Snapshot, mobile_base: bool) -> bool:
        """Whether `snap` is of this scene's door and door pose (else a new scene is built)."""
        return (bool(mobile_base) == self.mobile_base and snap.door_params == self.door_params
                and np.allclose(snap.mocap_pos, self.door_pos, atol=1e-6)
                and np.allclose(snap.mocap_quat, self.door_quat, atol=1e-6))

    def set_state(self, snap: Snapshot) -> None:
        m, d = self.model, self.data
        if snap.door_params != self._applied:
            door.apply_door_params(m, self.layout, snap.door_params)
            self._applied = snap.door_params
        d.qpos[:] = snap.qpos
        d.qvel[:] = 0.0
        d.mocap_pos[self.ids.door_mocap] = snap.mocap_pos
        d.mocap_quat[self.ids.door_mocap] = snap.mocap_quat
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)

    @property
    def door_angle_rad(self) -> float:
        return float(self.data.qpos[self.ids.door_qpos])

__all__ = ["DEFAULT_HEIGHT", "DEFAULT_WIDTH", "CameraPlacement", "RenderOptions", "RenderScene", "fit_camera"]
