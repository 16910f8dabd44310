"""The landing-target estimate: where the pad is in the local NED frame, how it moves, how sure.

Each pad observation (camera frame) becomes a measurement in NED using the vehicle's pose at
the frame's capture time and the camera mount. A Kalman filter (filterpy) with state
[n, e, d, vn, ve] fuses them: for a moving pad (on a vehicle) constant velocity horizontally;
for a fixed one no velocity at all (it stays zero), a slow random walk instead; a random walk
vertically; measurement noise growing with range. The estimate is predicted
forward to the time it is asked for, so the controller acts on where the pad is now.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from ..config import CameraMount
from ..geometry import camera_rotation_in_body, rot_ned_from_body, yaw_of
from ..perception.pad import PadObservation
from .vehicle_state import Pose

# Measurement noise: sigma = base + per-metre * range (PnP error grows with distance).
MEAS_SIGMA_BASE_M = 0.01
MEAS_SIGMA_PER_M = 0.006
# Vertical random walk (absorbs baro / local-frame drift), m^2/s.
VERTICAL_NOISE_M2_S = 0.01
# A fixed pad's horizontal random walk (absorbs the local frame's drift against the ground: GPS,
# the autopilot's estimator), m^2/s: 2 cm in a second (the simulator's GPS drift needs a fifth of it).
FIXED_PAD_DRIFT_M2_S = 0.0004
INITIAL_VELOCITY_SIGMA_M_S = 0.5
# Measurements further than this many sigmas from the estimate are outliers; this many in a
# row mean the estimate itself is wrong and it restarts.
GATE_SIGMAS = 5.0
RESTART_AFTER_OUTLIERS = 4
CONSISTENCY_WINDOW = 20  # measurements behind TargetEstimate.consistency_nis
HEADING_SMOOTHING = 0.3
# The pad's velocity is used (fed forward, and to predict the pad while it is out of view) only
# once it stands out of its own noise: a static pad must not drift away on velocity noise.
VELOCITY_SIGNIFICANCE_SIGMAS = 3.0


@dataclass(frozen=True)
class PadMeasurement:
    t: float
    pad_ned: np.ndarray
    pad_heading: float | None  # None: not seen in this measurement
    height_above_pad_m: float
    sigma_m: float


@dataclass(frozen=True)
class TargetEstimate:
    position_ned: np.ndarray  # predicted to `t`
    velocity_ne: np.ndarray
    heading: float  # 0 until heading_known
    covariance: np.ndarray  # 5x5: n, e, d (m^2), vn, ve ((m/s)^2)
    t: float
    last_measurement_t: float
    measurements: int
    heading_known: bool = True
    # How well the recent measurements agree with the estimate: the median normalised innovation
    # (chi-square, 3 degrees of freedom: about 2.4 when consistent; NaN before there are any), and
    # how often the filter restarted because the pad jumped in the local frame.
    consistency_nis: float = math.nan
    restarts: int = 0

    @property
    def horizontal_sigma_m(self) -> float:
        return float(math.sqrt(max(self.covariance[0, 0], self.covariance[1, 1])))

    @property
    def velocity_sigma_m_s(self) -> float:
        return float(math.sqrt(max(self.covariance[3, 3], self.covariance[4, 4])))

    def age(self, now: float) -> float:
        return now - self.last_measurement_t


def measurement_from_observation(obs: PadObservation, pose: Pose, mount: CameraMount) -> PadMeasurement:
    r_nb = rot_ned_from_body(pose.roll, pose.pitch, pose.yaw)
    r_bc = camera_rotation_in_body(mount.yaw_deg)
    rel_body = r_bc @ obs.translation_cam_m + np.asarray(mount.offset_frd_m)
    rel_ned = r_nb @ rel_body
    heading = yaw_of(r_nb @ r_bc @ obs.rotation_cam_from_pad) if obs.heading_known else None
    sigma = (MEAS_SIGMA_BASE_M + MEAS_SIGMA_PER_M * obs.range_m) / max(obs.quality, 0.2)
    return PadMeasurement(obs.timestamp, pose.position_ned + rel_ned, heading, float(rel_ned[2]), sigma)


def _transition(dt: float) -> np.ndarray:
    f = np.eye(5)
    f[0, 3] = f[1, 4] = dt
    return f


class TargetEstimator:
    def __init__(self, acceleration_sigma_m_s2: float = 0.3, moving: bool = False) -> None:
        """moving: the pad may move (constant-velocity model); else it has no velocity."""
        self.accel_sigma = acceleration_sigma_m_s2
        self.moving = moving
        self._kf: KalmanFilter | None = None
        self._t = 0.0
        self._heading: float | None = None
        self._count = 0
        self._outliers = 0
        self._last_meas_t = -math.inf
        self._nis: collections.deque[float] = collections.deque(maxlen=CONSISTENCY_WINDOW)
        self._restarts = 0

    def _process_noise(self, dt: float) -> np.ndarray:
        q = np.zeros((5, 5))
        if dt <= 0:
            return q
        if self.moving:
            pair = Q_discrete_white_noise(dim=2, dt=dt, var=self.accel_sigma**2)
            for i, j in ((0, 3), (1, 4)):
                q[np.ix_([i, j], [i, j])] = pair
        else:
            q[0, 0] = q[1, 1] = FIXED_PAD_DRIFT_M2_S * dt
        q[2, 2] = VERTICAL_NOISE_M2_S * dt
        return q

    def _start(self, m: PadMeasurement) -> None:
        kf = KalmanFilter(dim_x=5, dim_z=3)
        kf.x = np.array([*m.pad_ned, 0.0, 0.0]).reshape(5, 1)
        kf.H = np.hstack([np.eye(3), np.zeros((3, 2))])
        velocity_sigma = INITIAL_VELOCITY_SIGMA_M_S if self.moving else 0.0  # a fixed pad's velocity stays zero
        kf.P = np.diag([*(np.full(3, max(m.sigma_m, 0.05) ** 2 * 4.0)), *(np.full(2, velocity_sigma**2))])
        self._kf = kf
        self._t = m.t
        if m.pad_heading is not None:  # a restart keeps a heading already seen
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
        dt = m.t - self._t
        if dt > 0:
            kf.predict(F=_transition(dt), Q=self._process_noise(dt))
            self._t = m.t
        kf.R = np.eye(3) * m.sigma_m**2
        z = m.pad_ned.reshape(3, 1)
        innovation = z - kf.H @ kf.x
        s = kf.H @ kf.P @ kf.H.T + kf.R
        d2 = (innovation.T @ np.linalg.solve(s, innovation)).item()
        self._nis.append(d2)  # rejected ones too: they are the disagreement
        if d2 > GATE_SIGMAS**2:
            self._outliers += 1
            if self._outliers >= RESTART_AFTER_OUTLIERS:
                self._restarts += 1
                self._start(m)
                return True
            return False
        self._outliers = 0
        kf.update(z)
        if m.pad_heading is not None:
            if self._heading is None:
                self._heading = m.pad_heading
            else:
                step = HEADING_SMOOTHING * math.remainder(m.pad_heading - self._heading, 2 * math.pi)
                self._heading = math.remainder(self._heading + step, 2 * math.pi)
        self._count += 1
        self._last_meas_t = max(self._last_meas_t, m.t)
        return True

    def estimate(self, now: float | None = None) -> TargetEstimate | None:
        """The estimate predicted to `now` (default: the last measurement's time)."""
        if self._kf is None:
            return None
        x, p = self._kf.x.reshape(5).copy(), self._kf.P
        v_sigma = math.sqrt(max(p[3, 3], p[4, 4]))
        if np.linalg.norm(x[3:5]) < VELOCITY_SIGNIFICANCE_SIGMAS * v_sigma:
            x[3:5] = 0.0
        t = self._t if now is None else max(now, self._t)
        dt = t - self._t
        if dt > 0:
            f = _transition(dt)
            x = f @ x
            p = f @ p @ f.T + self._process_noise(dt)
        heading = self._heading if self._heading is not None else 0.0
        nis = float(np.median(self._nis)) if self._nis else math.nan
        return TargetEstimate(x[:3].copy(), x[3:5].copy(), heading, p.copy(), t, self._last_meas_t, self._count,
                              self._heading is not None, nis, self._restarts)
