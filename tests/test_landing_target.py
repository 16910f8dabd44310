"""The autopilot-native mode: the companion streams LANDING_TARGET (pymavlink) and the fake
autopilot's precision landing flies, in PX4's and ArduPilot's conventions. The messages are
judged as the fake autopilot logged them on arrival."""

import math

import numpy as np
import pytest

from companion.landing.phases import Phase

from .conftest import fly, load_mission_for

pytestmark = pytest.mark.sim  # the autopilot's precision landing flown in real time against the fake autopilot

MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD = 1, 12
LANDING_TARGET_TYPE_VISION_FIDUCIAL = 2


@pytest.mark.parametrize("dialect", ["px4", "ardupilot"])
def test_autopilot_precision_landing_on_landing_target(dialect):
    loaded = load_mission_for("precland_above", [f"landing_target.dialect={dialect}"])
    out = fly("precland_above", mission=loaded)
    rec = out.record
    r = out.result
    msgs = rec.raw["landing_targets"]
    print(f"\n{dialect}: outcome={r.outcome.value} error={out.landing_error_m} m, {len(msgs)} LANDING_TARGET, "
          f"modes={[m[1] for m in rec.mode_changes()]}")
    assert r.outcome is Phase.LANDED
    assert out.landing_error_m <= 0.15
    # The autopilot flew it: precision-land mode, no velocity setpoint ever sent.
    modes = [m[1] for m in rec.mode_changes()]
    assert ("PRECLAND" if dialect == "px4" else "LAND") in modes and "OFFBOARD" not in modes
    assert not rec.setpoints()
    # Rate: 10 to 50 Hz while the autopilot was landing on them.
    times = np.array([m[0] for m in msgs])
    rate = (len(times) - 1) / (times[-1] - times[0])
    print(f"LANDING_TARGET rate {rate:.1f} Hz")
    assert 10.0 <= rate <= 50.0
    pad = np.array([*rec.raw["pad_ned"], 0.0])
    traj = rec.trajectory()
    for t, frame, valid, x, y, z, dist, ax, ay, q, kind, _usec, _comp in msgs[::10]:
        assert valid == 1 and kind == LANDING_TARGET_TYPE_VISION_FIDUCIAL
        assert math.isclose(np.linalg.norm(q), 1.0, abs_tol=1e-3)
        if dialect == "px4":
            # The pad in the autopilot's local frame (its estimate's frame: GPS error included).
            assert frame == MAV_FRAME_LOCAL_NED
            assert np.linalg.norm(np.array([x, y]) - pad[:2]) < 0.5 and abs(z - pad[2]) < 0.5
        else:
            # A body-frame line of sight: forward, right, down, its length, and the same as angles.
            assert frame == MAV_FRAME_BODY_FRD
            assert dist == pytest.approx(math.sqrt(x * x + y * y + z * z), rel=1e-3) and z > 0
            assert ax == pytest.approx(math.atan2(y, z), abs=1e-4) and ay == pytest.approx(math.atan2(-x, z), abs=1e-4)
            height = -traj[np.argmin(abs(traj[:, 0] - t)), 3]
            assert z == pytest.approx(height, abs=0.6)
