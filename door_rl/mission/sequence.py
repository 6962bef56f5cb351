"""The door opening with perception in the loop, phase by phase: align, look, locate, open.

A robot stands before a closed door, turned against it. `run_mission` then
0. (with `approach_first`) **approaches** it from afar (1.5-3 m in the trials): the base
   camera's depth gives the door plane and the handle's pixels standing out of it, hence the
   working area in front of the handle, which the base drives to on its odometry (`approach`);
1. **aligns** the platform: the base camera's depth image gives the door's plane
   (`perception.door_plane`); the base turns until the camera looks along the door's normal
   within `MissionConfig.align_tolerance_rad`;
2. **looks**: the arm brings the wrist camera in front of the door, `look_standoff_m` from its
   plane at `look_height_m` (the middle of the handle heights the robot expects), the camera's
   axis along the normal, straight ahead and then, until a handle is seen, `search_shift_m` to
   the left and to the right; then once more, nearer (`second_look_standoff_m`) and centred on
   what it saw, to measure it; the base and the arm hold still while each image is taken;
3. **locates** the handle: the kept detector finds its box in the wrist camera's image, and the
   wrist camera's depth inside the box gives the handle's points standing out of the door plane;
   the lever's axis and its 3/4 point (the grasp point the policies were trained to reach) come
   from those points, the camera's pose from the measured joint angles (forward kinematics).
   No box with handle-like points behind it is "handle_not_found" (the detector's box on the
   door's bare face, or on the gripper's own parts at the image's edge, is not a handle); a
   handle at a height, standoff or length no door here has is "implausible_detection". In both
   cases the arm goes back to its parked pose and nothing is grasped. From here on nothing reads
   the handle's true pose;
4. **opens** the door, the arm parked first, in one of two ways (`OPENERS`): the exported
   DoorOpen policy through the robot runner (`deploy.Runner`, the code path a real robot takes)
   on a driver whose target is the estimate (`EstimatedTargetDriver`: the grasp point kept in
   the door frame and moved with the handle and door angles the robot senses, about the hinge
   and handle axes of the door model); or the paper's §2.4 trajectory planned on the estimate
   (`scripted_open`).

What the robot is still told rather than seeing (`docs/mission.md`): its pose in the door frame
(localisation, as the runner's contract has it; the approach uses only its differences, as
odometry), the hinge side, and the handle and door angles.

The robot is anything with the runner's driver methods plus `clock`, `sleep` and `render(width,
height, camera=..., depth=...)` for its two cameras, and its MJCF as `model` unless a
`RobotGeometry` is passed (`sim.standin.StandInDriver` has all of it). `standin_trials` and
`demo` run the sequence on the stand-in robot and score it by the stand-in's ground truth.

Layer: mission (the top: may import every layer but the command line).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from pathlib import Path

import numpy as np

from door_rl.deploy.robot import RobotCommand, RobotState
from door_rl.deploy.runner import Runner, jsonable  # jsonable: NaN / Inf as null, numpy as lists
from door_rl.mission.failures import FAILURES, LATCH_CLEARED_RAD, MissionFacts, failure_kind
from door_rl.perception import handle_depth
from door_rl.perception.camera import CameraIntrinsics
from door_rl.perception.door_plane import DoorPlane, NoDoorPlane, PlaneFitConfig, fit_door_plane
from door_rl.robot.scene_model import planar_from_world, planar_to_world
from door_rl.validation import check_range

OUTCOMES = ("opened", "open_failed", "handle_not_found", "implausible_detection", "not_aligned",
            "no_door_in_view", "look_pose_unreachable", "handle_not_seen", "not_reached")
BASE_CAMERA, WRIST_CAMERA = "base_camera", "wrist_camera"
OPENERS = ("policy", "scripted")
# The handle catalogue the robot knows (xml/door.xml's lever): radius and where on its length
# the grasp point sits (3/4 from the pivot, the paper's grasp).
LEVER_RADIUS_M = 0.011
LEVER_LENGTH_M = 0.13
LEVER_STANDOFF_M = 0.06  # its axis in front of the door's face
GRASP_FRACTION = 0.75
# The handle pivot from the grasp point in the door frame at rest, left-hinged door (the handle
# body's origin is on the door-normal axis M; the grasp site is (0.06, -0.0975, 0) from it).
PIVOT_FROM_GRASP_DOOR_M = np.array([-0.06, 0.0975, 0.0])


@dataclasses.dataclass(frozen=True)
class MissionConfig:
    """Tolerances, poses and timings of the sequence.

    Attributes:
      align_tolerance_rad: the base camera's yaw against the door's normal that ends alignment.
      align_timeout_s: alignment gives up ("not_aligned") after this long.
      align_gain_per_s, max_yaw_rate_rad_s: the base's yaw rate is gain x the yaw error, capped.
      depth_width, depth_height: the base camera's depth image for the plane fit [px].
      look_standoff_m: the wrist camera's distance from the door plane when it looks [m].
      look_height_m: the wrist camera's height above the floor when it looks [m].
      second_look_standoff_m: the measuring look's standoff, centred on the handle the search found [m].
      look_lift_px: the measuring look puts the lever's middle this far above the centre of the
        camera's own (unturned) image, whose bottom two fifths the gripper's palm fills in
        ray-traced views (`lever_view_aim`) [px at image_height].
      search_shift_m: the search looks straight ahead, then this far to the left and to the right [m].
      look_move_s, relook_move_s, park_move_s: joint-space moves to the first look pose, from it
        to the second, and back to the parked pose [s].
      settle_s: still time before the images are taken [s].
      image_width, image_height: the wrist camera's image for the detector [px].
      score_threshold: the detector's score a box needs.
      handle_height_m: (lo, hi) heights above the floor a handle may have; outside: rejected.
      handle_standoff_m: (lo, hi) distances of the lever's axis in front of the door plane.
      lever_length_m: (lo, hi) lengths the lever's points may span.
      handle_step_m: a depth pixel nearer than the door plane by this is a handle point.
      min_handle_points: a box with fewer handle points behind it is not a handle.
      approach_standoff_m: where the approach ends: frame 0's origin (the arm's waist) this far
        in front of the door plane, straight in front of the handle's grasp point, facing the door
        (the middle of the placements the DoorOpen policies were trained from) [m].
      approach_tolerance_m, approach_heading_tolerance_rad: the approach ends within these of
        that pose (by the robot's odometry) [m], [rad].
      approach_speed_m_s, approach_gain_per_s: the base's speed is gain x the remaining distance,
        capped [m/s], [1/s] (its turn rate as the alignment's: align_gain_per_s, max_yaw_rate_rad_s).
      approach_timeout_s: the approach gives up ("not_reached") after this long [s].
      approach_depth_width, approach_depth_height: the base camera's depth image during the
        approach [px] (the handle is a few pixels at 3 m; more than the alignment needs).
      approach_relook_s, approach_relook_min_m: the handle and the plane are measured again this
        often while frame 0 is farther than `approach_relook_min_m` from the plane (nearer, the
        base camera no longer sees a handle above about 1 m) [s], [m].
      approach_min_points: depth pixels a handle needs in the base camera's far view.
      approach_max_distance_m: backing away to bring the handle into view stops here ("handle_not_seen") [m].
      door_open_rad: the door angle (sensed) that ends the opening.
      open_timeout_steps: the opening's control periods (None: the policy's episode length).
    """

    align_tolerance_rad: float = math.radians(0.5)
    align_timeout_s: float = 8.0
    align_gain_per_s: float = 2.0
    max_yaw_rate_rad_s: float = 0.5
    depth_width: int = 160
    depth_height: int = 120
    look_standoff_m: float = 0.40
    look_height_m: float = 1.0
    second_look_standoff_m: float = 0.30
    look_lift_px: float = 48.0
    search_shift_m: float = 0.25
    look_move_s: float = 2.0
    relook_move_s: float = 1.0
    park_move_s: float = 1.5
    settle_s: float = 0.4
    image_width: int = 320
    image_height: int = 240
    score_threshold: float = 0.5
    handle_height_m: tuple = (0.7, 1.3)
    handle_standoff_m: tuple = (0.02, 0.12)
    lever_length_m: tuple = (0.06, 0.25)
    handle_step_m: float = 0.02
    min_handle_points: int = 20
    approach_standoff_m: float = 0.6
    approach_tolerance_m: float = 0.01
    approach_heading_tolerance_rad: float = math.radians(3.0)
    approach_speed_m_s: float = 0.3
    approach_gain_per_s: float = 1.0
    approach_timeout_s: float = 40.0
    approach_depth_width: int = 320
    approach_depth_height: int = 240
    approach_relook_s: float = 0.5
    approach_relook_min_m: float = 1.4
    approach_min_points: int = 4
    approach_max_distance_m: float = 3.8
    door_open_rad: float = math.radians(60.0)
    open_timeout_steps: int | None = None

    def __post_init__(self):
        for name, lo, hi in (("align_tolerance_rad", 1e-4, 0.5), ("align_timeout_s", 0.1, 120.0),
                             ("align_gain_per_s", 0.01, 20.0), ("max_yaw_rate_rad_s", 0.01, 3.0),
                             ("look_standoff_m", 0.15, 1.0), ("look_height_m", 0.3, 1.6),
                             ("second_look_standoff_m", 0.15, 1.0), ("search_shift_m", 0.0, 0.6),
                             ("look_lift_px", -120.0, 120.0),
                             ("relook_move_s", 0.1, 20.0),
                             ("look_move_s", 0.1, 20.0), ("park_move_s", 0.1, 20.0), ("settle_s", 0.0, 10.0),
                             ("score_threshold", 0.0, 1.0), ("handle_step_m", 0.002, 0.2),
                             ("door_open_rad", 0.05, math.radians(95.0)),
                             ("approach_standoff_m", 0.3, 1.0), ("approach_tolerance_m", 0.005, 0.3),
                             ("approach_heading_tolerance_rad", 1e-3, 0.5), ("approach_speed_m_s", 0.01, 0.5),
                             ("approach_gain_per_s", 0.05, 10.0), ("approach_timeout_s", 1.0, 600.0),
                             ("approach_relook_s", 0.02, 10.0), ("approach_relook_min_m", 0.5, 4.0),
                             ("approach_max_distance_m", 1.0, 6.0)):
            check_range(f"MissionConfig.{name}", getattr(self, name), lo, hi)
        for name in ("depth_width", "depth_height", "image_width", "image_height", "min_handle_points",
                     "approach_depth_width", "approach_depth_height", "approach_min_points"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 4096):
                raise ValueError(f"MissionConfig.{name} must be an integer in [1, 4096], got {v!r}")
        for name in ("handle_height_m", "handle_standoff_m", "lever_length_m"):
            v = getattr(self, name)
            if not (isinstance(v, tuple) and len(v) == 2 and 0.0 <= v[0] < v[1] <= 3.0):
                raise ValueError(f"MissionConfig.{name} must be a pair (lo, hi) with 0 <= lo < hi <= 3 m, got {v!r}")
        if self.open_timeout_steps is not None and not (isinstance(self.open_timeout_steps, int)
                                                        and 1 <= self.open_timeout_steps <= 100_000):
            raise ValueError(f"MissionConfig.open_timeout_steps must be None or an integer in [1, 100000], "
                             f"got {self.open_timeout_steps!r}")


@dataclasses.dataclass(frozen=True)
class RobotGeometry:
    """What the robot knows of itself (its calibration), read once from the MJCF: the base
    camera's pose in frame 0, frame 0's height above the floor, the wrist camera's intrinsics."""

    base_camera_pos: np.ndarray  # [3] in frame 0
    base_camera_mat: np.ndarray  # [3, 3], columns the camera's axes in frame 0
    frame0_height_m: float
    frame0_in_base_xy: np.ndarray  # [2] frame 0's origin in the mobile base's frame (frame 0 turns with it)
    mj_model: object  # for the wrist camera's mount (perception.robot_cameras)

    @classmethod
    def from_model(cls, mj_model) -> "RobotGeometry":
        import mujoco

        d = mujoco.MjData(mj_model)
        mujoco.mj_forward(mj_model, d)
        site = mj_model.site("arm_frame0").id
        cam = mj_model.camera(BASE_CAMERA).id
        f0_pos, f0_rot = d.site_xpos[site].copy(), d.site_xmat[site].reshape(3, 3).copy()
        base = int(mj_model.body_rootid[mj_model.body("link1").id])
        if not np.allclose(f0_rot[:2, :2], d.xmat[base].reshape(3, 3)[:2, :2]):
            raise ValueError("frame 0 must be turned as the base is (xml/arm.xml's arm_frame0 site)")
        return cls(base_camera_pos=f0_rot.T @ (d.cam_xpos[cam] - f0_pos),
                   base_camera_mat=f0_rot.T @ d.cam_xmat[cam].reshape(3, 3),
                   frame0_height_m=float(f0_pos[2]), frame0_in_base_xy=(f0_pos - d.xpos[base])[:2].copy(),
                   mj_model=mj_model)


@dataclasses.dataclass
class HandleEstimate:
    """The located handle, in frame 0 at the moment the images were taken."""

    grasp_point_m: np.ndarray  # [3] the lever's 3/4 point on its axis
    lever_length_m: float
    standoff_m: float  # the lever's axis in front of the door plane
    height_m: float  # above the floor
    box_px: np.ndarray  # the detector's box in the wrist image (u0, v0, u1, v1)
    score: float
    points: int  # handle points in the box


@dataclasses.dataclass
class MissionResult:
    """How the sequence went. `phases` holds each phase's numbers in the order run."""

    outcome: str
    phases: dict
    estimate: HandleEstimate | None = None
    episode: object = None  # deploy.runner.EpisodeResult of the opening

    @property
    def opened(self) -> bool:
        return self.outcome == "opened"


def _smooth(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


def plane_in_frame0(plane: DoorPlane, geom: RobotGeometry) -> tuple[np.ndarray, float]:
    """(n, c) of the base camera's plane n·p = c in frame 0, n the unit normal pointing at the robot."""
    return plane.in_frame(geom.base_camera_pos, geom.base_camera_mat)


def _move_arm(robot, q_from, q_to, seconds: float, period_s: float, opening: float = 1.0) -> None:
    """A smooth joint-space move with the base still (one command per control period)."""
    steps = max(1, int(round(seconds / period_s)))
    q_from, q_to = np.asarray(q_from, float), np.asarray(q_to, float)
    for k in range(1, steps + 1):
        q = q_from + _smooth(k / steps) * (q_to - q_from)
        robot.send(RobotCommand(joint_target_rad=q, gripper_opening=opening, base_velocity=np.zeros(3)))


def _hold(robot, q, seconds: float, period_s: float) -> None:
    for _ in range(int(round(seconds / period_s))):
        robot.send(RobotCommand(joint_target_rad=np.asarray(q, float), gripper_opening=1.0, base_velocity=np.zeros(3)))


def align(robot, geom: RobotGeometry, config: MissionConfig, period_s: float, q_hold) -> dict:
    """Turns the base until the base camera looks along the door's normal. Returns the phase's
    record: ok, reason, final yaw error, the door plane (n, c) in frame 0, time taken."""
    intr = CameraIntrinsics.from_model(geom.mj_model, BASE_CAMERA, config.depth_width, config.depth_height)
    fit = PlaneFitConfig()
    t0, yaw, plane = robot.clock(), math.nan, None
    errors = []
    while True:
        depth = robot.render(config.depth_width, config.depth_height, camera=BASE_CAMERA, depth=True)
        try:
            plane = fit_door_plane(intr, depth, fit)
        except NoDoorPlane as err:
            return {"ok": False, "reason": "no_door_in_view", "detail": str(err), "time_s": robot.clock() - t0,
                    "yaw_errors_rad": errors}
        yaw = plane.yaw_error_rad
        errors.append(yaw)
        if abs(yaw) <= config.align_tolerance_rad:
            break
        if robot.clock() - t0 > config.align_timeout_s:
            return {"ok": False, "reason": "not_aligned", "yaw_error_rad": yaw, "time_s": robot.clock() - t0,
                    "yaw_errors_rad": errors}
        rate = float(np.clip(config.align_gain_per_s * yaw, -config.max_yaw_rate_rad_s, config.max_yaw_rate_rad_s))
        robot.send(RobotCommand(joint_target_rad=np.asarray(q_hold, float), gripper_opening=1.0,
                                base_velocity=np.array([0.0, 0.0, rate])))
    # Stopped: one still period, then the plane again (the base may have coasted).
    _hold(robot, q_hold, period_s, period_s)
    depth = robot.render(config.depth_width, config.depth_height, camera=BASE_CAMERA, depth=True)
    plane = fit_door_plane(intr, depth, fit)
    n, c = plane_in_frame0(plane, geom)
    return {"ok": True, "reason": None, "yaw_error_rad": plane.yaw_error_rad, "distance_m": plane.distance_m,
            "normal_frame0": n, "offset_frame0_m": c, "time_s": robot.clock() - t0, "yaw_errors_rad": errors}


def far_handle(depth_m, intr: CameraIntrinsics, geom: RobotGeometry, config: MissionConfig, n, c,
               right_hinged: bool) -> tuple[np.ndarray | None, int]:
    """The handle's grasp point in frame 0 from the base camera's depth alone, seen from afar:
    the pixels anywhere in the image that stand a handle's standoff out of the door plane at a
    height a handle may have (the floor just in front of the wall stands out of the plane too,
    but at the floor's height), and the lever's 3/4 point from them as `locate` takes it.
    (None, count) when fewer than `config.approach_min_points` such pixels are seen."""
    h, w = np.asarray(depth_m).shape
    pts = handle_depth.handle_points(intr, depth_m, (0.0, 0.0, float(w), float(h)), geom.base_camera_pos,
                                     geom.base_camera_mat, n, c, step_m=config.handle_step_m,
                                     far_m=config.handle_standoff_m[1] + 2.0 * LEVER_RADIUS_M, grow=0.0)
    height = pts[:, 2] + geom.frame0_height_m
    pts = pts[(height >= config.handle_height_m[0]) & (height <= config.handle_height_m[1])]
    if len(pts) < config.approach_min_points:
        return None, int(len(pts))
    lever = handle_depth.lever_from_points(pts, n, c, handle_depth.lever_axis(n, 1.0 if right_hinged else -1.0),
                                           LEVER_RADIUS_M)
    return lever.point_at(GRASP_FRACTION, LEVER_LENGTH_M), int(len(pts))


def wrap_angle(angle: float) -> float:
    return float((angle + math.pi) % (2.0 * math.pi) - math.pi)


def approach(robot, geom: RobotGeometry, config: MissionConfig, period_s: float, q_hold) -> dict:
    """Drives the platform from afar to the working area in front of the handle: frame 0's origin
    `approach_standoff_m` in front of the door plane, straight in front of the grasp point,
    facing the door.

    What it sees the door with: the base camera's depth image — the door plane (as `align`) and
    the handle's pixels standing out of it (`far_handle`). That gives the goal in the robot's own
    frame at the moment of the look; the robot's odometry (differences of its reported base pose,
    nothing of the door's) carries the goal while it drives, and each new look while the handle
    is still in view (farther than `approach_relook_min_m`) replaces it. The arm holds `q_hold`
    throughout. Too near to see the handle (the camera is 0.32 m above the floor and looks
    level, 60 degrees high), it backs away along the door's normal until it does."""
    intr = CameraIntrinsics.from_model(geom.mj_model, BASE_CAMERA, config.approach_depth_width,
                                       config.approach_depth_height)
    fit = PlaneFitConfig()
    t0 = robot.clock()
    goal = None  # (x, y, heading) of frame 0 at the goal, in the odometry's (the door's) frame
    looks, last_look, backing = [], -math.inf, None  # backing: the base velocity while it backs away
    grasp_height = None  # the last far look's grasp point above the floor [m]
    while True:
        now = robot.clock()
        if now - t0 > config.approach_timeout_s:
            return {"ok": False, "reason": "not_reached" if goal is not None else "handle_not_seen",
                    "time_s": now - t0, "looks": looks}
        pose = np.asarray(robot.read().base_pose_in_door, float)
        if now - last_look >= config.approach_relook_s:
            depth = robot.render(config.approach_depth_width, config.approach_depth_height, camera=BASE_CAMERA,
                                 depth=True)
            last_look = now
            try:
                plane = fit_door_plane(intr, depth, fit)
            except NoDoorPlane as err:
                if goal is None:
                    return {"ok": False, "reason": "no_door_in_view", "detail": str(err), "time_s": now - t0,
                            "looks": looks}
                plane = None
            if plane is not None:
                n, c = plane_in_frame0(plane, geom)
                distance = -c  # frame 0's origin in front of the plane
                if goal is None or distance > config.approach_relook_min_m:
                    grasp, count = far_handle(depth, intr, geom, config, n, c, robot.read().right_hinged)
                    looks.append({"time_s": now - t0, "distance_m": distance, "points": count,
                                  "yaw_error_rad": plane.yaw_error_rad})
                    if grasp is not None:
                        grasp_height = float(grasp[2]) + geom.frame0_height_m
                        on_plane = grasp - (float(grasp @ n) - c) * n
                        g = on_plane + config.approach_standoff_m * n
                        door_xy = _frame0_to_door(np.array([g[0], g[1], 0.0]), pose, geom.frame0_height_m)[:2]
                        goal = np.array([door_xy[0], door_xy[1], pose[2] + math.atan2(-n[1], -n[0])])
                        backing = None
                    elif goal is None:
                        if distance > config.approach_max_distance_m:
                            return {"ok": False, "reason": "handle_not_seen", "time_s": now - t0, "looks": looks}
                        # No handle in view yet: face the door and back away along its normal.
                        away = min(config.approach_speed_m_s, 0.2) * n[:2]
                        rate = float(np.clip(config.align_gain_per_s * plane.yaw_error_rad,
                                             -config.max_yaw_rate_rad_s, config.max_yaw_rate_rad_s))
                        backing = np.array([away[0], away[1], rate])
        if goal is None:  # backing away (or, without a plane yet, standing) until a look sees the handle
            robot.send(RobotCommand(joint_target_rad=np.asarray(q_hold, float), gripper_opening=1.0,
                                    base_velocity=backing if backing is not None else np.zeros(3)))
            continue
        err = _door_to_frame0(np.array([goal[0], goal[1], geom.frame0_height_m]), pose, geom.frame0_height_m)[:2]
        heading_err = wrap_angle(goal[2] - pose[2])
        dist = float(np.linalg.norm(err))
        if dist <= config.approach_tolerance_m and abs(heading_err) <= config.approach_heading_tolerance_rad:
            break
        v = config.approach_gain_per_s * err
        if np.linalg.norm(v) > config.approach_speed_m_s:
            v *= config.approach_speed_m_s / np.linalg.norm(v)
        rate = float(np.clip(config.align_gain_per_s * heading_err, -config.max_yaw_rate_rad_s,
                             config.max_yaw_rate_rad_s))
        robot.send(RobotCommand(joint_target_rad=np.asarray(q_hold, float), gripper_opening=1.0,
                                base_velocity=np.array([v[0], v[1], rate])))
    _hold(robot, q_hold, period_s, period_s)
    return {"ok": True, "reason": None, "time_s": robot.clock() - t0, "looks": looks,
            "goal_in_door": goal.tolist(), "final_error_m": dist, "final_heading_error_rad": heading_err,
            "grasp_height_m": grasp_height}


def ahead_on_plane(geom: RobotGeometry, config: MissionConfig, n, c) -> np.ndarray:
    """The point of the plane (n, c) straight ahead of frame 0 (y = 0) at `look_height_m` above the floor."""
    z = config.look_height_m - geom.frame0_height_m
    return np.array([(c - n[2] * z) / n[0], 0.0, z])


def look_pose(geom: RobotGeometry, config: MissionConfig, n, c, q_start, aim_m, standoff_m: float | None = None):
    """Joint angles that put the wrist camera `standoff_m` (default `look_standoff_m`) in front of
    the plane (n, c), looking along -n at `aim_m` (a frame-0 point, projected onto the plane);
    None if the arm cannot reach it."""
    import jax.numpy as jnp

    from door_rl.expert.plan import grasp_orientation
    from door_rl.perception.robot_cameras import wrist_camera_mount

    n = np.asarray(n, float)
    aim = np.asarray(aim_m, float)
    aim = aim - (aim @ n - c) * n
    cam_pos = aim + (config.look_standoff_m if standoff_m is None else standoff_m) * n
    rot = np.asarray(grasp_orientation(jnp.asarray(n, jnp.float32)), float)
    mount_pos, _ = wrist_camera_mount(geom.mj_model)
    p6 = cam_pos - rot @ mount_pos
    res = _look_ik()(jnp.asarray(p6, jnp.float32), jnp.asarray(rot, jnp.float32), jnp.asarray(q_start, jnp.float32))
    return np.asarray(res.q, float) if bool(res.success) else None


def wrist_image_down(geom: RobotGeometry, n) -> np.ndarray:
    """The frame-0 direction toward the bottom of the wrist camera's own (unturned) image in a
    look pose facing the plane with normal n (MuJoCo's cameras: +y up in the image)."""
    import jax.numpy as jnp

    from door_rl.expert.plan import grasp_orientation
    from door_rl.perception.robot_cameras import wrist_camera_mount

    rot = np.asarray(grasp_orientation(jnp.asarray(np.asarray(n, float), jnp.float32)), float)
    _, mount_rot = wrist_camera_mount(geom.mj_model)
    return -(rot @ mount_rot)[:, 1]


def lever_view_aim(geom: RobotGeometry, config: MissionConfig, grasp_m, n, right_hinged: bool,
                   standoff_m: float) -> np.ndarray:
    """Where a look `standoff_m` from the door plane (normal n) aims (a frame-0 point) for a lever
    whose grasp point (its 3/4 point) is `grasp_m`: its middle, moved toward the bottom of the
    camera's own image so that the middle sits `look_lift_px` above the image's centre. The lever
    lies along that image's vertical, and the gripper's palm fills its bottom two fifths in
    ray-traced views: aimed at the grasp point itself, a lever pointing up the image (a
    left-hinged door's) hides its pivot there and is measured short."""
    tip_dir = handle_depth.lever_axis(n, 1.0 if right_hinged else -1.0)
    middle = np.asarray(grasp_m, float) - (GRASP_FRACTION - 0.5) * LEVER_LENGTH_M * tip_dir
    intr = CameraIntrinsics.from_model(geom.mj_model, WRIST_CAMERA, config.image_width, config.image_height)
    lift_m = config.look_lift_px / intr.focal_px * (standoff_m - LEVER_STANDOFF_M)
    return middle + lift_m * wrist_image_down(geom, n)


def measure_aim(geom: RobotGeometry, config: MissionConfig, estimate: "HandleEstimate", n,
                right_hinged: bool) -> np.ndarray:
    """The measuring look's aim: `lever_view_aim` of the estimate at `second_look_standoff_m`."""
    return lever_view_aim(geom, config, estimate.grasp_point_m, n, right_hinged, config.second_look_standoff_m)


def search_aim(geom: RobotGeometry, config: MissionConfig, n, c, shift_m: float, right_hinged: bool | None = None,
               grasp_height_m: float | None = None) -> np.ndarray:
    """A search look's aim: `shift_m` along the door from the point straight ahead
    (`ahead_on_plane`), where the handle is presumed. After an approach (`grasp_height_m`, the
    far looks' grasp height above the floor, and the hinge side given) the grasp point is known
    to lie straight ahead at that height, and the look is aimed as the measuring look is
    (`lever_view_aim`). Without that, not lifted: tried so, with the handle's height and offset
    unknown, the kept detector missed more levers, placed near the image's top edge at the
    search's 0.40 m (docs/mission.md, "Batched in MJX")."""
    ahead = ahead_on_plane(geom, config, n, c) + shift_m * handle_depth.lever_axis(n, 1.0)
    if grasp_height_m is None or right_hinged is None:
        return ahead
    z = grasp_height_m - geom.frame0_height_m
    grasp = ahead + (z - ahead[2]) / max(1.0 - n[2] ** 2, 1e-9) * (np.array([0.0, 0.0, 1.0]) - n[2] * np.asarray(n))
    return lever_view_aim(geom, config, grasp, n, right_hinged, config.look_standoff_m)


_LOOK_IK = []


def _look_ik():
    """The expert's IK (wrist solution kept mid-range), compiled once per process."""
    if not _LOOK_IK:
        import jax

        from door_rl.expert.plan import multi_start_ik

        _LOOK_IK.append(jax.jit(multi_start_ik))
    return _LOOK_IK[0]


def _box_to_unrotated(box, width: int) -> np.ndarray:
    """A box in the image turned a quarter turn counter-clockwise (np.rot90) back to the camera's image."""
    u0, v0, u1, v1 = (float(b) for b in box)
    return np.array([width - v1, u0, width - v0, u1])


def locate(detector, images_u8, depth_m, q_measured, geom: RobotGeometry, config: MissionConfig, n, c,
           right_hinged: bool) -> tuple[str | None, HandleEstimate | None, dict]:
    """The handle from one wrist image and its depth image: (rejection reason or None, estimate, record).

    The wrist camera's x axis is the gripper's finger axis, vertical in the look pose, so the
    image is turned a quarter turn before detection (the detector was trained on upright views:
    a horizontal lever is horizontal in its images). The detector's boxes are tried best first;
    the first with handle points behind it (depth pixels standing out of the door plane by a
    handle's standoff, not the gripper's own parts nearer the camera) is the handle."""
    from door_rl.perception import train_detector
    from door_rl.perception.robot_cameras import wrist_camera_pose

    model_config, params = detector
    upright = np.ascontiguousarray(np.rot90(images_u8, 1))
    boxes, scores, _ = train_detector.detect(model_config, params, upright[None],
                                             score_threshold=min(0.05, config.score_threshold))[0]
    keep = np.nonzero(scores >= config.score_threshold)[0]
    record = {"candidates": int(len(keep)), "best_score": float(scores.max()) if len(scores) else 0.0}
    if not len(keep):
        return "handle_not_found", None, record

    intr = CameraIntrinsics.from_model(geom.mj_model, WRIST_CAMERA, config.image_width, config.image_height)
    cam_pos, cam_mat = (np.asarray(a, float) for a in wrist_camera_pose(np.asarray(q_measured, float), geom.mj_model))
    far_out = config.handle_standoff_m[1] + 2.0 * LEVER_RADIUS_M
    handle, box, score = np.zeros((0, 3)), None, 0.0
    for k in keep[np.argsort(-scores[keep])]:
        box = _box_to_unrotated(boxes[k], config.image_width)
        handle = handle_depth.handle_points(intr, depth_m, box, cam_pos, cam_mat, n, c, config.handle_step_m, far_out)
        score = float(scores[k])
        if len(handle) >= config.min_handle_points:
            break
    record.update(box_px=box.tolist(), score=score, handle_points=int(len(handle)))
    if len(handle) < config.min_handle_points:  # boxes on the door's face or the gripper's own parts
        return "handle_not_found", None, record
    # The lever lies along the door, horizontal, and points from its pivot toward the hinge.
    tip_dir = handle_depth.lever_axis(n, 1.0 if right_hinged else -1.0)
    lever = handle_depth.lever_from_points(handle, n, c, tip_dir, LEVER_RADIUS_M)
    length, axis_standoff, z = lever.length_m, lever.axis_standoff_m, lever.height_m
    grasp = lever.point_at(GRASP_FRACTION, LEVER_LENGTH_M)
    estimate = HandleEstimate(grasp_point_m=grasp, lever_length_m=length, standoff_m=axis_standoff,
                              height_m=z + geom.frame0_height_m, box_px=box, score=score, points=int(len(handle)))
    record.update(lever_length_m=length, standoff_m=axis_standoff, height_m=estimate.height_m)
    if not (config.handle_height_m[0] <= estimate.height_m <= config.handle_height_m[1]
            and config.handle_standoff_m[0] <= axis_standoff <= config.handle_standoff_m[1]
            and config.lever_length_m[0] <= length <= config.lever_length_m[1]):
        return "implausible_detection", estimate, record
    return None, estimate, record


# --------------------------------------------------------------------------- the estimated target
def _frame0_to_door(p, base_pose, frame0_height_m: float) -> np.ndarray:
    """A frame-0 point into the door frame (origin on the floor), frame 0's origin at (x, y) with
    heading h in it and `frame0_height_m` above the floor."""
    x, y, h = base_pose
    xy = planar_to_world(p[:2], h)
    return np.array([x + xy[0], y + xy[1], p[2] + frame0_height_m])


def _door_to_frame0(p, base_pose, frame0_height_m: float) -> np.ndarray:
    x, y, h = base_pose
    xy = planar_from_world((p[0] - x, p[1] - y), h)
    return np.array([xy[0], xy[1], p[2] - frame0_height_m])


def _door_axes(grasp_in_door, right_hinged: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(handle pivot, handle axis M, hinge axis N) in the door frame for a grasp point there, from
    xml/door.xml's joints (mirrored in y for a right-hinged door); N runs through the origin."""
    mirror = np.array([1.0, -1.0, 1.0]) if right_hinged else np.ones(3)
    pivot = np.asarray(grasp_in_door, float) + mirror * PIVOT_FROM_GRASP_DOOR_M
    return (pivot, np.array([-1.0 if right_hinged else 1.0, 0.0, 0.0]),
            np.array([0.0, 0.0, 1.0 if right_hinged else -1.0]))


def _rotate(p, axis_point, axis, angle):
    """p rotated by `angle` about the line through `axis_point` along the unit `axis` (Rodrigues)."""
    v = np.asarray(p, float) - axis_point
    k = np.asarray(axis, float)
    ca, sa = math.cos(angle), math.sin(angle)
    return axis_point + v * ca + np.cross(k, v) * sa + k * (k @ v) * (1.0 - ca)


class EstimatedTargetDriver:
    """A driver whose reported target is the located handle's grasp point, not the robot's.

    The estimate is held in the door frame (frame 0's pose in it from `base_pose_in_door` when
    the image was taken) and moved, each reading, by the sensed handle angle about the handle's
    axis (normal to the panel through its pivot) and the sensed door angle about the hinge (the
    door frame's vertical axis through its origin), as xml/door.xml's joints turn them (mirrored
    for a right-hinged door); then it is put back into frame 0 at the present base pose.
    Everything else passes through to `driver`."""

    def __init__(self, driver, grasp_in_door_m, right_hinged: bool, frame0_height_m: float):
        self.driver = driver
        self.frame0_height_m = float(frame0_height_m)
        self.grasp_in_door = np.asarray(grasp_in_door_m, float)
        self.right_hinged = bool(right_hinged)
        self.pivot, self.handle_axis, self.hinge_axis = _door_axes(self.grasp_in_door, self.right_hinged)

    def target_in_door(self, handle_angle_rad: float, door_angle_rad: float) -> np.ndarray:
        p = _rotate(self.grasp_in_door, self.pivot, self.handle_axis, handle_angle_rad)
        return _rotate(p, np.zeros(3), self.hinge_axis, door_angle_rad)

    def read(self) -> RobotState | None:
        s = self.driver.read()
        if s is None:
            return None
        p = self.target_in_door(s.handle_angle_rad, s.door_angle_rad)
        return dataclasses.replace(s, target_in_frame0_m=_door_to_frame0(p, s.base_pose_in_door, self.frame0_height_m))

    def send(self, command) -> None:
        self.driver.send(command)

    def hold(self) -> None:
        self.driver.hold()

    def stop(self) -> None:
        self.driver.stop()


# --------------------------------------------------------------------------- the §2.4 opening
def _robot_poses_in_door(base_pose_in_door, geom: RobotGeometry) -> dict:
    """The mobile base's planar pose and frame 0's pose in the door frame, from frame 0's
    (x, y, heading) there (the localisation)."""
    x, y, h = base_pose_in_door
    off = planar_to_world(geom.frame0_in_base_xy, h)
    ch, sh = math.cos(h), math.sin(h)
    return {"base_pose": np.array([x - off[0], y - off[1], h]), "frame0_pos": np.array([x, y, geom.frame0_height_m]),
            "frame0_rot": np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]])}


