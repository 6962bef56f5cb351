"""The policy's observation from a `RobotState`, in numpy, with the layout policy.json names:
forward kinematics from the exported D-H table, the grasp point's velocity from the geometric
Jacobian, and the mirror frame (a left-hinged door shown as its right-hinged twin) for policies
exported with `observe_as_right_hinged`.

Every entry the training environment knows (door_rl.envs.observation) has a builder here;
`ObservationBuilder(spec)` refuses a layout with any other entry, before any motion. The mirror
constants repeat door_rl.envs.symmetry's (this layer imports no env); tests/test_deploy.py checks
the two agree.

Layer: deploy (numpy only; may import door_rl.validation).
"""

from __future__ import annotations

import math

import numpy as np

from door_rl.deploy.policy_file import PolicyFileError
from door_rl.deploy.robot import RobotState

# The arm's mirror (door_rl.envs.symmetry): q' = S·q + C; joint increments and velocities pick up S.
JOINT_SIGNS = np.array([-1.0, 1.0, 1.0, -1.0, 1.0, -1.0])
JOINT_OFFSETS_RAD = np.array([0.0, 0.0, 0.0, 0.0, 0.0, math.pi])
BASE_VEL_SIGNS = np.array([1.0, -1.0, -1.0])
_FLIP_Y = np.array([1.0, -1.0, 1.0])
_ROT6_SIGNS = np.concatenate([-_FLIP_Y, _FLIP_Y])

KNOWN_ENTRIES = {"base_pose_in_door": 4, "hinge_sign": 1, "gripper_to_target": 3, "joint_pos_normalized": 6,
                 "joint_vel": 6, "gripper_opening": 1, "ee_pos": 3, "ee_rot6": 6, "ee_linvel": 3, "handle_angle": 1,
                 "door_angle": 1, "handle_door_vel": 2, "base_vel": 3}


def _dh_transform(theta, d, a, alpha) -> np.ndarray:
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


class Kinematics:
    """Standard D-H forward kinematics and geometric Jacobian of the grasp point (frame 6) in frame 0."""

    def __init__(self, dh: dict):
        try:
            self.a = np.asarray(dh["a_m"], float)
            self.alpha = np.asarray(dh["alpha_rad"], float)
            self.d = np.asarray(dh["d_m"], float)
            self.offset = np.asarray(dh["theta_offset_rad"], float)
        except KeyError as err:
            raise PolicyFileError(f"policy.json robot.dh: missing key {err.args[0]!r}") from None
        for name, v in (("a_m", self.a), ("alpha_rad", self.alpha), ("d_m", self.d), ("theta_offset_rad", self.offset)):
            if v.shape != (6,) or not np.all(np.isfinite(v)):
                raise PolicyFileError(f"policy.json robot.dh.{name} must be 6 finite numbers, got {v.tolist()}")

    def frames(self, q) -> np.ndarray:
        """Frames 0..6 [7, 4, 4] in frame 0."""
        out = np.empty((7, 4, 4))
        T = np.eye(4)
        out[0] = T
        for i in range(6):
            T = T @ _dh_transform(q[i] + self.offset[i], self.d[i], self.a[i], self.alpha[i])
            out[i + 1] = T
        return out

    def pose(self, q):
        """(position [3] m, rotation [3, 3]) of the grasp point in frame 0."""
        T = self.frames(q)[-1]
        return T[:3, 3].copy(), T[:3, :3].copy()

    def jacobian_linear(self, q, frames=None) -> np.ndarray:
        """[3, 6]: the grasp point's linear velocity per joint rate (frame 0)."""
        f = self.frames(q) if frames is None else frames
        z, p = f[:-1, :3, 2], f[:-1, :3, 3]
        return np.cross(z, f[-1, :3, 3][None, :] - p).T


def normalize_joint_angles(q, q_lo, q_hi):
    return 2.0 * (q - q_lo) / (q_hi - q_lo) - 1.0


def mirror_observation(obs: np.ndarray, layout: list[dict], q_lo, q_hi) -> np.ndarray:
    """The right-hinged twin's observation (door_rl.envs.symmetry.mirror_observation in numpy)."""
    out = np.array(obs, dtype=np.float64, copy=True)
    q_lo, q_hi = np.asarray(q_lo), np.asarray(q_hi)
    for e in layout:
        s = slice(e["start"], e["start"] + e["size"])
        name = e["name"]
        if name == "base_pose_in_door":
            out[..., s] *= np.array([1.0, -1.0, -1.0, 1.0])
        elif name == "hinge_sign":
            out[..., s] *= -1.0
        elif name in ("gripper_to_target", "ee_pos", "ee_linvel"):
            out[..., s] *= _FLIP_Y
        elif name == "joint_pos_normalized":
            q = q_lo + 0.5 * (obs[..., s] + 1.0) * (q_hi - q_lo)
            out[..., s] = normalize_joint_angles(JOINT_SIGNS * q + JOINT_OFFSETS_RAD, q_lo, q_hi)
        elif name == "joint_vel":
            out[..., s] *= JOINT_SIGNS
        elif name == "ee_rot6":
            out[..., s] *= _ROT6_SIGNS
        elif name == "base_vel":
            out[..., s] *= BASE_VEL_SIGNS
        elif name in ("gripper_opening", "handle_angle", "door_angle", "handle_door_vel"):
            pass
        else:
            raise PolicyFileError(f"no mirror known for the observation entry {name!r}")
    return out


