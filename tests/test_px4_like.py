"""A whole landing against the fake autopilot behaving as PX4 v1.16 SIH SITL did (scenario
px4_sitl: an EKF position that wanders 0.2 m within seconds, a velocity 0.2 m/s off for seconds
that the autopilot's loop holds, roll and pitch 25 mrad off, a clock 1 % slow, a 1 Hz heartbeat, PX4's land detector). PX4 must declare the landing itself:
the companion has to press down until it does, on a height estimate it cannot trust."""

import pytest

from companion.landing.phases import Phase

from .conftest import fly

pytestmark = pytest.mark.sim  # a whole landing flown in real time against the fake autopilot


def test_a_landing_that_px4s_land_detector_declares():
    out = fly("px4_sitl", overrides=["descent.speed_gain_per_s=0.5"])
    rec, r = out.record, out.result
    print(f"\npx4_sitl: outcome={r.outcome.value} ({r.reason}) error={out.landing_error_m} m "
          f"phases={[t.phase.value for t in r.transitions]}")
    assert r.outcome is Phase.LANDED, r.reason
    # Declared by the autopilot's own land detector, not by the companion's guess.
    assert "landing detected" in rec.events()
    assert "the autopilot reports the vehicle on the ground" in r.transitions[-1].reason
    assert len([e for e in rec.events() if e.startswith("touchdown")]) == 1
    # Below the detector's floor the pad is followed by its print's image motion, not flown blind.
    assert r.perception.get("pad_followed", 0) >= 3, r.perception
    # The autopilot's roll and pitch are 25 mrad off (as PX4's were): the camera's tilt is measured
    # on the pad and taken out, from the pad's corners spanning 300 px (about 5 m) down.
    assert r.perception.get("camera_tilt_updates", 0) >= 20, r.perception
    # On the pad, not yet within the 5 cm aimed at: below ~0.35-0.5 m the camera (10 cm ahead of
    # the centre) loses the pad, and the autopilot's position, which wanders 0.2 m within seconds,
    # moves the vehicle unseen there. 3.3-24.3 cm over 26 runs here (median 8, 2 over 20 cm;
    # 2026-12-24, 2-core EPYC); 5.3-21 cm on PX4 SITL itself. On the 1.2 m pad: within 0.3 m.
    assert out.landing_error_m <= 0.30