def estimated_scene_state(grasp_in_door_m, right_hinged: bool, base_pose_in_door, geom: RobotGeometry) -> dict:
    """`expert.make_plan`'s scene, in the door frame, from the located grasp point and the door
    model: the handle's pivot and axis M from the grasp point, the hinge axis N (the door frame's
    vertical through its origin), the base's and frame 0's poses from the localisation."""
    g = np.asarray(grasp_in_door_m, float)
    pivot, handle_axis, hinge_axis = _door_axes(g, right_hinged)
    return {"handle_grasp": g, "handle_pivot": pivot, "handle_axis": handle_axis, "hinge_point": np.zeros(3),
            "hinge_axis": hinge_axis, "door_normal": np.array([1.0, 0.0, 0.0]),
            **_robot_poses_in_door(base_pose_in_door, geom)}


_EXPERT = []


def _expert_fns():
    if not _EXPERT:
        import jax

        from door_rl.expert.plan import expert_command, make_plan

        _EXPERT.append((jax.jit(make_plan), jax.jit(expert_command)))
    return _EXPERT[0]


def scripted_open(robot, grasp_in_door_m, right_hinged: bool, geom: RobotGeometry, period_s: float,
                  until=lambda state: False) -> dict:
    """The paper's §2.4 opening (door_rl.expert: reach, approach, close, turn about M, swing about
    N with the base following the panel) planned on the located grasp point and tracked with the
    robot's own readings: IK from the measured joint angles each period, the base's pose from
    the localisation. Ends when `until(state)` or the plan's time is up."""
    import jax.numpy as jnp

    from door_rl.expert.plan import ExpertConfig

    make_plan, command = _expert_fns()
    expert_config = ExpertConfig(control_dt=period_s)
    start = robot.read()
    scene = estimated_scene_state(grasp_in_door_m, right_hinged, start.base_pose_in_door, geom)
    plan = make_plan({k: jnp.asarray(v, jnp.float32) for k, v in scene.items()},
                     jnp.asarray(start.joint_pos_rad, jnp.float32))
    if not bool(plan.pregrasp_ok):
        return {"steps": 0, "end_reason": "pregrasp_unreachable"}
    steps = int(math.ceil(expert_config.duration_s / period_s))
    for k in range(steps):
        state = robot.read()
        if until(state):
            return {"steps": k, "end_reason": "done"}
        sc = _robot_poses_in_door(state.base_pose_in_door, geom)
        cmd = command(plan, jnp.float32(k * period_s), jnp.asarray(state.joint_pos_rad, jnp.float32),
                      jnp.asarray(sc["base_pose"], jnp.float32), jnp.asarray(sc["frame0_pos"], jnp.float32),
                      jnp.asarray(sc["frame0_rot"], jnp.float32))
        v_base = planar_from_world(np.asarray(cmd.base_velocity, float), state.base_pose_in_door[2])  # the base's frame
        robot.send(RobotCommand(joint_target_rad=np.asarray(cmd.q_arm, float), gripper_opening=float(cmd.gripper_open),
                                base_velocity=v_base))
    state = robot.read()
    return {"steps": steps, "end_reason": "done" if until(state) else "max_steps"}


