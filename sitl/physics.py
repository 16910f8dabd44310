"""Multicopter physics for the fake autopilot: truth state, wind, GPS error, ground contact.

The vehicle is a point mass with yaw. The autopilot's velocity loop (PI on its estimated
ground velocity, acceleration-limited) produces a commanded acceleration; air drag toward
the wind velocity disturbs it, so gusts push the vehicle until the loop catches up. Roll and
pitch follow from the commanded acceleration, as a real multicopter must tilt to accelerate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.geometry import wrap_pi

from .scenario import Airframe, Gps, Wind

GRAVITY_M_S2 = 9.80665
ATTITUDE_TAU_S = 0.08
YAW_GAIN_PER_S = 2.5
GROUND_CONTACT_SPEED_M_S = 0.05


class GaussMarkov:
    """First-order Gauss-Markov process per axis: stationary sigma, correlation time tau."""

    def __init__(self, sigma: float, tau: float, dims: int, rng: np.random.Generator):
        self.sigma, self.tau, self.rng = sigma, tau, rng
        self.value = rng.normal(0.0, sigma, dims) if sigma > 0 else np.zeros(dims)

    def step(self, dt: float) -> np.ndarray:
        if self.sigma > 0:
            a = math.exp(-dt / self.tau)
            self.value = a * self.value + math.sqrt(1 - a * a) * self.sigma * self.rng.normal(size=self.value.size)
        return self.value


class WindModel:
    def __init__(self, cfg: Wind, rng: np.random.Generator):
        # "from" direction, meteorological: wind from 270 blows toward the east.
        to = math.radians(cfg.from_direction_deg + 180.0)
        self.mean = cfg.speed_m_s * np.array([math.cos(to), math.sin(to), 0.0])
        self.gust = GaussMarkov(cfg.gust_sigma_m_s, cfg.gust_tau_s, 3, rng)

    def step(self, dt: float) -> np.ndarray:
        g = self.gust.step(dt)
        return self.mean + np.array([g[0], g[1], 0.3 * g[2]])


class SmoothWander:
    """Second-order Gauss-Markov process per axis (white noise through two equal first-order
    lags): stationary sigma, correlation R(s) = sigma^2 (1 + s/tau) exp(-s/tau). Smooth at short
    lags, as PX4's EKF position error on GPS is (fitted in sitl/px4: 1 cm over 0.1 s, 30 cm over 5 s)."""

    def __init__(self, sigma: np.ndarray, tau: np.ndarray, rng: np.random.Generator):
        self.sigma, self.tau = np.asarray(sigma, float), np.asarray(tau, float)
        self.value = np.zeros(self.sigma.size)
        self.rate = np.zeros(self.sigma.size)
        self._x1 = rng.normal(0.0, 1.0, self.sigma.size) * self.sigma * math.sqrt(2.0)
        self._x2 = rng.normal(0.0, 1.0, self.sigma.size) * self.sigma
        self.rng = rng

    def step(self, dt: float) -> np.ndarray:
        if not np.any(self.sigma > 0):
            return self.value
        a = np.exp(-dt / self.tau)
        # first stage: GM with sigma*sqrt(2), so that the second stage has sigma
        self._x1 = a * self._x1 + np.sqrt(1 - a * a) * self.sigma * math.sqrt(2.0) * self.rng.normal(size=self.sigma.size)
        self._x2 = a * self._x2 + (1 - a) * self._x1
        self.value = self._x2
        # Its rate: the estimator's velocity error that goes with it (an EKF's position drifts at
        # the rate its velocity is wrong), sigma/tau per axis.
        self.rate = (self._x1 - self._x2) / self.tau
        return self.value


class GpsErrorModel:
    """Error of the autopilot's position estimate: constant bias + slow drift + the estimator's
    smooth wander + white noise; and of its velocity and tilt."""

    def __init__(self, cfg: Gps, rng: np.random.Generator):
        self.bias = np.array([cfg.bias_north_m, cfg.bias_east_m, cfg.bias_down_m])
        self.drift = GaussMarkov(cfg.drift_sigma_m, cfg.drift_tau_s, 3, rng)
        self.wander = SmoothWander([cfg.wander_sigma_m, cfg.wander_sigma_m, cfg.wander_sigma_down_m],
                                   [cfg.wander_tau_s, cfg.wander_tau_s, cfg.wander_tau_down_s], rng)
        self.velocity_bias = GaussMarkov(cfg.velocity_error_sigma_m_s, cfg.velocity_error_tau_s, 2, rng)
        self.velocity_bias_down = GaussMarkov(cfg.velocity_error_sigma_down_m_s, cfg.velocity_error_tau_down_s, 1, rng)
        self.noise = cfg.noise_m
        self.rng = rng
        self.value = self.bias.copy()
        self.tilt = GaussMarkov(cfg.tilt_error_sigma_mrad * 1e-3, cfg.tilt_error_tau_s, 2, rng)

    def step(self, dt: float) -> np.ndarray:
        self.value = self.bias + self.drift.step(dt) + self.wander.step(dt) + self.rng.normal(0.0, self.noise, 3)
        self.velocity_bias.step(dt)
        self.velocity_bias_down.step(dt)
        self.tilt.step(dt)
        return self.value

    @property
    def tilt_error(self) -> np.ndarray:
        """The estimate's roll and pitch error (rad)."""
        return self.tilt.value

    @property
    def velocity_error(self) -> np.ndarray:
        """The estimate's velocity error: the wander's rate (bias, slow drift and noise have none
        to speak of) and the velocity's own error, which is not the rate of any position error."""
        return self.wander.rate + np.concatenate([self.velocity_bias.value, self.velocity_bias_down.value])


