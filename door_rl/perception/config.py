"""What a synthetic handle dataset looks like (`DatasetConfig`) and how the detector trains
(`DetectorTrainConfig`).

Layer: perception. Imports no jax (numpy only, through the camera model), so the command line
builds its options quickly.
"""

from __future__ import annotations

import dataclasses

from door_rl.perception.camera import CameraIntrinsics
from door_rl.validation import check_int, check_range


@dataclasses.dataclass(frozen=True)
class DatasetConfig:
    """What the images look like and how the scenes vary.

    Attributes:
      width, height: image size [px].
      distance_cm: range [cm] (uniform) of the distance from the camera to the handle's front
        (the part nearest the camera), the distance a camera can range; the door face is the
        handle's standoff (scene.SHAPES) further away. (Measured to the door face, a knob
        standing 10.5 cm out would reach the camera at the protocol's 10 cm.)
      handle_height_m: handle height range above the floor [m].
      offset_fraction: the camera's lateral / vertical offset from the handle, as a fraction of
        the half field of view at that distance (keeps the handle in view).
      angle_error_deg: largest yaw and pitch error of the camera [deg].
      noise_std: standard deviation of Gaussian pixel noise (intensities in [0, 1]).
      gain_range: multiplicative brightness of the sensor.
      distractors: whether to show the distractor objects.
      batch: images rendered per call (the renderer is compiled for this batch).
    """

    width: int = 160
    height: int = 120
    distance_cm: tuple = (10.0, 100.0)
    handle_height_m: tuple = (0.85, 1.15)
    offset_fraction: float = 0.5
    angle_error_deg: float = 3.0
    noise_std: float = 0.02
    gain_range: tuple = (0.8, 1.2)
    distractors: bool = True
    batch: int = 64

    def __post_init__(self):
        CameraIntrinsics(self.width, self.height, 60.0)  # checks the size
        lo, hi = self.distance_cm
        check_range("DatasetConfig.distance_cm[0]", lo, 5.0, 300.0)
        check_range("DatasetConfig.distance_cm[1]", hi, lo, 300.0)
        check_range("DatasetConfig.handle_height_m[0]", self.handle_height_m[0], 0.3, 1.8)
        check_range("DatasetConfig.handle_height_m[1]", self.handle_height_m[1], self.handle_height_m[0], 1.8)
        check_range("DatasetConfig.offset_fraction", self.offset_fraction, 0.0, 0.9)
        check_range("DatasetConfig.angle_error_deg", self.angle_error_deg, 0.0, 20.0)
        check_range("DatasetConfig.noise_std", self.noise_std, 0.0, 0.5)
        check_range("DatasetConfig.gain_range[0]", self.gain_range[0], 0.1, 3.0)
        check_range("DatasetConfig.gain_range[1]", self.gain_range[1], self.gain_range[0], 3.0)
        check_int("DatasetConfig.batch", self.batch, 1, 65536)



@dataclasses.dataclass(frozen=True)
class DetectorTrainConfig:
    """Attributes:
      steps: optimisation steps.
      batch_size: images per step.
      learning_rate: AdamW's peak step size (cosine decay after a short warm-up).
      weight_decay: AdamW's decoupled weight decay.
      width: channels of the detector's first stage.
      seed: parameter initialisation and batch order.
      log_every: steps between metric rows (and progress lines).
      checkpoint_every: steps between checkpoints (and one at the end).
    """

    steps: int = 3000
    batch_size: int = 32
    learning_rate: float = 2e-3
    weight_decay: float = 5e-4
    width: int = 16
    seed: int = 0
    log_every: int = 100
    checkpoint_every: int = 1000

    def __post_init__(self):
        for name, lo, hi in (("steps", 1, 10**7), ("batch_size", 1, 4096), ("width", 8, 512), ("seed", 0, 2**31 - 1),
                             ("log_every", 1, 10**7), ("checkpoint_every", 1, 10**7)):
            check_int(f"DetectorTrainConfig.{name}", getattr(self, name), lo, hi)
        check_range("DetectorTrainConfig.learning_rate", self.learning_rate, 1e-7, 1.0)
        check_range("DetectorTrainConfig.weight_decay", self.weight_decay, 0.0, 1.0)