# --------------------------------------------------------------------------- the sequence
def load_detector(run_dir="trained/handle_detector"):
    """(model config, parameters) of a kept detector (perception.train_detector.load); the
    default found outside the repository root too (door_rl/io/bundled.py)."""
    from door_rl.io import bundled
    from door_rl.perception import train_detector

    return train_detector.load(bundled.resolve(run_dir))


def run_mission(robot, policy, detector, config: MissionConfig = MissionConfig(), geom: RobotGeometry | None = None,
                runner_kwargs: dict | None = None, open_with: str = "policy", on_event=None,
                grasp_in_door_override=None, approach_first: bool = False) -> MissionResult:
    """Aligns, looks, locates and opens (see the module's docstring) on `robot`, which must have
    the driver methods, `clock`, `sleep` and `render`; `policy` is the exported DoorOpen policy
    (deploy.load_policy), `detector` (model config, parameters) from `load_detector`;
    `open_with` "policy" (the policy through the runner) or "scripted" (`scripted_open`, the
    §2.4 trajectory; `policy` then only sets the control period).

    `approach_first`: drive from afar to the working area first (`approach`, phase "approach").

    `phases` of the result: "approach" (with `approach_first`), "align", "search1".."search3" (the looks until a handle was seen),
    "measure1", "measure2" (the centred looks), "locate" (which look's estimate is used, and the
    grasp point in the door frame), "open" (the runner's episode or the trajectory's steps).

    `grasp_in_door_override`: a diagnostic for simulation only — this grasp point (the true one)
    replaces the estimate for the opening, which separates the estimate's error from the
    opener's own; the estimate is still made and recorded.

    `on_event(kind, info)`, if given, is told each phase as it starts ("phase", {"name"}) and each
    wrist image as it is taken ("image", {"look", "rgb", "box_px" or None}): for a video.
    """
    event = on_event if on_event is not None else (lambda kind, info: None)
    if not isinstance(config, MissionConfig):
        raise ValueError(f"run_mission config must be a MissionConfig, got {type(config).__name__}")
    if open_with not in OPENERS:
        raise ValueError(f"run_mission open_with must be one of {OPENERS}, got {open_with!r}")
    if policy.spec["env"]["name"] != "DoorOpen":
        raise ValueError(f"run_mission needs a DoorOpen policy, got one for {policy.spec['env']['name']!r}")
    geom = geom if geom is not None else RobotGeometry.from_model(robot.model)
    period = float(policy.control_period_s)
    phases: dict = {}
    first = robot.read()
    q_park = np.asarray(first.joint_pos_rad, float)

    def base_phase(name, fn) -> dict:  # the platform's phases: the arm parked, the base moving
        wall = time.perf_counter()
        event("phase", {"name": name})
        rec = phases[name] = fn(robot, geom, config, period, q_park)
        rec["wall_s"] = time.perf_counter() - wall
        return rec

    for name, fn in ((("approach", approach),) if approach_first else ()) + (("align", align),):
        rec = base_phase(name, fn)
        if not rec["ok"]:
            return MissionResult(rec["reason"], phases)
    n, c = rec["normal_frame0"], rec["offset_frame0_m"]

    def look_and_locate(name, aim, standoff, q_from, move_s):
        wall = time.perf_counter()
        event("phase", {"name": name.rstrip("0123456789")})
        q_look = look_pose(geom, config, n, c, q_from, aim, standoff)
        if q_look is None:
            phases[name] = {"ok": False, "reason": "look_pose_unreachable", "wall_s": time.perf_counter() - wall}
            return q_from, "look_pose_unreachable", None, None
        _move_arm(robot, q_from, q_look, move_s, period)
        _hold(robot, q_look, config.settle_s, period)
        state_now = robot.read()
        image = robot.render(config.image_width, config.image_height, camera=WRIST_CAMERA)
        depth = robot.render(config.image_width, config.image_height, camera=WRIST_CAMERA, depth=True)
        reason, found, rec = locate(detector, image, depth, state_now.joint_pos_rad, geom, config, n, c,
                                    state_now.right_hinged)
        rec.update(ok=reason is None, reason=reason, q_look=q_look.tolist(), wall_s=time.perf_counter() - wall)
        phases[name] = rec
        event("image", {"look": name, "rgb": image, "box_px": rec.get("box_px") if found is not None else None})
        return q_look, reason, found, state_now

    def park(q_from):
        event("phase", {"name": "park"})
        _move_arm(robot, q_from, q_park, config.park_move_s, period)
        _hold(robot, q_park, config.settle_s, period)

    # Search: straight ahead, then to the left and to the right along the door, until a box with a
    # handle's points behind it is seen (its measure may still be off: a lever cut by the image's
    # edge looks short). Then a second look, centred on it and nearer, measures it.
    right_hinged = first.right_hinged
    known_height = phases["approach"].get("grasp_height_m") if approach_first else None
    q_from, found, looked = q_park, None, False
    for i, shift in enumerate((0.0, config.search_shift_m, -config.search_shift_m)):
        aim = search_aim(geom, config, n, c, shift, right_hinged, known_height if i == 0 else None)
        q_from, reason, found, state = look_and_locate(
            f"search{i + 1}", aim, None, q_from, config.look_move_s if not looked else config.relook_move_s)
        looked |= reason != "look_pose_unreachable"
        if found is not None:
            break
    if found is None:
        park(q_from)
        return MissionResult("handle_not_found" if looked else "look_pose_unreachable", phases)
    estimate, used = found, f"search{i + 1}"
    # Centred on what was seen, and once more if that moved the estimate by over a centimetre (a
    # lever first seen at the image's edge is measured short, so its first centre is off).
    for j in range(2):
        aim = measure_aim(geom, config, estimate, n, right_hinged)
        q_from, reason2, found2, state2 = look_and_locate(f"measure{j + 1}", aim, config.second_look_standoff_m,
                                                          q_from, config.relook_move_s)
        if found2 is None:  # lost at the centred look: keep the last estimate and its verdict
            break
        moved = float(np.linalg.norm(found2.grasp_point_m - estimate.grasp_point_m))
        reason, estimate, state, used = reason2, found2, state2, f"measure{j + 1}"
        if moved < 0.01:
            break
    phases["locate"] = {"from": used}
    park(q_from)
    if reason is not None:
        return MissionResult(reason, phases, estimate)

    wall = time.perf_counter()
    grasp_in_door = _frame0_to_door(estimate.grasp_point_m, state.base_pose_in_door, geom.frame0_height_m)
    phases["locate"]["grasp_in_door_m"] = grasp_in_door.tolist()
    if grasp_in_door_override is not None:
        grasp_in_door = np.asarray(grasp_in_door_override, float)
        phases["locate"]["opened_on"] = "override"
    done = lambda s: s.door_angle_rad >= config.door_open_rad  # noqa: E731 (sensed, as a robot would)
    event("phase", {"name": f"open ({open_with})"})
    if open_with == "scripted":
        rec = scripted_open(robot, grasp_in_door, state.right_hinged, geom, period, until=done)
        phases["open"] = dict(rec, wall_s=time.perf_counter() - wall)
        return MissionResult("opened" if rec["end_reason"] == "done" else "open_failed", phases, estimate)
    driver = EstimatedTargetDriver(robot, grasp_in_door, state.right_hinged, geom.frame0_height_m)
    runner = Runner(policy, driver, clock=robot.clock, sleep=robot.sleep, **(runner_kwargs or {}))
    steps = config.open_timeout_steps or int(policy.spec["env"]["episode_length"])
    episode = runner.run_episode(max_steps=steps, until=done)
    phases["open"] = {"steps": episode.steps, "end_reason": episode.end_reason, "wall_s": time.perf_counter() - wall}
    opened = episode.end_reason == "done"
    return MissionResult("opened" if opened else "open_failed", phases, estimate, episode)


