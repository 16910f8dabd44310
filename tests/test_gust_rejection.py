"""The gust observer: it takes out the push the autopilot's velocity loop leaves, not the loop's
own lag; and, closed around the fake autopilot's physics in a 5 m/s gusting wind, it brings the
last two metres of a landing closer to the pad."""

import math

import numpy as np
import pytest

from companion.config import DescentConfig, GustRejectionConfig, VehicleConfig
from companion.control.centering import CenteringController
from companion.control.gust import GustObserver
from sitl.physics import Multicopter, VehicleTruth, WindModel
from sitl.scenario import Airframe, Wind

STEP_S = 0.02  # the companion's 50 Hz setpoint rate


def test_the_loops_own_lag_is_not_taken_for_a_push():
    obs = GustObserver(response_s=0.4, filter_s=0.15, max_correction_m_s=1.0)
    v = np.zeros(2)
    for k in range(200):
        wanted = np.array([0.8, -0.4]) if (k // 50) % 2 else np.zeros(2)  # steps every second
        cmd = obs.correct(k * STEP_S, wanted, v, limit_m_s=5.0)
        v = v + STEP_S / 0.4 * (cmd - v)  # a vehicle that follows exactly as modelled
        assert np.linalg.norm(obs.push_ne) < 0.01


def test_a_steady_push_is_estimated_and_commanded_against_within_the_limit():
    obs = GustObserver(response_s=0.4, filter_s=0.15, max_correction_m_s=1.0)
    push = np.array([0.3, -0.2])
    model = np.zeros(2)
    # The model starts at the measured velocity, so a push already there at the start is learnt as
    # the model settles (a few response times), one that starts later within the filter's time.
    for k in range(120):  # 2.4 s
        cmd = obs.correct(k * STEP_S, np.zeros(2), model + push, limit_m_s=5.0)
        model = model + STEP_S / 0.4 * (cmd - model)
    assert obs.push_ne == pytest.approx(push, abs=0.01)
    assert cmd == pytest.approx(-push, abs=0.01)
    assert obs.correct(119 * STEP_S, np.zeros(2), model + push, limit_m_s=5.0) == pytest.approx(cmd)  # same tick again
    strong = GustObserver(response_s=0.4, filter_s=0.15, max_correction_m_s=0.5)
    for k in range(60):
        cmd = strong.correct(k * STEP_S, np.zeros(2), np.array([3.0, 0.0]), limit_m_s=5.0)
    assert np.linalg.norm(strong.push_ne) == pytest.approx(0.5)
    assert np.linalg.norm(strong.correct(2.0, np.array([4.8, 0.0]), np.array([3.0, 0.0]), limit_m_s=5.0)) <= 5.0 + 1e-9


def test_no_velocity_reading_or_a_pause_gives_no_correction():
    obs = GustObserver(response_s=0.4, filter_s=0.15, max_correction_m_s=1.0)
    for k in range(30):
        obs.correct(k * STEP_S, np.zeros(2), np.array([0.5, 0.0]), limit_m_s=5.0)
    assert np.linalg.norm(obs.push_ne) > 0.3
    wanted = np.array([0.2, 0.1])
    assert obs.correct(0.62, wanted, np.array([math.nan, math.nan]), limit_m_s=5.0) == pytest.approx(wanted)
    for k in range(30):
        obs.correct(1.0 + k * STEP_S, np.zeros(2), np.array([0.5, 0.0]), limit_m_s=5.0)
    # a phase that did not centre ran for a second: start afresh, not from the old push
    assert obs.correct(3.0, wanted, np.array([0.5, 0.0]), limit_m_s=5.0) == pytest.approx(wanted)


def _final_descent_error_m(seed: int, gust_rejection: bool) -> float:
    """The last 2 m over a fixed pad at the origin: wind 5 m/s from the west gusting (sigma 1 m/s,
    4 s), the fake autopilot's velocity loop and drag, the companion's controller at 50 Hz on
    positions 1 cm noisy; the phases' schedule: centred descent, then 0.8 m/s below 0.5 m."""
    rng = np.random.default_rng(seed)
    af = Airframe()
    wind = WindModel(Wind(speed_m_s=5.0, from_direction_deg=270, gust_sigma_m_s=1.0, gust_tau_s=4.0), rng)
    truth = VehicleTruth(pos=np.array([0.0, 0.0, -2.0 - af.gear_height_m]), on_ground=False)
    vehicle = Multicopter(af, truth)
    vehicle._integral[:2] = -af.drag_per_s * wind.mean[:2]  # its integrator already holds the mean wind
    ctl = CenteringController(DescentConfig(gust_rejection=GustRejectionConfig(enabled=gust_rejection)), VehicleConfig())
    dt, t, next_step, setpoint, committed = 0.005, 0.0, 0.0, np.zeros(3), False
    while not truth.on_ground and t < 30.0:
        vehicle.step(dt, setpoint, 0.0, None, wind.step(dt), truth.vel, True)
        t += dt
        if t >= next_step:
            next_step += STEP_S
            height = -truth.pos[2] - af.gear_height_m
            error = -truth.pos[:2] + rng.normal(0.0, 0.01, 2)
            vel_h = ctl.command(t, error, height, np.zeros(2), truth.vel.copy())
            centred = ctl.inside_cone(error, height)
            # run_state_center_descend's commit (with its drift check) and run_state_touchdown's pause
            drift = truth.vel[:2] * height / 0.8
            committed = committed or (height < 0.5 and centred and ctl.inside_cone(error - drift, height))
            if committed:
                vz = 0.0 if height > 0.08 and not centred else 0.8
            else:
                vz = ctl.descent_speed(height) if centred else 0.0
            setpoint = np.array([vel_h[0], vel_h[1], vz])
    assert truth.on_ground
    return float(np.linalg.norm(truth.pos[:2]))


def test_gust_rejection_brings_the_touchdown_closer_in_gusts():
    seeds = range(16)
    without = np.array([_final_descent_error_m(s, False) for s in seeds])
    with_ = np.array([_final_descent_error_m(s, True) for s in seeds])
    # (40 seeds, one-off: median 4.4 -> 2.1 cm, p95 7.8 -> 4.2 cm, worst 10.3 -> 4.7 cm)
    assert np.median(with_) < 0.7 * np.median(without)
    assert np.median(with_) < 0.03
    assert with_.max() < 0.75 * without.max()


def _final_descent_error_with_a_wrong_autopilot_velocity_m(seed: int, corrected: bool) -> float:
    """The last 2 m over a fixed pad at the origin in calm air, with the autopilot's velocity
    estimate off as PX4's was on SIH (Gauss-Markov, 0.2 m/s per axis, 5 s): its loop holds the
    wrong velocity to the setpoint. corrected: the controller adds that error, as measured from
    the autopilot's position (1 cm noisy, 30 Hz) and velocity. The pad is seen down to 0.3 m;
    below, the controller acts on the last error it saw."""
    from companion.estimation.vehicle_state import AutopilotVelocityError
    from sitl.physics import GaussMarkov

    rng = np.random.default_rng(seed)
    af = Airframe()
    error_model = GaussMarkov(0.2, 5.0, 2, rng)
    truth = VehicleTruth(pos=np.array([0.0, 0.0, -2.0 - af.gear_height_m]), on_ground=False)
    vehicle = Multicopter(af, truth)
    ctl = CenteringController(DescentConfig(), VehicleConfig())
    witness = AutopilotVelocityError()
    dt, t, next_step, next_telemetry, setpoint = 0.005, 0.0, 0.0, 0.0, np.zeros(3)
    seen, measured = np.zeros(2), np.zeros(3)
    while not truth.on_ground and t < 30.0:
        bias = np.array([*error_model.step(dt), 0.0])
        vehicle.step(dt, setpoint, 0.0, None, np.zeros(3), truth.vel + bias, True)
        t += dt
        if t >= next_telemetry:
            next_telemetry += 1 / 30
            measured = witness.update(t, truth.pos + rng.normal(0.0, 0.01, 3), truth.vel + bias)
        if t >= next_step:
            next_step += STEP_S
            height = -truth.pos[2] - af.gear_height_m
            if height > 0.3:
                seen = -truth.pos[:2] + rng.normal(0.0, 0.01, 2)
            offset = measured[:2] if corrected and np.all(np.isfinite(measured)) else np.zeros(2)
            vel_h = ctl.command(t, seen, height, np.zeros(2), truth.vel + bias, offset)
            # A steady descent (the drift, not the phases' waiting, is under test), 0.8 m/s below 0.5 m.
            vz = 0.8 if height < 0.5 else ctl.descent_speed(height)
            setpoint = np.array([vel_h[0], vel_h[1], vz])
    assert truth.on_ground
    return float(np.linalg.norm(truth.pos[:2]))


def test_an_autopilot_velocity_that_is_off_is_measured_from_its_position_and_added():
    """PX4 SIH drifted 0.3-0.5 m in its last half metre: its velocity loop held a velocity
    estimate 0.2 m/s off. Measured against the slope of the autopilot's position and added to the
    setpoint, that error no longer moves the vehicle."""
    seeds = range(16)
    left = np.array([_final_descent_error_with_a_wrong_autopilot_velocity_m(s, False) for s in seeds])
    corrected = np.array([_final_descent_error_with_a_wrong_autopilot_velocity_m(s, True) for s in seeds])
    print(f"\nmedian {np.median(left):.3f} -> {np.median(corrected):.3f} m, "
          f"worst {left.max():.3f} -> {corrected.max():.3f} m")
    # (2026-12-24: median 15.6 -> 6.1 cm, worst 62 -> 10 cm; what is left is the blind last 0.3 m
    # on a frozen error and the half-second window's lag)
    assert np.median(corrected) < 0.5 * np.median(left)
    assert np.median(corrected) < 0.08 and corrected.max() < 0.15
