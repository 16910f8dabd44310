"""The vehicle's own state from telemetry, kept as a short history.

Vision measurements are applied with the vehicle's pose at the frame's capture time, not at
the time they are processed, so camera and processing latency do not become control error.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

HISTORY_S = 2.0


@dataclass(frozen=True)
class Pose:
    t: float
    position_ned: np.ndarray
    roll: float
    pitch: float
    yaw: float


class TimeSeries:
    """Timestamped vectors with linear interpolation; old samples fall off."""

    def __init__(self, horizon_s: float = HISTORY_S):
        self.horizon = horizon_s
        self._t: deque[float] = deque()
        self._v: deque[np.ndarray] = deque()
        # Telemetry appends on the event loop; detection reads from a worker thread.
        self._lock = threading.Lock()

    def add(self, t: float, value) -> None:
        with self._lock:
            if self._t and t < self._t[-1]:
                return  # out of order: keep the series monotonic
            self._t.append(t)
            self._v.append(np.asarray(value, dtype=float))
            while self._t and self._t[0] < t - self.horizon:
                self._t.popleft()
                self._v.popleft()

    def __len__(self) -> int:
        return len(self._t)

    @property
    def latest(self) -> tuple[float, np.ndarray] | None:
        with self._lock:
            return (self._t[-1], self._v[-1]) if self._t else None

    def at(self, t: float) -> np.ndarray | None:
        with self._lock:
            if not self._t:
                return None
            ts = self._t
            if t >= ts[-1]:
                return self._v[-1]
            if t <= ts[0]:
                return self._v[0]
            i = int(np.searchsorted(np.fromiter(ts, float, len(ts)), t))
            t0, t1 = ts[i - 1], ts[i]
            v0, v1 = self._v[i - 1], self._v[i]
        a = (t - t0) / (t1 - t0) if t1 > t0 else 1.0
        return (1 - a) * v0 + a * v1


class SmoothedPosition:
    """The autopilot's position estimate with its fast wander taken out: its velocity
    integrated, pulled toward its position with a time constant of tau_s.

    PX4's EKF on GPS wandered 12-22 cm (median) and up to 0.7 m from the truth within seconds in
    SITL, while its velocity stayed smooth. The landing measures the pad relative to the
    vehicle, so what matters is that the frame does not jump between a frame and the setpoint
    that follows it; over minutes it still follows the autopilot's (the mission's pad and the
    GPS return are in that frame)."""

    MAX_GAP_S = 0.5  # a longer silence (an outage): start again from the autopilot's position

    def __init__(self, tau_s: float = 10.0):
        self.tau_s = tau_s
        self.value: np.ndarray | None = None
        self._t = 0.0
        self._vel = np.zeros(3)

    def update(self, t: float, position, velocity) -> np.ndarray:
        pos, vel = np.asarray(position, float), np.asarray(velocity, float)
        dt = t - self._t
        if self.value is None or not 0.0 <= dt <= self.MAX_GAP_S or not np.all(np.isfinite(self.value)):
            self.value = pos.copy()
        else:
            predicted = self.value + 0.5 * (self._vel + vel) * dt
            self.value = predicted + (pos - predicted) * min(dt / self.tau_s, 1.0)
        self._t, self._vel = t, vel
        return self.value.copy()


class AutopilotVelocityError:
    """How far off the autopilot's velocity estimate is: its mean over the last window_s less the
    slope of its position over the same window (the same window, so that neither lags the other
    in a manoeuvre). PX4's EKF2 on SIH reported a velocity 0.13-0.33 m/s off (rms per axis) for
    seconds, which its own loop holds to the setpoint, so the vehicle drifts by it; the slope of
    its position over 0.5 s was 0.05-0.09 m/s off: the position is the better witness of how the
    vehicle really moves."""

    def __init__(self, window_s: float = 0.5):
        self.window_s = window_s
        self._samples: deque[tuple[float, np.ndarray, np.ndarray]] = deque()

    def update(self, t: float, position, velocity) -> np.ndarray:
        """Add the autopilot's position and velocity (NED) at time t; the velocity's error (m/s),
        NaN until the window holds samples over half of it."""
        s = self._samples
        if s and (t < s[-1][0] or t - s[-1][0] > self.window_s):
            s.clear()  # a silence or a clock step: start again
        s.append((t, np.asarray(position, float), np.asarray(velocity, float)))
        while s[-1][0] - s[0][0] > self.window_s:
            s.popleft()
        if len(s) < 3 or s[-1][0] - s[0][0] < 0.5 * self.window_s:
            return np.full(3, math.nan)
        ts = np.array([x[0] for x in s])
        ps = np.array([x[1] for x in s])
        vs = np.array([x[2] for x in s])
        ts -= ts.mean()
        slope = (ts @ (ps - ps.mean(axis=0))) / float(ts @ ts)
        return vs.mean(axis=0) - slope


class StateHistory:
    def __init__(self, horizon_s: float = HISTORY_S):
        self.position = TimeSeries(horizon_s)
        self.attitude = TimeSeries(horizon_s)  # roll, pitch, unwrapped yaw
        self._last_yaw: float | None = None

    def add_position(self, t: float, ned) -> None:
        self.position.add(t, ned)

    def add_attitude(self, t: float, roll: float, pitch: float, yaw: float) -> None:
        if self._last_yaw is not None:
            # unwrap so interpolation across +-pi is right
            yaw = self._last_yaw + math.remainder(yaw - self._last_yaw, 2 * math.pi)
        self._last_yaw = yaw
        self.attitude.add(t, (roll, pitch, yaw))

    def ready(self) -> bool:
        return len(self.position) > 0 and len(self.attitude) > 0

    def pose_at(self, t: float) -> Pose | None:
        p, a = self.position.at(t), self.attitude.at(t)
        if p is None or a is None:
            return None
        return Pose(t, p, float(a[0]), float(a[1]), math.remainder(float(a[2]), 2 * math.pi))

    def latest_pose(self) -> Pose | None:
        lp = self.position.latest
        return None if lp is None else self.pose_at(lp[0])