def mission_record(result: MissionResult) -> dict:
    """A JSON-ready record of one mission: outcome, phases, the handle estimate."""
    out = {"outcome": result.outcome, "phases": jsonable(result.phases)}
    if result.estimate is not None:
        out["estimate"] = jsonable(dataclasses.asdict(result.estimate))
    return out


# --------------------------------------------------------------------------- on the stand-in robot


def _door_root(driver) -> tuple[np.ndarray, float]:
    """The stand-in's door frame: its origin (world) and yaw (ground truth)."""
    d, ids = driver.data, driver.ids
    q = d.mocap_quat[ids.door_mocap]
    return d.mocap_pos[ids.door_mocap], 2.0 * math.atan2(q[3], q[0])


def true_grasp_in_door(driver) -> np.ndarray:
    """The stand-in's handle grasp point in the door frame (ground truth, for scoring only)."""
    root, yaw = _door_root(driver)
    g = driver.data.site_xpos[driver.ids.handle_grasp_site] - root
    return np.array([*planar_from_world(g[:2], yaw), g[2]])


def true_frame0_in_door(driver) -> np.ndarray:
    """The stand-in's frame 0 (x, y, heading) in the door frame (ground truth, for scoring only)."""
    d, m = driver.data, driver.model
    root, yaw = _door_root(driver)
    site = m.site("arm_frame0").id
    p = d.site_xpos[site] - root
    x_axis = d.site_xmat[site].reshape(3, 3)[:, 0]
    heading = math.atan2(x_axis[1], x_axis[0]) - yaw
    return np.array([*planar_from_world(p[:2], yaw), wrap_angle(heading)])


