"""The landing-target estimate: where the pad is in the landing's NED frame, how it moves, how sure.

Each pad observation (camera frame) becomes a measurement in NED using the vehicle's pose at
the frame's capture time and the camera mount. A Kalman filter (filterpy) with state
[n, e, d, vn, ve, vd] fuses them, with measurement noise growing with range. The estimate is
predicted forward to the time it is asked for, so the controller acts on where the pad is now.

Even a fixed pad moves in the landing's frame: that frame is the autopilot's position
estimate, which between its GPS corrections follows the autopilot's velocity, and that
velocity is off (PX4 EKF2 on SIH: 0.13-0.32 m/s per horizontal axis for seconds, 0.19 m/s
down). The autopilot's velocity loop holds the wrong velocity, so the vehicle really moves by
that error while "holding still", and the pad seems to move the other way. The velocity state
is that apparent motion, a first-order Gauss-Markov process (sigma, correlation time); below
the height where the pad leaves the view it carries the estimate on, as the drift goes on. A
moving pad (on a vehicle) adds its own constant-velocity motion on top.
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
# A fixed pad's horizontal random walk on top (the frame's jumps at GPS corrections), m^2/s: 2 cm
# in a second.
FIXED_PAD_DRIFT_M2_S = 0.0004
INITIAL_VELOCITY_SIGMA_M_S = 0.5  # a moving pad's, on top of the frame's drift
# Measurements further than this many sigmas from the estimate are outliers; this many in a
# row mean the estimate itself is wrong and it restarts.
GATE_SIGMAS = 5.0
RESTART_AFTER_OUTLIERS = 4
CONSISTENCY_WINDOW = 20  # measurements behind TargetEstimate.consistency_nis
HEADING_SMOOTHING = 0.3
# A moving pad's velocity is used (fed forward, and to predict the pad while it is out of view)
# only once it stands out of its own noise, so that a pad set to moving but standing still does not
# drift away on velocity noise. The frame's drift is not gated: it fades by itself, and zeroing it
# while it is 0.1-0.3 m/s (PX4) is the larger error.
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
    covariance: np.ndarray  # 6x6: n, e, d (m^2), vn, ve, vd ((m/s)^2)
    t: float
    last_measurement_t: float
    measurements: int
    heading_known: bool = True
    # How well the recent measurements agree with the estimate: the median normalised innovation
    # (chi-square, 3 degrees of freedom: about 2.4 when consistent; NaN before there are any), and
    # how often the filter restarted because the pad jumped in the local frame.
    consistency_nis: float = math.nan
    restarts: int = 0
    velocity_down_m_s: float = 0.0  # the apparent vertical motion: what the height changes by out of view

    @property
    def horizontal_sigma_m(self) -> float:
        return float(math.sqrt(max(self.covariance[0, 0], self.covariance[1, 1])))

    @property
    def velocity_sigma_m_s(self) -> float:
        return float(math.sqrt(max(self.covariance[3, 3], self.covariance[4, 4])))

    def age(self, now: float) -> float:
        return now - self.last_measurement_t


def measurement_from_observation(obs: PadObservation, pose: Pose, mount: CameraMount,
                                 r_nb: np.ndarray | None = None) -> PadMeasurement:
    """r_nb: the body-to-NED rotation to use (the attitude corrected by the camera's measured
    tilt); the pose's own attitude if None."""
    if r_nb is None:
        r_nb = rot_ned_from_body(pose.roll, pose.pitch, pose.yaw)
    r_bc = camera_rotation_in_body(mount.yaw_deg)
    rel_body = r_bc @ obs.translation_cam_m + np.asarray(mount.offset_frd_m)
    rel_ned = r_nb @ rel_body
    heading = yaw_of(r_nb @ r_bc @ obs.rotation_cam_from_pad) if obs.heading_known else None
    sigma = (MEAS_SIGMA_BASE_M + MEAS_SIGMA_PER_M * obs.range_m) / max(obs.quality, 0.2)
    return PadMeasurement(obs.timestamp, pose.position_ned + rel_ned, heading, float(rel_ned[2]), sigma)