def mirror_action(action: np.ndarray) -> np.ndarray:
    """The twin's action [7] or [10] (an involution)."""
    n = action.shape[-1]
    return action * np.concatenate([JOINT_SIGNS, [1.0], BASE_VEL_SIGNS])[:n]


class ObservationBuilder:
    """`build(state)` -> the policy's observation [obs] (float32) for `spec` (policy.json)."""

    def __init__(self, spec: dict):
        self.layout = spec["observation"]["layout"]
        for e in self.layout:
            known = KNOWN_ENTRIES.get(e["name"])
            if known is None:
                raise PolicyFileError(f"policy.json observation entry {e['name']!r} is not one this runner builds "
                                      f"(known: {sorted(KNOWN_ENTRIES)})")
            if int(e["size"]) != known:
                raise PolicyFileError(f"policy.json observation entry {e['name']!r} has size {e['size']}, "
                                      f"this runner builds {known}")
        self.size = int(spec["observation"]["size"])
        robot = spec["robot"]
        self.kin = Kinematics(robot["dh"])
        self.q_lo = np.asarray(robot["q_min_rad"], float)
        self.q_hi = np.asarray(robot["q_max_rad"], float)
        self.frame0_in_base = np.asarray(robot.get("frame0_in_base_m", (0.0, 0.0, 0.0)), float)
        self.mirror = bool(spec["env"].get("observe_as_right_hinged", False))

    def parts(self, s: RobotState) -> dict:
        """Every entry of the layout, in the world's own frame (before any mirroring)."""
        q = np.asarray(s.joint_pos_rad, float)
        qd = np.asarray(s.joint_vel_rad_s, float)
        frames = self.kin.frames(q)
        ee_pos, ee_rot = frames[-1, :3, 3], frames[-1, :3, :3]
        ee_vel = self.kin.jacobian_linear(q, frames) @ qd
        bv = np.asarray(s.base_vel, float)
        if np.any(bv != 0.0):  # the base's own motion at the grasp point: v + ω ẑ × r (frame 0 = base axes)
            r = self.frame0_in_base + ee_pos
            ee_vel = ee_vel + np.array([bv[0] - bv[2] * r[1], bv[1] + bv[2] * r[0], 0.0])
        x, y, heading = (float(v) for v in s.base_pose_in_door)
        return {
            "base_pose_in_door": np.array([x, y, math.sin(heading), math.cos(heading)]),
            "hinge_sign": np.array([-1.0 if s.right_hinged else 1.0]),
            "gripper_to_target": np.asarray(s.target_in_frame0_m, float) - ee_pos,
            "joint_pos_normalized": normalize_joint_angles(q, self.q_lo, self.q_hi),
            "joint_vel": qd,
            "gripper_opening": np.array([float(s.gripper_opening)]),
            "ee_pos": ee_pos,
            "ee_rot6": ee_rot[:, :2].T.reshape(-1),
            "ee_linvel": ee_vel,
            "handle_angle": np.array([float(s.handle_angle_rad)]),
            "door_angle": np.array([float(s.door_angle_rad)]),
            "handle_door_vel": np.array([float(s.handle_vel_rad_s), float(s.door_vel_rad_s)]),
            "base_vel": bv,
        }

    def build(self, s: RobotState) -> np.ndarray:
        p = self.parts(s)
        obs = np.concatenate([np.reshape(p[e["name"]], (int(e["size"]),)) for e in self.layout])
        if self.mirror and not s.right_hinged:
            obs = mirror_observation(obs, self.layout, self.q_lo, self.q_hi)
        return obs.astype(np.float32)


class ActionDecoder:
    """The policy's action [-1, 1]^n -> joint targets, gripper opening and base velocity, as the
    environment applies it: the joint targets move by action · joint_step_rad from the previous
    targets (clipped to the limits); the gripper's target opening is (a + 1) / 2 of its travel;
    a mobile base's velocity is a · base_speed in its own frame."""

    def __init__(self, spec: dict):
        robot, env = spec["robot"], spec["env"]
        self.joint_step = np.asarray(env["joint_step_rad"], float)
        self.base_speed = np.asarray(env.get("base_speed", (0.0, 0.0, 0.0)), float)
        self.q_lo = np.asarray(robot["q_min_rad"], float)
        self.q_hi = np.asarray(robot["q_max_rad"], float)
        self.mobile_base = bool(robot["mobile_base"])
        self.mirror = bool(env.get("observe_as_right_hinged", False))
        self.size = int(spec["action"]["size"])

    def world_action(self, action: np.ndarray, right_hinged: bool) -> np.ndarray:
        a = np.clip(np.where(np.isfinite(action), action, 0.0), -1.0, 1.0)
        if self.mirror and not right_hinged:
            a = mirror_action(a)
        return a

    def decode(self, action, previous_target_rad, right_hinged: bool):
        """(joint targets [6] rad, gripper opening fraction, base velocity [3])."""
        a = self.world_action(np.asarray(action, float), right_hinged)
        target = np.clip(np.asarray(previous_target_rad, float) + a[:6] * self.joint_step, self.q_lo, self.q_hi)
        opening = 0.5 * (a[6] + 1.0)
        base = a[7:10] * self.base_speed if self.mobile_base and self.size >= 10 else np.zeros(3)
        return target, float(opening), base