def standin_facts(result: MissionResult, status: dict, estimate_error_m: float | None) -> MissionFacts:
    """A stand-in mission's facts for `failure_kind`, from its ground truth (`StandInDriver.status`):
    a success is the door open to its target (sensed and true) with no robot geom ever touching
    the panel; the latch counts as released when the door ended off it (its angle at least
    LATCH_CLEARED_RAD); the stand-in observes neither the grasp's loss nor a speed bound."""
    return MissionFacts(outcome=result.outcome, contact=bool(status["panel_contact"]),
                        success=result.outcome == "opened" and bool(status["success"]),
                        estimate_error_m=estimate_error_m,
                        latch_released=status["door_angle_rad"] >= LATCH_CLEARED_RAD)


def standin_trials(policy_dir, doors: int = 100, seed: int = 0, perturbed: bool = True,
                   config: MissionConfig = MissionConfig(), yaw_error_rad: tuple = (-0.4, 0.4),
                   detector_dir="trained/handle_detector", open_with: str = "policy", target: str = "estimated",
                   approach_from_m: tuple | None = None, lateral_offset_m: tuple | None = None,
                   log=lambda line: None) -> dict:
    """`doors` missions on the stand-in robot (`sim.standin`, one randomized door each, the
    platform turned by up to `yaw_error_rad` against it), scored by its ground truth: per door
    the outcome, the failure's kind, the handle estimate's error in the door frame, the phases;
    and the summary (success rate, per-phase rates, failure counts, estimate errors).
    `target` "true" opens on the true grasp point instead of the estimate (a diagnostic: what the
    opener does with exact targets, the perception and the rest of the sequence unchanged).
    `approach_from_m` (lo, hi): the platform starts this far from the door (its waist from the
    door plane, drawn per door) and the mission drives in first (`approach`); `lateral_offset_m`
    (lo, hi) replaces the stand-in's sideways placement range (off-axis starts)."""
    if target not in ("estimated", "true"):
        raise ValueError(f"standin_trials target must be 'estimated' or 'true', got {target!r}")
    from door_rl.deploy import load_policy
    from door_rl.sim.standin import StandInConfig, StandInDriver

    policy = load_policy(policy_dir)
    placement = {}
    if approach_from_m is not None:
        placement["platform_distance_m"] = tuple(approach_from_m)
    if lateral_offset_m is not None:
        placement["lateral_offset_m"] = tuple(lateral_offset_m)
    standin = StandInConfig(task="DoorOpen", control_dt_s=policy.control_period_s, yaw_error_rad=tuple(yaw_error_rad),
                            **placement)
    standin = standin if perturbed else standin.perturbations_off()
    driver = StandInDriver(standin, seed=seed)
    geom = RobotGeometry.from_model(driver.model)
    detector = load_detector(detector_dir)
    rows = []
    for k in range(doors):
        driver.reset(episode_seed=k)
        truth = true_grasp_in_door(driver)
        t0 = time.perf_counter()
        start, marks = true_frame0_in_door(driver), {}

        def mark(kind, info, marks=marks):  # where the approach left the platform: the truth as alignment starts
            if kind == "phase" and info["name"] == "align":
                marks["aligning"] = true_frame0_in_door(driver)

        result = run_mission(driver, policy, detector, config, geom, open_with=open_with,
                             grasp_in_door_override=truth if target == "true" else None,
                             approach_first=approach_from_m is not None, on_event=mark)
        status = driver.status()
        est = result.phases.get("locate", {}).get("grasp_in_door_m")
        err = None if est is None else np.asarray(est) - truth
        err_norm = None if err is None else float(np.linalg.norm(err))
        row = mission_record(result)
        row.update(door=k, failure=failure_kind(standin_facts(result, status, err_norm)), wall_s=time.perf_counter() - t0,
                   right_hinged=status["right_hinged"], handle_height_m=driver.episode.door_params.handle_height_m,
                   placement_yaw_rad=driver.episode.placement_yaw_rad, truth_grasp_in_door_m=truth.tolist(),
                   estimate_error_m=None if err is None else err.tolist(), estimate_error_norm_m=err_norm,
                   door_angle_rad=status["door_angle_rad"], panel_contact=status["panel_contact"],
                   max_door_vel_rad_s=status["max_door_vel_rad_s"], start_frame0_in_door=start.tolist())
        if "aligning" in marks and approach_from_m is not None:
            # Where the approach stopped, by the stand-in's truth: the waist's distance from the door
            # plane, its sideways offset from the grasp point, its heading off the door's normal.
            end = marks["aligning"]
            row.update(approach_end_distance_m=float(end[0]), approach_end_lateral_m=float(end[1] - truth[1]),
                       approach_end_heading_rad=wrap_angle(float(end[2]) - math.pi))
        row["success"] = row["failure"] is None
        rows.append(jsonable(row))
        log(f"door {k}: {result.outcome}, failure {row['failure']}, estimate error "
            f"{'-' if err_norm is None else f'{err_norm * 1000:.1f} mm'}, {row['wall_s']:.1f} s")
    return {"policy": str(policy_dir), "detector": str(detector_dir), "open_with": open_with, "target": target,
            "perturbed": perturbed,
            "seed": seed,
            "doors": doors, "yaw_error_rad": list(yaw_error_rad), "config": jsonable(dataclasses.asdict(config)),
            "summary": summarize_trials(rows), "rows": rows}