class TargetEstimator:
    def __init__(self, acceleration_sigma_m_s2: float = 0.3, moving: bool = False,
                 frame_velocity_sigma_m_s: tuple[float, float] = (0.0, 0.0),
                 frame_velocity_time_s: tuple[float, float] = (5.0, 6.0)) -> None:
        """moving: the pad may move (constant-velocity model with this acceleration noise);
        frame_velocity_sigma_m_s, frame_velocity_time_s: the landing frame's apparent motion
        (horizontal, down), the autopilot's velocity error; zero sigma: the pad stands still in
        the frame (a fixed pad then has no velocity, down to a random walk)."""
        self.accel_sigma = acceleration_sigma_m_s2
        self.moving = moving
        self.frame_sigma = np.array([frame_velocity_sigma_m_s[0]] * 2 + [frame_velocity_sigma_m_s[1]], float)
        self.frame_tau = np.array([frame_velocity_time_s[0]] * 2 + [frame_velocity_time_s[1]], float)
        self._kf: KalmanFilter | None = None
        self._t = 0.0
        self._heading: float | None = None
        self._count = 0
        self._outliers = 0
        self._last_meas_t = -math.inf
        self._nis: collections.deque[float] = collections.deque(maxlen=CONSISTENCY_WINDOW)
        self._restarts = 0

    def _transition(self, dt: float) -> np.ndarray:
        f = np.eye(6)
        for i in range(3):
            if self.moving and i < 2:
                f[i, i + 3] = dt  # a moving pad keeps its velocity
            elif self.frame_sigma[i] > 0:
                # The frame's drift fades with its correlation time (a Gauss-Markov velocity's
                # mean, integrated).
                a = math.exp(-dt / self.frame_tau[i])
                f[i, i + 3] = self.frame_tau[i] * (1.0 - a)
                f[i + 3, i + 3] = a
        return f

    def _process_noise(self, dt: float) -> np.ndarray:
        q = np.zeros((6, 6))
        if dt <= 0:
            return q
        for i in range(3):
            if self.moving and i < 2:
                q[np.ix_([i, i + 3], [i, i + 3])] += Q_discrete_white_noise(dim=2, dt=dt, var=self.accel_sigma**2)
            elif self.frame_sigma[i] > 0:
                # The velocity noise entering over the step, and what it does to the position meanwhile.
                qv = self.frame_sigma[i] ** 2 * (1.0 - math.exp(-2.0 * dt / self.frame_tau[i]))
                q[i + 3, i + 3] += qv
                q[i, i + 3] += qv * dt / 2
                q[i + 3, i] += qv * dt / 2
                q[i, i] += qv * dt * dt / 3
        if not self.moving:
            q[0, 0] += FIXED_PAD_DRIFT_M2_S * dt
            q[1, 1] += FIXED_PAD_DRIFT_M2_S * dt
        q[2, 2] += VERTICAL_NOISE_M2_S * dt
        return q

    def _predict_to(self, t: float) -> None:
        """The filter's state moved on to t (not back: a late measurement is fused where it is)."""
        if t > self._t:
            self._kf.predict(F=self._transition(t - self._t), Q=self._process_noise(t - self._t))
            self._t = t

    def _start(self, m: PadMeasurement) -> None:
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x = np.array([*m.pad_ned, 0.0, 0.0, 0.0]).reshape(6, 1)
        kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        velocity_var = self.frame_sigma**2  # zero (and so it stays) for a still frame and a fixed pad
        if self.moving:
            velocity_var[:2] += INITIAL_VELOCITY_SIGMA_M_S**2
        kf.P = np.diag([*(np.full(3, max(m.sigma_m, 0.05) ** 2 * 4.0)), *velocity_var])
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
        self._predict_to(m.t)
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

    def add_height(self, t: float, pad_down_m: float, sigma_m: float) -> bool:
        """Fuse the pad's level alone (a downward rangefinder over the pad while the camera cannot
        see it: the last half metre); False if there is no estimate to fuse it into, or the
        reading disagrees with the estimate (something under the rangefinder)."""
        kf = self._kf
        if kf is None or t < self._t:
            return False
        self._predict_to(t)
        h = np.zeros((1, 6))
        h[0, 2] = 1.0
        r = np.array([[sigma_m**2]])
        innovation = pad_down_m - float(kf.x[2, 0])
        if innovation**2 > GATE_SIGMAS**2 * float((h @ kf.P @ h.T + r)[0, 0]):
            return False
        kf.update(np.array([[pad_down_m]]), R=r, H=h)
        return True

    def estimate(self, now: float | None = None) -> TargetEstimate | None:
        """The estimate predicted to `now` (default: the last measurement's time)."""
        if self._kf is None:
            return None
        x, p = self._kf.x.reshape(6).copy(), self._kf.P
        v_sigma = math.sqrt(max(p[3, 3], p[4, 4]))
        if self.moving and np.linalg.norm(x[3:5]) < VELOCITY_SIGNIFICANCE_SIGMAS * v_sigma:
            x[3:5] = 0.0
        t = self._t if now is None else max(now, self._t)
        dt = t - self._t
        if dt > 0:
            f = self._transition(dt)
            x = f @ x
            p = f @ p @ f.T + self._process_noise(dt)
        heading = self._heading if self._heading is not None else 0.0
        nis = float(np.median(self._nis)) if self._nis else math.nan
        return TargetEstimate(x[:3].copy(), x[3:5].copy(), heading, p.copy(), t, self._last_meas_t, self._count,
                              self._heading is not None, nis, self._restarts, float(x[5]))
