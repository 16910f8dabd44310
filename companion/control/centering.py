"""Setpoints for each kind of motion the phases need: go to a point, centre over the pad
while descending inside a cone that narrows with height, and the final descent."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import DescentConfig, VehicleConfig
from .gust import GustObserver, limit_norm
from .pid import Pid

GOTO_GAIN_PER_S = 0.8
HORIZONTAL_SPEED_PER_M_HEIGHT = 0.4  # near the pad, slower lateral moves
MIN_CENTRING_SPEED_M_S = 0.4
# The autopilot's velocity error is added to the setpoint up to this (PX4 SIH: 0.13-0.33 m/s rms
# per axis; more than this is a failing estimator, not one to follow).
MAX_VELOCITY_ERROR_CORRECTION_M_S = 0.8


@dataclass(frozen=True)
class VelocitySetpoint:
    north_m_s: float
    east_m_s: float
    down_m_s: float
    yaw_deg: float

    @property
    def is_zero(self) -> bool:
        return self.north_m_s == 0 and self.east_m_s == 0 and self.down_m_s == 0


def goto_velocity(position: np.ndarray, target: np.ndarray, max_speed: float, max_vertical: float) -> np.ndarray:
    """Proportional approach to a NED point, speed-limited horizontally and vertically."""
    v = GOTO_GAIN_PER_S * (np.asarray(target, float) - np.asarray(position, float))
    h = np.linalg.norm(v[:2])
    if h > max_speed:
        v[:2] *= max_speed / h
    v[2] = float(np.clip(v[2], -max_vertical, max_vertical))
    return v


class CenteringController:
    def __init__(self, cfg: DescentConfig, vehicle: VehicleConfig):
        self.cfg = cfg
        self.vehicle = vehicle
        p = cfg.pid
        self.pid = Pid(p.kp, p.ki, p.kd, p.integral_limit, cfg.max_horizontal_speed_m_s)
        g = cfg.gust_rejection
        self.gust = GustObserver(vehicle.velocity_response_s, g.filter_s, g.max_correction_m_s) if g.enabled else None

    def reset(self) -> None:
        self.pid.reset()
        if self.gust is not None:
            self.gust.reset()

    def cone_radius(self, height_m: float) -> float:
        return self.cfg.cone_radius_at_pad_m + self.cfg.cone_slope * max(height_m, 0.0)

    def descent_speed(self, height_m: float) -> float:
        c = self.cfg
        return float(np.clip(c.speed_gain_per_s * height_m, c.min_speed_m_s, min(c.max_speed_m_s, self.vehicle.max_descent_speed_m_s)))

    def horizontal(self, t: float, error_ne: np.ndarray, height_m: float) -> np.ndarray:
        self.pid.output_limit = min(
            self.cfg.max_horizontal_speed_m_s,
            self.vehicle.max_horizontal_speed_m_s,
            max(MIN_CENTRING_SPEED_M_S, HORIZONTAL_SPEED_PER_M_HEIGHT * height_m),
        )
        return self.pid.step(t, error_ne)

    def command(self, t: float, error_ne: np.ndarray, height_m: float, pad_velocity_ne: np.ndarray,
                vehicle_velocity_ne: np.ndarray, velocity_error_ne=(0.0, 0.0)) -> np.ndarray:
        """Horizontal velocity setpoint over the pad: the pad's own velocity fed forward, the PID on
        the error, less the gust push the autopilot has not taken out, plus the error of the
        autopilot's velocity (its loop holds the setpoint against that velocity, so the vehicle
        would move at the setpoint less the error).
        vehicle_velocity_ne: the autopilot's velocity estimate."""
        offset = limit_norm(np.asarray(velocity_error_ne, float)[:2], MAX_VELOCITY_ERROR_CORRECTION_M_S)
        # The offset goes in before the gust observer: it models the loop on the setpoint sent.
        wanted = np.asarray(pad_velocity_ne, float) + self.horizontal(t, error_ne, height_m) + offset
        limit = self.vehicle.max_horizontal_speed_m_s
        if self.gust is not None:
            return self.gust.correct(t, wanted, vehicle_velocity_ne, limit)
        return limit_norm(wanted, limit)

    def inside_cone(self, error_ne: np.ndarray, height_m: float) -> bool:
        return float(np.linalg.norm(error_ne)) <= self.cone_radius(height_m)