def summarize_trials(rows: list[dict]) -> dict:
    """Success and per-phase rates, failure counts and the estimate's errors of `standin_trials` rows."""
    n = len(rows)
    reached = {"aligned": sum(bool(r["phases"].get("align", {}).get("ok")) for r in rows),
               "located": sum("locate" in r["phases"] for r in rows),
               "opened": sum(r["outcome"] == "opened" for r in rows)}
    errs = np.array([r["estimate_error_norm_m"] for r in rows if r["estimate_error_norm_m"] is not None])
    axes = np.array([r["estimate_error_m"] for r in rows if r["estimate_error_m"] is not None])
    failures = {k: sum(r["failure"] == k for r in rows) for k in FAILURES}
    yaw = np.array([abs(r["phases"]["align"]["yaw_error_rad"]) for r in rows
                    if r["phases"].get("align", {}).get("yaw_error_rad") is not None])
    approach = {}
    if any("approach" in r["phases"] for r in rows):
        reached = {"approached": sum(bool(r["phases"].get("approach", {}).get("ok")) for r in rows), **reached}
        ended = [r for r in rows if "approach_end_distance_m" in r]
        if ended:
            dist = np.array([r["approach_end_distance_m"] for r in ended])
            lat = np.abs([r["approach_end_lateral_m"] for r in ended])
            head = np.abs([r["approach_end_heading_rad"] for r in ended])
            times = [r["phases"]["approach"]["time_s"] for r in ended]
            approach = {"approach_end_distance_m_range": [float(dist.min()), float(dist.max())],
                        "approach_end_lateral_mm_median_max": [float(np.median(lat) * 1000), float(lat.max() * 1000)],
                        "approach_end_heading_deg_median_max": [float(np.degrees(np.median(head))),
                                                                float(np.degrees(head.max()))],
                        "approach_time_s_median_max": [float(np.median(times)), float(np.max(times))]}
    return {
        "doors": n, "success_rate": float(np.mean([r["success"] for r in rows])) if n else math.nan,
        "phase_counts": reached, "failures": {k: v for k, v in failures.items() if v},
        "estimate_error_median_mm": float(np.median(errs) * 1000) if len(errs) else None,
        "estimate_error_p90_mm": float(np.percentile(errs, 90) * 1000) if len(errs) else None,
        "estimate_error_max_mm": float(errs.max() * 1000) if len(errs) else None,
        "estimate_bias_mm": (axes.mean(axis=0) * 1000).tolist() if len(axes) else None,
        "align_residual_yaw_deg_max": float(np.degrees(yaw.max())) if len(yaw) else None,
        "panel_contact": int(sum(r["panel_contact"] for r in rows)),
        "wall_s_median": float(np.median([r["wall_s"] for r in rows])) if n else math.nan,
        **approach,
    }


