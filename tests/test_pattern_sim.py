"""A whole landing on the pattern pad: the real MAVSDK against the fake autopilot, the shipped
A-YOLOX model in onnxruntime on rendered frames, from 30 m."""

import numpy as np
import pytest

from companion.config import load_mission
from companion.landing.phases import Phase

from .conftest import REPO, fly
from .test_landing_sim import assert_no_setpoint_gap, report

pytestmark = pytest.mark.sim  # a pattern-pad landing flown in real time against the fake autopilot

PATTERN_MISSION = REPO / "missions" / "pattern.yaml"


def test_pattern_pad_landing_from_30m_in_calm_air():
    # The fastest descent the vehicle allows while high up: a shorter test, the same last metres.
    out = fly("pattern_calm", mission=load_mission(PATTERN_MISSION, ["descent.max_speed_m_s=2.0"]))
    report("pattern_calm", out)
    assert out.result.outcome is Phase.LANDED, out.result.reason
    phases = [t.phase for t in out.result.transitions]
    assert phases[:3] == [Phase.GPS_RETURN, Phase.ACQUIRE, Phase.ALIGN_YAW]
    # The pad was found on its outer pattern from the approach height (30 m).
    aligned_at = next(t.t for t in out.result.transitions if t.phase is Phase.ALIGN_YAW)
    traj = out.record.trajectory()  # same clock (monotonic) as the transitions
    height_then = -np.interp(aligned_at, traj[:, 0], traj[:, 3])
    assert height_then > 28.0
    rec = out.record
    assert out.landing_error_m <= 0.05
    assert abs(rec.touchdown["yaw_error_deg"]) < 3.0
    assert_no_setpoint_gap(out)
