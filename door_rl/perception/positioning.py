"""The paper's distance fit and the handle's 3-D position from a detected box (§5.1).

With the camera parallel to the door, the ratio K = L / x of the box's length L to the image's
length x (both in pixels, along the handle) falls with the camera-door distance D [cm]; the
paper fits K = a·D^b (a = 11.143, b = -1.051). A pinhole camera predicts b = -1 exactly:
L = f·l / D for a handle of length l, so K = (f·l / x) / D. The distance then comes from the
inverted fit, and the handle's offset in the image plane from the box centre's pixel offset
scaled by l / L (metres per pixel at the handle's depth).

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from door_rl.perception.camera import CameraIntrinsics, camera_to_world

PAPER_FIT = (11.143, -1.051)  # (a, b) of K = a·D^b, D in cm


@dataclasses.dataclass(frozen=True)
class PowerLawFit:
    """K = a·D^b with D in cm."""

    a: float
    b: float

    def ratio(self, distance_cm):
        return self.a * np.power(np.asarray(distance_cm, dtype=np.float64), self.b)

    def distance_cm(self, ratio):
        """The inverted fit: D = (K / a)^(1 / b)."""
        return np.power(np.asarray(ratio, dtype=np.float64) / self.a, 1.0 / self.b)


def fit_power_law(distance_cm, ratio, iterations: int = 20) -> PowerLawFit:
    """Least-squares fit of K = a·D^b to samples (residuals in K, as the paper's curve is in K).

    Starts from the straight-line fit of log K on log D and refines by Gauss-Newton.
    """
    D = np.asarray(distance_cm, dtype=np.float64).ravel()
    K = np.asarray(ratio, dtype=np.float64).ravel()
    if D.shape != K.shape or D.size < 2:
        raise ValueError(f"need at least two (distance, ratio) pairs of equal count, got {D.size} and {K.size}")
    if np.any(D <= 0) or np.any(K <= 0) or not (np.all(np.isfinite(D)) and np.all(np.isfinite(K))):
        raise ValueError("distances and ratios must be positive and finite")
    b, log_a = np.polyfit(np.log(D), np.log(K), 1)
    a = float(np.exp(log_a))
    for _ in range(iterations):
        pred = a * D**b
        J = np.stack([D**b, a * D**b * np.log(D)], axis=1)
        step, *_ = np.linalg.lstsq(J, K - pred, rcond=None)
        a, b = a + step[0], b + step[1]
        if np.max(np.abs(step) / (np.abs([a, b]) + 1e-12)) < 1e-12:
            break
    return PowerLawFit(float(a), float(b))


def distance_errors_mm(fit: PowerLawFit, distance_cm, ratio) -> np.ndarray:
    """|D from the fit - true D| [mm] per sample."""
    return 10.0 * np.abs(fit.distance_cm(ratio) - np.asarray(distance_cm, dtype=np.float64))


def error_summary(errors_mm, distance_cm, band_edges_cm=(10, 25, 50, 75, 100.0001)) -> dict:
    """Mean, median and max distance error, overall and per distance band [lo, hi) cm."""
    e, d = np.asarray(errors_mm, dtype=np.float64), np.asarray(distance_cm, dtype=np.float64)
    out = {"mean_mm": float(e.mean()), "median_mm": float(np.median(e)), "max_mm": float(e.max()), "bands": []}
    for lo, hi in zip(band_edges_cm[:-1], band_edges_cm[1:]):
        sel = (d >= lo) & (d < hi)
        if sel.any():
            out["bands"].append({"from_cm": float(lo), "to_cm": float(min(hi, 100.0)), "count": int(sel.sum()),
                                 "mean_mm": float(e[sel].mean()), "max_mm": float(e[sel].max())})
    return out


def handle_position_camera(box_px, intr: CameraIntrinsics, fit: PowerLawFit, handle_length_m: float,
                           along: str = "x") -> np.ndarray:
    """The handle's centre in the camera frame [m] from its box (u0, v0, u1, v1) in pixels.

    The box's length along the handle (`along` = "x": the image's width direction for a
    horizontal lever) gives K and so D by the fit; the box centre's offset from the image centre
    times l / L gives the lateral and vertical offsets.
    """
    u0, v0, u1, v1 = (float(c) for c in box_px)
    length_px = (u1 - u0) if along == "x" else (v1 - v0)
    image_px = intr.width if along == "x" else intr.height
    if length_px <= 0:
        raise ValueError(f"box must have positive size along {along}, got {box_px}")
    depth_m = float(fit.distance_cm(length_px / image_px)) / 100.0
    metres_per_px = handle_length_m / length_px
    cx, cy = intr.principal_point
    du, dv = 0.5 * (u0 + u1) - cx, 0.5 * (v0 + v1) - cy
    return np.array([du * metres_per_px, -dv * metres_per_px, -depth_m])


def handle_position_world(box_px, intr: CameraIntrinsics, fit: PowerLawFit, handle_length_m: float, cam_pos,
                          cam_mat, along: str = "x") -> np.ndarray:
    """`handle_position_camera` moved to the world (or robot) frame by the camera's pose."""
    return camera_to_world(handle_position_camera(box_px, intr, fit, handle_length_m, along), cam_pos, cam_mat)


def pinhole_fit(intr: CameraIntrinsics, handle_length_m: float) -> PowerLawFit:
    """The fit a perfect pinhole camera would give: K = (f·l / x)·100 / D[cm], b = -1."""
    return PowerLawFit(intr.focal_px * handle_length_m * 100.0 / intr.width, -1.0)