# --------------------------------------------------------------------------- the demo
def _inset(frame: np.ndarray, rgb: np.ndarray, box_px, height_px: int, label: str) -> np.ndarray:
    """`frame` with the wrist camera's image (turned upright, the detector's box drawn) in its top right corner."""
    from PIL import Image, ImageDraw

    upright = Image.fromarray(np.ascontiguousarray(np.rot90(rgb, 1)))
    draw = ImageDraw.Draw(upright)
    if box_px is not None:  # the box in the upright image: the inverse of _box_to_unrotated
        u0, v0, u1, v1 = box_px
        w = rgb.shape[1]
        draw.rectangle([v0, w - u1, v1, w - u0], outline=(255, 30, 30), width=6)
    draw.text((4, 4), label, fill=(255, 255, 255))
    scale = height_px / upright.height
    small = np.asarray(upright.resize((int(round(upright.width * scale)), height_px)))
    out = frame.copy()
    h, w = small.shape[:2]
    out[6:6 + h, -w - 6:-6] = small
    return out


def phase_done_line(name: str, seconds: float) -> str:
    return f"demo: {name} done in {seconds:.1f} s"


class PhaseProgress:
    """The demo's progress: a line as each phase of the mission ends. `run_mission` tells each
    phase as it starts (`start`); a phase ends when the next one starts, the last one when the
    mission returns (`end`)."""

    def __init__(self, log, clock=time.perf_counter):
        self.log, self.clock = log, clock
        self.name, self.t_start = None, 0.0

    def start(self, name: str) -> None:
        self.end()
        self.name, self.t_start = name, self.clock()

    def end(self) -> None:
        if self.name is not None:
            self.log(phase_done_line(self.name, self.clock() - self.t_start))
            self.name = None


