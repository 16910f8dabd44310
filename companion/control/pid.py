"""PID of the A-YOLOX paper's Eq. 4, u(k) = Kp e(k) + Ki sum(e) dt + Kd (e(k) - e(k-1)) / dt,
with the integral clamped (anti-windup), integration frozen while the output saturates, and
the output limited."""

from __future__ import annotations

import math

import numpy as np

DERIVATIVE_FILTER_TAU_S = 0.1


class Pid:
    """Vector PID: one independent loop per axis, a common output limit on the vector norm."""

    def __init__(self, kp: float, ki: float, kd: float, integral_limit: float, output_limit: float, dims: int = 2):
        self.kp, self.ki, self.kd = kp, ki, kd
        self.integral_limit = integral_limit
        self.output_limit = output_limit
        self.dims = dims
        self.reset()

    def reset(self) -> None:
        self.integral = np.zeros(self.dims)
        self._last_error: np.ndarray | None = None
        self._deriv = np.zeros(self.dims)
        self._last_t: float | None = None
        self.saturated = False

    def step(self, t: float, error) -> np.ndarray:
        e = np.asarray(error, dtype=float)
        dt = 0.0 if self._last_t is None else max(t - self._last_t, 0.0)
        self._last_t = t
        if self._last_error is not None and dt > 0:
            raw = (e - self._last_error) / dt
            a = dt / (DERIVATIVE_FILTER_TAU_S + dt)
            self._deriv += a * (raw - self._deriv)
        self._last_error = e
        if dt > 0 and not self.saturated:
            self.integral = np.clip(self.integral + self.ki * e * dt, -self.integral_limit, self.integral_limit)
        u = self.kp * e + self.integral + self.kd * self._deriv
        norm = float(np.linalg.norm(u))
        limit = self.output_limit
        self.saturated = norm > limit
        if self.saturated and norm > 0 and math.isfinite(norm):
            u = u * (limit / norm)
        return u
