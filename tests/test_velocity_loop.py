"""The autopilot's velocity loop, identified in flight (recorded in the flight record; the gust
observer's model if descent.gust_rejection.identify_loop). PX4 v1.16 SIH followed its setpoints
in 0.9-1.3 s as fitted in flight (acceleration 1.0/s x (setpoint - its velocity), drag 0.25/s,
against SIH's truth), our fake autopilot in about 0.35 s."""

import math

import numpy as np
import pytest

from companion.estimation.velocity_loop import VelocityLoopIdentifier

STEP_S = 0.02  # the companion's 50 Hz setpoint rate


def _fly_setpoints(tau_s: float, seconds: float, rng, noise_m_s: float = 0.02, follows: bool = True):
    ident = VelocityLoopIdentifier(prior_s=0.4)
    v = np.zeros(2)
    sp = np.zeros(2)
    for k in range(int(seconds / STEP_S)):
        t = k * STEP_S
        if k % 40 == 0:  # a new centring command every 0.8 s
            sp = rng.normal(0.0, 0.4, 2)
        ident.add(t, sp, v + rng.normal(0.0, noise_m_s, 2))
        if follows:
            v = v + (1.0 - math.exp(-STEP_S / tau_s)) * (sp - v)
    return ident


@pytest.mark.parametrize("tau_s", [0.3, 0.8, 1.2])
def test_the_loops_time_constant_is_identified_from_the_setpoints_and_the_velocity(tau_s):
    ident = _fly_setpoints(tau_s, 20.0, np.random.default_rng(1))
    assert ident.identified
    assert ident.time_constant_s == pytest.approx(tau_s, rel=0.15)


def test_without_manoeuvres_or_a_vehicle_that_follows_the_prior_stays():
    rng = np.random.default_rng(2)
    hover = VelocityLoopIdentifier(prior_s=0.4)
    for k in range(1000):
        hover.add(k * STEP_S, np.zeros(2), rng.normal(0.0, 0.05, 2))
    assert not hover.identified and hover.time_constant_s == 0.4
    # On the ground, or held by a pilot: the setpoints move, the vehicle does not.
    stuck = _fly_setpoints(0.5, 20.0, rng, follows=False)
    assert not stuck.identified and stuck.time_constant_s == 0.4
