"""Images from the robot's own cameras in the door environments, and the cameras' poses from the
arm's kinematics.

`RobotCameras(env, num_worlds)` renders RGB, depth and segmentation from `wrist_camera` (on the
palm, looking along the approach axis) and `base_camera` (chassis front, looking forward) for a
batch of environment states with MJX's renderer (MuJoCo Warp), each world with its own door
(the env's per-world model), and takes the handle's box from its pixels. `wrist_camera_pose(q)`
gives the wrist camera's pose in the arm's D-H frame 0 (the robot frame) from the joint angles
alone, and `handle_position_robot` turns a box into the handle's position in that frame: the
distance from the fit, the offsets from the box centre, then the camera pose from kinematics —
the path a robot without ground truth takes.

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from door_rl.robot import kinematics
from door_rl.perception import positioning
from door_rl.perception.camera import CameraIntrinsics, camera_to_world, quat_to_mat

CAMERAS = ("wrist_camera", "base_camera")
DEPTH_RANGE_M = 8.0  # the rendered depth's range [m]: farther reads as this (MJX clamps to its scale)




def wrist_camera_mount(mj_model) -> tuple[np.ndarray, np.ndarray]:
    """(position [3], rotation [3, 3]) of `wrist_camera` in D-H frame 6, read from the model.

    The gripper body sits at frame 6 (same position and orientation as the grasp site), and the
    camera is fixed in the gripper body.
    """
    cam = mj_model.camera("wrist_camera")
    body = mj_model.body(int(mj_model.cam_bodyid[cam.id]))
    site = mj_model.site("grasp_site")
    if body.name != "gripper" or int(mj_model.site_bodyid[site.id]) != int(mj_model.body_parentid[body.id]):
        raise ValueError("wrist_camera must be on the gripper body, which sits at the grasp site (frame 6)")
    if not (np.allclose(body.pos, site.pos) and np.allclose(body.quat, site.quat)):
        raise ValueError("the gripper body must share the grasp site's pose (D-H frame 6)")
    return np.asarray(mj_model.cam_pos[cam.id], np.float64), quat_to_mat(mj_model.cam_quat[cam.id])


def wrist_camera_pose(q, mj_model) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The wrist camera's (position [m], rotation = MuJoCo's cam_xmat) in frame 0, from joint angles q [6]."""
    p6, R6 = kinematics.forward_kinematics(jnp.asarray(q))
    mount_pos, mount_rot = wrist_camera_mount(mj_model)
    return p6 + R6 @ jnp.asarray(mount_pos, p6.dtype), R6 @ jnp.asarray(mount_rot, R6.dtype)


def handle_position_robot(box_px, intr: CameraIntrinsics, fit: positioning.PowerLawFit, handle_length_m: float,
                          q, mj_model, along: str = "x") -> np.ndarray:
    """The handle's position in the robot's frame 0 [m] from a wrist-camera box and the joint angles."""
    cam_pos, cam_mat = wrist_camera_pose(q, mj_model)
    p_cam = positioning.handle_position_camera(box_px, intr, fit, handle_length_m, along)
    return camera_to_world(p_cam, np.asarray(cam_pos), np.asarray(cam_mat))


class RobotCameras:
    """A compiled batched renderer of the robot's cameras for `num_worlds` env states (impl="warp")."""

    def __init__(self, env, num_worlds: int, width: int = 160, height: int = 120, cameras=CAMERAS):
        from mujoco import mjx

        if env.config.impl != "warp":
            raise ValueError(f"RobotCameras needs the env's impl='warp' (MJX's renderer is MuJoCo Warp's), "
                             f"got {env.config.impl!r}")
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown:
            raise ValueError(f"cameras must be among {CAMERAS}, got {unknown}")
        m = env.mj_model
        self.env, self.num_worlds, self.cameras = env, int(num_worlds), tuple(cameras)
        self.camera_ids = {c: m.camera(c).id for c in self.cameras}
        self.intrinsics = {c: CameraIntrinsics.from_model(m, c, width, height) for c in self.cameras}
        handle_body = int(m.jnt_bodyid[env.door_layout.handle_jnt])
        self.handle_geoms = np.nonzero(m.geom_bodyid == handle_body)[0]
        ctx = mjx.create_render_context(m, self.num_worlds, cam_res=(width, height), render_rgb=True,
                                        render_depth=True, render_seg=True)
        self._ctx_owner = ctx  # the context frees its device buffers when collected
        self._ctx = ctx.pytree()
        self._render = jax.jit(self._render_batch)

    def _render_batch(self, pipeline_state, door_fields):
        from mujoco import mjx
        from mujoco.mjx._src import render_util

        from door_rl.perception.dataset import mask_box

        models = jax.vmap(self.env._world_model)(door_fields)
        datas = jax.vmap(lambda mm, dd: mjx.refit_bvh(mm, dd, self._ctx))(models, pipeline_state)
        rgb, depth, seg, _ = jax.vmap(lambda mm, dd: mjx.render_with_segmentation(mm, dd, self._ctx))(models, datas)
        out = {}
        for name, cam in self.camera_ids.items():
            image = render_util.get_rgb(self._ctx, cam, rgb)
            seg_ids = render_util.get_segmentation(self._ctx, cam, seg)
            box, has_box = mask_box(jnp.isin(seg_ids, jnp.asarray(self.handle_geoms)))
            out[name] = {
                "images": (jnp.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(jnp.uint8),
                "depth_m": render_util.get_depth(self._ctx, cam, depth, DEPTH_RANGE_M)[..., 0] * DEPTH_RANGE_M,
                "segmentation": seg_ids,
                "boxes": box,
                "has_box": has_box,
                "camera_pos": datas.cam_xpos[:, cam],
                "camera_mat": datas.cam_xmat[:, cam].reshape(-1, 3, 3),
            }
        return out

    def render(self, state) -> dict:
        """Per camera: images uint8 [B, H, W, 3], depth_m, segmentation (geom ids), the handle's
        boxes (u0, v0, u1, v1) and has_box, and the camera's world pose, for a batched env state."""
        n = state.obs.shape[0]
        if n != self.num_worlds:
            raise ValueError(f"expected a state of {self.num_worlds} worlds (RobotCameras num_worlds), got {n}")
        return jax.device_get(self._render(state.pipeline_state, state.info["door"]))
