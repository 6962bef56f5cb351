"""The protocol's settings: `ProtocolConfig` (one run) and the constants every part of the
protocol shares (the paper's distances, the error targets, the default resolution, the straight
camera's frame).

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from door_rl.perception import scene as handle_scene
from door_rl.perception.camera import CameraIntrinsics
from door_rl.validation import check_int, check_range

PAPER_DISTANCES_CM = tuple(float(d) for d in range(10, 101, 5))
BAND_EDGES_CM = (10.0, 25.0, 50.0, 75.0, 100.0001)
DISTANCE_TARGET_MM = 4.0  # the paper's distance error, as a median over 10-100 cm
POSITION_TARGET_MM = 10.0  # 3-D error at 50 cm
DEPTH_POSITION_TARGET_MM = 5.0  # the depth method's 3-D error at 50 cm (the grasp needs a few millimetres)
DEFAULT_RESOLUTION = (320, 240)  # image size [px] of a protocol run unless told otherwise
# The camera frame of a camera looking straight at the door (along world +y): columns are the
# image's right (world x), the image's up (world z) and backwards (world -y), as MuJoCo's cam_xmat.
STRAIGHT_CAMERA_MAT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclasses.dataclass(frozen=True)
class ProtocolConfig:
    """One run of the protocol.

    Attributes:
      handle: handle type, one of scene.HANDLE_TYPES (the paper's is the lever).
      width, height: image size [px].
      distances_cm: camera-to-handle-front distances D [cm] (the paper's 10-100 cm in 5 cm steps).
      per_distance: measurements at each distance (the paper's 10).
      offset_max_m: largest lateral / vertical placement error of the camera [m] ...
      offset_fraction: ... but at most this fraction of D: near the door the lever leaves only a few
        millimetres of margin in the frame (3 mm at 10 cm, 1 cm from 33 cm with the defaults).
      angle_error_deg: largest yaw and pitch error of the camera [deg].
      handle_height_m: the handle's height above the floor [m].
      noise_std, gain_range: the sensor model, as in DatasetConfig.
      distractors: show the dataset's distractor objects (off: the paper's plain door).
      batch: images per render call (the renderer is compiled for this batch).
      depth_noise_std_m_per_m2: the depth method's sensor: per-pixel Gaussian noise of std k·z²
        on the rendered depth z [m] (a stereo camera's error grows with the square of range;
        0.002 is 2 mm at 1 m, 0.5 mm at 0.5 m); 0 keeps the renderer's exact depth. The images
        and the box-size method do not depend on it.
    """

    handle: str = "lever"
    width: int = 320
    height: int = 240
    distances_cm: tuple = PAPER_DISTANCES_CM
    per_distance: int = 10
    offset_max_m: float = 0.01
    offset_fraction: float = 0.03
    angle_error_deg: float = 0.5
    handle_height_m: float = 1.0
    noise_std: float = 0.02
    gain_range: tuple = (0.8, 1.2)
    distractors: bool = False
    batch: int = 38
    depth_noise_std_m_per_m2: float = 0.0

    def __post_init__(self):
        if self.handle not in handle_scene.HANDLE_TYPES:
            raise ValueError(f"ProtocolConfig.handle must be one of {handle_scene.HANDLE_TYPES}, got {self.handle!r}")
        CameraIntrinsics(self.width, self.height, 60.0)  # checks the size
        if len(self.distances_cm) < 1:
            raise ValueError("ProtocolConfig.distances_cm must hold at least one distance")
        for i, d in enumerate(self.distances_cm):
            check_range(f"ProtocolConfig.distances_cm[{i}]", d, 5.0, 300.0)
        check_int("ProtocolConfig.per_distance", self.per_distance, 1, 10000)
        check_range("ProtocolConfig.offset_max_m", self.offset_max_m, 0.0, 0.1)
        check_range("ProtocolConfig.offset_fraction", self.offset_fraction, 0.0, 0.5)
        check_range("ProtocolConfig.angle_error_deg", self.angle_error_deg, 0.0, 5.0)
        check_range("ProtocolConfig.handle_height_m", self.handle_height_m, 0.3, 1.8)
        check_int("ProtocolConfig.batch", self.batch, 1, 65536)
        check_range("ProtocolConfig.depth_noise_std_m_per_m2", self.depth_noise_std_m_per_m2, 0.0, 0.02)

    @property
    def shape(self) -> handle_scene.HandleShape:
        return handle_scene.SHAPES[self.handle]

    def offset_bound_m(self, distance_cm) -> np.ndarray:
        """The largest placement error at distance D [m]."""
        return np.minimum(self.offset_max_m, self.offset_fraction * np.asarray(distance_cm, dtype=np.float64) / 100.0)

    def dataset_config(self):
        from door_rl.perception import dataset

        # What the parent's render path reads; the scene's geometry comes from the protocol's `sample`.
        return dataset.DatasetConfig(width=self.width, height=self.height, noise_std=self.noise_std,
                                     gain_range=self.gain_range, distractors=self.distractors, batch=self.batch)