@dataclass
class VehicleTruth:
    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))  # NED, z=0 is the ground
    vel: np.ndarray = field(default_factory=lambda: np.zeros(3))
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    yaw_rate: float = 0.0
    on_ground: bool = True


class Multicopter:
    def __init__(self, airframe: Airframe, truth: VehicleTruth):
        self.af = airframe
        self.s = truth
        self._integral = np.zeros(3)
        self.accel_cmd = np.zeros(3)

    def reset_integrator(self) -> None:
        self._integral[:] = 0.0

    def step(self, dt: float, vel_sp: np.ndarray, yaw_sp: float | None, yaw_rate_sp: float | None,
             wind: np.ndarray, vel_est: np.ndarray, motors_on: bool) -> None:
        s, af = self.s, self.af
        if not motors_on:
            s.vel[:] = 0.0 if s.on_ground else s.vel + np.array([0, 0, GRAVITY_M_S2 * dt])
            self.reset_integrator()
            self._integrate(dt)
            return
        vel_sp = np.array(vel_sp, dtype=float)
        h = vel_sp[:2]
        speed = np.linalg.norm(h)
        if speed > af.max_horizontal_speed_m_s:
            vel_sp[:2] = h * af.max_horizontal_speed_m_s / speed
        err = vel_sp - vel_est
        if not s.on_ground:
            self._integral += af.velocity_integral_per_s2 * err * dt
            np.clip(self._integral, -4.0, 4.0, out=self._integral)
        acc = np.array([af.velocity_gain_per_s, af.velocity_gain_per_s, af.vertical_velocity_gain_per_s]) * err + self._integral
        ah = acc[:2]
        n = np.linalg.norm(ah)
        if n > af.max_horizontal_accel_m_s2:
            acc[:2] = ah * af.max_horizontal_accel_m_s2 / n
        acc[2] = float(np.clip(acc[2], -af.max_up_accel_m_s2, af.max_down_accel_m_s2))
        self.accel_cmd = acc
        drag = af.drag_per_s * (wind - s.vel)
        total = acc + drag
        if s.on_ground:
            # Sitting on the ground: only a climb command lifts it off.
            if vel_sp[2] < -0.2 and acc[2] < 0:
                s.on_ground = False
                s.vel = np.array([0.0, 0.0, acc[2] * dt])
            else:
                s.vel[:] = 0.0
        else:
            s.vel = s.vel + total * dt
        # yaw
        max_rate = math.radians(af.max_yaw_rate_deg_s)
        if yaw_sp is not None:
            rate = YAW_GAIN_PER_S * wrap_pi(yaw_sp - s.yaw)
        else:
            rate = yaw_rate_sp or 0.0
        s.yaw_rate = float(np.clip(rate, -max_rate, max_rate)) if not s.on_ground else 0.0
        s.yaw = wrap_pi(s.yaw + s.yaw_rate * dt)
        # tilt from the commanded horizontal acceleration, in the body's heading frame
        cy, sy = math.cos(s.yaw), math.sin(s.yaw)
        a_fwd = cy * acc[0] + sy * acc[1]
        a_right = -sy * acc[0] + cy * acc[1]
        if s.on_ground:
            a_fwd = a_right = 0.0
        k = min(dt / ATTITUDE_TAU_S, 1.0)
        s.pitch += k * (-math.atan2(a_fwd, GRAVITY_M_S2) - s.pitch)
        s.roll += k * (math.atan2(a_right, GRAVITY_M_S2) - s.roll)
        self._integrate(dt)

    def _integrate(self, dt: float) -> None:
        s = self.s
        if s.on_ground:
            return
        s.pos = s.pos + s.vel * dt
        ground_z = -self.af.gear_height_m
        if s.pos[2] >= ground_z:
            s.pos[2] = ground_z
            s.vel[:] = 0.0
            s.roll = s.pitch = 0.0
            s.on_ground = True
            self.reset_integrator()