def policy_numbers_sha256(policy) -> str:
    """A digest of an exported policy's numbers (layers, normaliser, log std, as float32, with
    their shapes): the same for every export of one checkpoint and seed, whenever it was made
    (policy.npz's own bytes are not: the zip archive stamps the time of writing)."""
    digest = hashlib.sha256()
    for a in (*policy.kernels, *policy.biases, policy.obs_mean, policy.obs_std, policy.log_std):
        a = np.ascontiguousarray(a, np.float32)
        digest.update(repr(a.shape).encode())
        digest.update(a.tobytes())
    return digest.hexdigest()


def demo_policy_record(policy, policy_dir, source=None) -> dict:
    """The summary's record of the policy a demo ran. `source`: the kept policy or run that
    `policy_dir` was exported from for this demo only (a temporary folder, gone afterwards), named
    instead of it; None: `policy_dir` is an export that stays. With where the export came from
    (its run, checkpoint, iteration, seed) and a digest of its numbers."""
    training = policy.spec.get("training", {})
    return {"policy": str(source if source is not None else policy_dir),
            "policy_export": {"exported_for_the_demo": source is not None,
                              **{k: training.get(k) for k in ("run_dir", "checkpoint", "iteration", "seed_index",
                                                             "config_hash")},
                              "numbers_sha256": policy_numbers_sha256(policy)}}


def demo(out_dir, policy_dir, detector_dir="trained/handle_detector", door: int = 0, seed: int = 0,
         perturbed: bool = True, open_with: str = "policy", every: int = 2, approach_from_m: float | None = None,
         log=print, policy_source=None) -> dict:
    """One door opened on the stand-in robot, filmed: `demo.gif` (or .mp4 with the `[video]`
    extra) with the phase on every frame and the wrist camera's last image in the corner, and
    `summary.json` (outcome, phases, the estimate's error against the stand-in's truth).
    `approach_from_m`: the platform starts this far from the door, 0.3 m off the handle's axis,
    and drives in first (`approach`). `policy_source`: the kept policy or run `policy_dir` was
    exported from for this demo (`demo_policy_record`). `log` hears each phase as it ends and the
    rendering's progress."""
    import json

    from door_rl.deploy import load_policy
    from door_rl.sim import video
    from door_rl.sim.standin import StandInConfig, StandInDriver

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    policy = load_policy(policy_dir)
    far = {} if approach_from_m is None else {"platform_distance_m": (approach_from_m, approach_from_m),
                                              "lateral_offset_m": (0.3, 0.3)}
    standin = StandInConfig(task="DoorOpen", control_dt_s=policy.control_period_s, yaw_error_rad=(-0.4, 0.4), **far)
    driver = StandInDriver(standin if perturbed else standin.perturbations_off(), seed=seed)
    driver.reset(episode_seed=door)
    truth = true_grasp_in_door(driver)
    recorder = video.StandInRecorder(driver, every=every)
    marks, images = [], []  # (snapshot index, phase), (snapshot index, look, rgb, box)
    progress = PhaseProgress(log)

    def on_event(kind, info):
        n = len(recorder.episodes[-1]) if recorder.episodes else 0
        if kind == "phase":
            marks.append((n, info["name"]))
            progress.start(info["name"])
        else:
            images.append((n, info["look"], info["rgb"], info["box_px"]))

    t0 = time.perf_counter()
    result = run_mission(recorder, policy, load_detector(detector_dir), open_with=open_with, on_event=on_event,
                         approach_first=approach_from_m is not None)
    progress.end()
    status = driver.status()
    est = result.phases.get("locate", {}).get("grasp_in_door_m")
    err = None if est is None else float(np.linalg.norm(np.asarray(est) - truth))
    failure = failure_kind(standin_facts(result, status, err))
    log(f"door {door}: {result.outcome} ({'success' if failure is None else failure}), handle estimate error "
        f"{'-' if err is None else f'{err * 1000:.1f} mm'}, {time.perf_counter() - t0:.1f} s")

    snaps = recorder.episodes[-1]
    phase_of, image_of = [None] * len(snaps), [None] * len(snaps)
    for (start, name), nxt in zip(marks, marks[1:] + [(len(snaps), None)]):
        for i in range(start, min(nxt[0], len(snaps))):
            phase_of[i] = name
    k = -1
    for i in range(len(snaps)):  # the newest image taken at or before snapshot i
        while k + 1 < len(images) and images[k + 1][0] <= i:
            k += 1
        image_of[i] = images[k] if k >= 0 else None
    snaps = [dataclasses.replace(sn, phase=phase_of[i] or "start") for i, sn in enumerate(snaps)]
    title = (f"door {door} on the stand-in robot, perturbations {'on' if perturbed else 'off'}",
             f"opened by the {open_with}" + (" (exported, through the runner)" if open_with == "policy" else " (§2.4)"))
    rollout = video.Rollout(snaps, mobile_base=True, frame_dt_s=driver.config.control_dt_s * every, title=title)
    path = out / "demo.gif"
    n_frames, t_render = len(rollout.frames), time.perf_counter()
    log(f"demo: rendering {n_frames} frames")
    with video.VideoRenderer() as renderer:
        def frames():
            renderer.scene_for(rollout.frames, True)  # one door: one scene, the camera framed for all of it
            for i, sn in enumerate(rollout.frames):
                if i and i % max(1, n_frames // 4) == 0:  # the rendering is most of the demo's time
                    log(f"demo: rendered {i}/{n_frames} frames in {time.perf_counter() - t_render:.1f} s")
                f = renderer.render_snapshot(sn, True, rollout=rollout)
                if image_of[i] is not None:
                    _, look, rgb, box = image_of[i]
                    f = _inset(f, rgb, box, renderer.height // 3, f"wrist camera, {look}")
                yield f
        if video.mp4_available():
            path = path.with_suffix(".mp4")
            n = video.write_mp4(frames(), path, rollout.fps, int(rollout.fps))
        else:
            n = video.write_gif(frames(), path, rollout.fps, int(rollout.fps))
    summary = {"door": door, "seed": seed, "perturbed": perturbed, "open_with": open_with,
               **demo_policy_record(policy, policy_dir, policy_source), "approach_from_m": approach_from_m,
               "outcome": result.outcome, "failure": failure, "success": failure is None,
               "estimate_error_m": err, "door_angle_rad": status["door_angle_rad"],
               "panel_contact": status["panel_contact"], "video": str(path), "frames": n,
               "phases": jsonable({k: {kk: vv for kk, vv in v.items() if kk != "q_look"} for k, v in result.phases.items()}),
               "wall_s": time.perf_counter() - t0}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    log(f"wrote {path} ({n} frames) and {out / 'summary.json'}")
    return summary


__all__ = [
    "BASE_CAMERA",
    "EstimatedTargetDriver",
    "FAILURES",
    "GRASP_FRACTION",
    "HandleEstimate",
    "LEVER_LENGTH_M",
    "LEVER_RADIUS_M",
    "LEVER_STANDOFF_M",
    "MissionConfig",
    "MissionResult",
    "OPENERS",
    "OUTCOMES",
    "PIVOT_FROM_GRASP_DOOR_M",
    "PhaseProgress",
    "RobotGeometry",
    "WRIST_CAMERA",
    "ahead_on_plane",
    "align",
    "approach",
    "demo",
    "demo_policy_record",
    "estimated_scene_state",
    "failure_kind",
    "MissionFacts",
    "standin_facts",
    "far_handle",
    "lever_view_aim",
    "load_detector",
    "locate",
    "look_pose",
    "measure_aim",
    "mission_record",
    "phase_done_line",
    "plane_in_frame0",
    "policy_numbers_sha256",
    "run_mission",
    "scripted_open",
    "search_aim",
    "standin_trials",
    "summarize_trials",
    "true_frame0_in_door",
    "true_grasp_in_door",
    "wrap_angle",
    "wrist_image_down",
]
