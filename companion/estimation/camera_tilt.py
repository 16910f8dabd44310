"""The camera's tilt, measured against the level pad, and the autopilot's attitude corrected by it.

Every camera measurement turns image rays into NED with the autopilot's attitude, and that
attitude is off: PX4 v1.16 EKF2 on SIH reported roll and pitch 20-60 mrad (1-3.5 deg) off SIH's
truth, wandering over seconds (docs/results.md), and a camera mount is rarely square to better
than a degree either. At a height h, a tilt error a moves the pad's measured position by h * a:
4 cm per metre at 40 mrad, and the centring flies it.

A full pad pose from the image (the ArUco pad: every marker corner in one PnP) holds the camera's
tilt against the pad, and the pad lies level: its normal, seen in the camera frame, is "down" as
the image shows it. The rotation between the attitude's down and that one is the tilt error, kept
in the body frame (where a mount's error and an estimator's roll and pitch error both live). It is
low-passed and applied to every frame's attitude before detection and measurement, so that the
frames whose own pose cannot tell the tilt (the pattern pad's level pose, a followed print) are
corrected too.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..perception.pad import PadObservation

# A larger difference is a pad that is not level (a ramp, a deck) or a wrong pose: not used.
MAX_TILT_ERROR_RAD = 0.1
# The pose's tilt is only as good as the spread of its points in the image: corners over less
# than this (bounding-box diagonal: the 1.2 m pad from about 5 m) leave it loose by more than the
# error to be measured (30 mrad per frame from 8 m, 3-15 mrad from 0.6-4 m).
MIN_SPREAD_PX = 300.0
MAX_REPROJECTION_ERROR_PX = 1.5
# Low-pass time constant: PX4's tilt error changes over about 5 s (autocorrelation 0.5 at 5 s).
FILTER_TIME_S = 1.0


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, rad) of the smallest rotation taking direction a to b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        return np.zeros(3)
    return axis / s * math.atan2(s, float(a @ b))


class CameraTiltEstimator:
    """The autopilot's tilt error as the pad shows it, and the attitude corrected by it."""

    def __init__(self, enabled: bool = True, filter_time_s: float = FILTER_TIME_S):
        self.enabled = enabled
        self.filter_time_s = filter_time_s
        self.error_body = np.zeros(3)  # rotation vector (rad) taking the attitude's down to the image's
        self.updates = 0
        self.rejected = 0
        self._fix = np.eye(3)
        self._last_t: float | None = None

    @property
    def error_rad(self) -> float:
        return float(np.linalg.norm(self.error_body))

    def corrected(self, r_nb: np.ndarray) -> np.ndarray:
        """The autopilot's body-to-NED rotation with the measured tilt error taken out."""
        return r_nb @ self._fix

    def update(self, t: float, obs: PadObservation, r_nb: np.ndarray, r_bc: np.ndarray) -> bool:
        """One pad pose against the autopilot's own attitude at its capture time (r_nb, not
        corrected); False if the pose cannot tell the tilt."""
        if not self.enabled or not obs.tilt_from_image:
            return False
        pts = np.asarray(obs.image_points, float)
        spread = float(np.hypot(*(pts.max(axis=0) - pts.min(axis=0)))) if len(pts) else 0.0
        if spread < MIN_SPREAD_PX or obs.reprojection_error_px > MAX_REPROJECTION_ERROR_PX:
            return False
        down_body = r_nb.T @ np.array([0.0, 0.0, 1.0])
        normal_body = r_bc @ np.asarray(obs.rotation_cam_from_pad, float)[:, 2]
        if normal_body @ down_body < 0:  # the pad's z axis may point up or down
            normal_body = -normal_body
        error = _rotation_between(down_body, normal_body)
        if np.linalg.norm(error) > MAX_TILT_ERROR_RAD:
            self.rejected += 1
            return False
        dt = math.inf if self._last_t is None else max(t - self._last_t, 0.0)
        gain = max(min(dt / self.filter_time_s, 1.0), 1.0 / (self.updates + 1))
        self.error_body += gain * (error - self.error_body)
        self._last_t = t
        self.updates += 1
        # r_nb' = r_nb R with R^T (the attitude's down) = the image's down.
        self._fix = cv2.Rodrigues(-self.error_body)[0]
        return True
