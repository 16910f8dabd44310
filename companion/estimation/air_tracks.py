"""Tracks of aircraft seen by a ground node: a constant-velocity Kalman filter per drone over
its 3D offset from the camera (the Ghost-YOLOv11n paper smooths its ranging with an EKF; converting each
measurement to a position with a covariance long along the line of sight, where the range is
uncertain, and thin across it, where the bearing is precise, keeps the filter linear).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from ..config import AirTrackingConfig

GATE_CHI2 = 16.27  # 3 degrees of freedom, 99.9 %: a measurement further than this starts a new track
BEARING_SIGMA_RAD = 0.002  # one measurement's angular error (a pixel or two)
INITIAL_SPEED_SIGMA_M_S = 8.0


# what the ground node's ranging (companion/observer/measure.py) gives the tracker
@dataclass(frozen=True)
class AirMeasurement:
    t: float
    offset_ned: np.ndarray  # camera -> drone centre, metres
    box: tuple[float, float, float, float]
    width_px: float  # apparent diameter of the rotor circle
    from_silhouette: bool  # False: from the detector's box alone (less precise)
    score: float = 1.0

    @property
    def range_m(self) -> float:
        return float(np.linalg.norm(self.offset_ned))

    @property
    def height_m(self) -> float:
        return float(-self.offset_ned[2])


def measurement_covariance(m: AirMeasurement, range_sigma: float) -> np.ndarray:
    r = max(m.range_m, 1e-3)
    u = m.offset_ned / r
    rel = np.hypot(range_sigma, 1.0 / max(m.width_px, 1.0))  # plus a pixel of width quantisation
    if not m.from_silhouette:
        rel *= 2.0
    across = (r * BEARING_SIGMA_RAD) ** 2
    along = (r * rel) ** 2
    return across * np.eye(3) + (along - across) * np.outer(u, u)


class AirTrack:
    def __init__(self, track_id: int, m: AirMeasurement, cfg: AirTrackingConfig):
        self.id = track_id
        self.cfg = cfg
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = np.concatenate([m.offset_ned, np.zeros(3)]).reshape(6, 1)
        kf.P = np.zeros((6, 6))
        kf.P[:3, :3] = measurement_covariance(m, cfg.range_sigma)
        kf.P[3:, 3:] = np.eye(3) * INITIAL_SPEED_SIGMA_M_S ** 2
        kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self.kf = kf
        self.t = m.t
        self.first_t = m.t
        self.last_measured_t = m.t
        self.hits = 1
        self.last = m
        self.measured_state = kf.x[:, 0].copy()  # the estimate right after the last measurement

    @property
    def confirmed(self) -> bool:
        return self.hits >= self.cfg.confirm_detections

    @property
    def position(self) -> np.ndarray:
        return self.kf.x[:3, 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.kf.x[3:, 0].copy()

    def predict(self, t: float) -> None:
        dt = t - self.t
        if dt <= 0:
            return
        f = np.eye(6)
        f[:3, 3:] = np.eye(3) * dt
        self.kf.F = f
        # white-noise acceleration, scaled so that max_speed is reached in a few seconds
        accel_var = (self.cfg.max_speed_m_s / 4.0) ** 2
        self.kf.Q = Q_discrete_white_noise(dim=2, dt=dt, var=accel_var, block_size=3, order_by_dim=False)
        self.kf.predict()
        self.t = t

    def distance2(self, m: AirMeasurement) -> float:
        """Squared Mahalanobis distance of a measurement from the predicted position."""
        s = self.kf.P[:3, :3] + measurement_covariance(m, self.cfg.range_sigma)
        d = m.offset_ned - self.position
        return float(d @ np.linalg.solve(s, d))

    def update(self, m: AirMeasurement) -> None:
        self.kf.update(m.offset_ned.reshape(3, 1), R=measurement_covariance(m, self.cfg.range_sigma))
        self.last_measured_t = m.t
        self.hits += 1
        self.last = m
        self.measured_state = self.kf.x[:, 0].copy()

    def reported_position(self, now: float, max_ahead_s: float) -> np.ndarray:
        """Where to say it is now: the estimate at its last measurement, carried on along its
        velocity for at most max_ahead_s (a drone that stopped unseen is not flown on for it)."""
        ahead = min(max(now - self.last_measured_t, 0.0), max_ahead_s)
        return self.measured_state[:3] + self.measured_state[3:] * ahead


class AirTracker:
    def __init__(self, cfg: AirTrackingConfig):
        self.cfg = cfg
        self.tracks: list[AirTrack] = []
        self._ids = itertools.count(1)

    def step(self, t: float, measurements: list[AirMeasurement]) -> list[AirTrack]:
        """One frame's measurements in; the confirmed tracks out."""
        for tr in self.tracks:
            tr.predict(t)
        pairs = sorted((tr.distance2(m), i, j) for i, tr in enumerate(self.tracks) for j, m in enumerate(measurements))
        used_t, used_m = set(), set()
        for d2, i, j in pairs:
            if d2 > GATE_CHI2 or i in used_t or j in used_m:
                continue
            self.tracks[i].update(measurements[j])
            used_t.add(i)
            used_m.add(j)
        for j, m in enumerate(measurements):
            if j not in used_m:
                self.tracks.append(AirTrack(next(self._ids), m, self.cfg))
        self.tracks = [tr for tr in self.tracks if t - tr.last_measured_t <= self.cfg.lost_after_s]
        return self.confirmed()

    def confirmed(self) -> list[AirTrack]:
        return [tr for tr in self.tracks if tr.confirmed]
