"""Gust rejection: the horizontal push the autopilot's velocity loop has not taken out yet.

The companion commands velocities; the autopilot's loop follows them with a lag and, in a gust,
with an error that its integrator removes only over seconds. Below half a metre the landing
has well under a second left, so that error is what decides where the legs touch. The observer
runs a first-order model of the autopilot's loop (time constant `velocity_response_s`) on the
setpoints sent, takes the measured velocity minus the model's as the push, low-passes it, and
the controller commands against it: a disturbance observer on the autopilot's velocity loop.
The model takes the loop's lag out, so a setpoint change is not taken for a push.

The measured velocity is the autopilot's own estimate, which its loop holds to the setpoint:
what that estimate gets wrong (PX4 SIH: 0.1-0.3 m/s for seconds) the observer cannot see; the
controller adds it apart (Telemetry.velocity_error_ned, from the slope of the position).
"""

from __future__ import annotations

import numpy as np

MAX_GAP_S = 0.5  # a longer pause between steps (another phase ran) starts the estimate afresh


def limit_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """v, scaled down to length limit if it is longer."""
    norm = float(np.linalg.norm(v))
    return v * (limit / norm) if norm > limit else v


class GustObserver:
    def __init__(self, response_s: float, filter_s: float, max_correction_m_s: float):
        self.response_s = response_s
        self.filter_s = filter_s
        self.max_correction_m_s = max_correction_m_s
        self.reset()

    def reset(self) -> None:
        self.push_ne = np.zeros(2)  # measured minus modelled horizontal velocity, filtered (m/s)
        self._model_ne: np.ndarray | None = None
        self._last_command = np.zeros(2)
        self._last_t: float | None = None

    def correct(self, t: float, setpoint_ne: np.ndarray, velocity_ne: np.ndarray, limit_m_s: float) -> np.ndarray:
        """The setpoint to send: the wanted one less the estimated push, no faster than limit_m_s.
        velocity_ne: the vehicle's measured horizontal velocity now."""
        v = np.asarray(velocity_ne, float)[:2]
        dt = None if self._last_t is None else t - self._last_t
        if not np.all(np.isfinite(v)):  # no velocity reading (yet): nothing to correct with
            self.reset()
            return limit_norm(np.asarray(setpoint_ne, float)[:2], limit_m_s)
        if dt is not None and dt <= 0.0:  # a second call in the same tick: the same correction
            return limit_norm(np.asarray(setpoint_ne, float)[:2] - self.push_ne, limit_m_s)
        if dt is None or dt > MAX_GAP_S or self._model_ne is None:
            self.push_ne = np.zeros(2)
            self._model_ne = v.copy()
        else:
            self._model_ne += min(dt / self.response_s, 1.0) * (self._last_command - self._model_ne)
            self.push_ne += min(dt / self.filter_s, 1.0) * ((v - self._model_ne) - self.push_ne)
            norm = float(np.linalg.norm(self.push_ne))
            if norm > self.max_correction_m_s:
                self.push_ne *= self.max_correction_m_s / norm
        command = limit_norm(np.asarray(setpoint_ne, float)[:2] - self.push_ne, limit_m_s)
        self._last_command = command.copy()
        self._last_t = t
        return command
