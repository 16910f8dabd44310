"""The landing-target estimate: where the pad is in the local NED frame, and how sure.

Each pad observation (camera frame) becomes a measurement in NED using the vehicle's pose at
the frame's capture time and the camera mount; a Kalman filter (filterpy) fuses them with a
noise that grows with range. The pad is modelled as static, with a small random walk that
absorbs the slow drift of the vehicle's own position estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from ..config import CameraMount
from ..geometry import camera_rotation_in_body, rot_ned_from_body, yaw_of
from ..perception.pad import PadObservation
from .vehicle_state import Pose

# Measurement noise: sigma = base + per-metre * range (PnP error grows with distance).
MEAS_SIGMA_BASE_M = 0.01
MEAS_SIGMA_PER_M = 0.006
# Random walk of the pad relative to the (drifting) local frame, m^2/s.
PROCESS_NOISE_M2_S = 0.002
INITIAL_SIGMA_M = 1.0
# Measurements further than this many sigmas from the estimate are outliers; this many in a
# row mean the estimate itself is wrong and it restarts.
GATE_SIGMAS = 5.0
RESTART_AFTER_OUTLIERS = 4
HEADING_SMOOTHING = 0.3


@dataclass(frozen=True)
class PadMeasurement:
    t: float
    pad_ned: np.ndarray
    pad_heading: float
    height_above_pad_m: float
    sigma_m: float


@dataclass(frozen=True)
class TargetEstimate:
    position_ned: np.ndarray
    heading: float
    covariance: np.ndarray  # 3x3, m^2
    last_measurement_t: float
    measurements: int

    @property
    def horizontal_sigma_m(self) -> float:
        return float(math.sqrt(max(self.covariance[0, 0], self.covariance[1, 1])))

    def age(self, now: float) -> float:
        return now - self.last_measurement_t


def measurement_from_observation(obs: PadObservation, pose: Pose, mount: CameraMount) -> PadMeasurement:
    r_nb = rot_ned_from_body(pose.roll, pose.pitch, pose.yaw)
    r_bc = camera_rotation_in_body(mount.yaw_deg)
    rel_body = r_bc @ obs.translation_cam_m + np.asarray(mount.offset_frd_m)
    rel_ned = r_nb @ rel_body
    heading = yaw_of(r_nb @ r_bc @ obs.rotation_cam_from_pad)
    sigma = (MEAS_SIGMA_BASE_M + MEAS_SIGMA_PER_M * obs.range_m) / max(obs.quality, 0.2)
    return PadMeasurement(obs.timestamp, pose.position_ned + rel_ned, heading, float(rel_ned[2]), sigma)


class TargetEstimator:
    def __init__(self) -> None:
        self._kf: KalmanFilter | None = None
        self._t = 0.0
        self._heading = 0.0
        self._count = 0
        self._outliers = 0
        self._last_meas_t = -math.inf

    def reset(self) -> None:
        self.__init__()

    def _start(self, m: PadMeasurement) -> None:
        kf = KalmanFilter(dim_x=3, dim_z=3)
        kf.x = m.pad_ned.reshape(3, 1).copy()
        kf.F = np.eye(3)
        kf.H = np.eye(3)
        kf.P = np.eye(3) * max(m.sigma_m, 0.05) ** 2 * 4.0
        self._kf = kf
        self._t = m.t
        self._heading = m.pad_heading
        self._count = 1
        self._outliers = 0
        self._last_meas_t = m.t

    def add(self, m: PadMeasurement) -> bool:
        """Fuse one measurement; False if it was rejected as an outlier."""
        if self._kf is None:
            self._start(m)
            return True
        kf = self._kf
        dt = max(m.t - self._t, 0.0)
        kf.Q = np.eye(3) * PROCESS_NOISE_M2_S * dt
        kf.predict()
        self._t = max(self._t, m.t)
        kf.R = np.eye(3) * m.sigma_m**2
        z = m.pad_ned.reshape(3, 1)
        innovation = z - kf.H @ kf.x
        s = kf.H @ kf.P @ kf.H.T + kf.R
        d2 = (innovation.T @ np.linalg.solve(s, innovation)).item()
        if d2 > GATE_SIGMAS**2:
            self._outliers += 1
            if self._outliers >= RESTART_AFTER_OUTLIERS:
                self._start(m)
                return True
            return False
        self._outliers = 0
        kf.update(z)
        self._heading += HEADING_SMOOTHING * math.remainder(m.pad_heading - self._heading, 2 * math.pi)
        self._heading = math.remainder(self._heading, 2 * math.pi)
        self._count += 1
        self._last_meas_t = max(self._last_meas_t, m.t)
        return True

    def estimate(self) -> TargetEstimate | None:
        if self._kf is None:
            return None
        return TargetEstimate(self._kf.x.reshape(3).copy(), self._heading, self._kf.P.copy(), self._last_meas_t, self._count)
