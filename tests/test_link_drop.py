"""MAVLink outages in the middle of a landing, flown through MAVSDK against the fake autopilot:
the autopilot's offboard-loss failsafe holds and the companion resumes (or hands over) when the
link is back; a touchdown during an outage is final; a pilot's mode chosen meanwhile stands."""

import asyncio

import pytest

from companion.landing.phases import Phase
from sitl.record import MODE_COMMANDS
from sitl.run import simulate
from sitl.scenario import load_scenario

from .conftest import fly, load_mission_for

pytestmark = pytest.mark.sim  # link outages flown in real time against the fake autopilot



def report(name, out):
    r, rec = out.result, out.record
    print(f"\n{name}: outcome={r.outcome.value} ({r.reason}) error={out.landing_error_m} "
          f"phases={[t.phase.value for t in r.transitions]} modes={[(m[1], m[2]) for m in rec.mode_changes()]}")


@pytest.mark.parametrize("after_outage", ["resume"])  # fallback: tests/test_phases.py, without a simulator
def test_a_5s_link_drop_is_survived(after_outage):
    loaded = load_mission_for("link_drop", [f"link.after_outage={after_outage}", "fallback=hold"])
    out = fly("link_drop", mission=loaded)
    rec, r = out.record, out.result
    phases = [t.phase for t in r.transitions]
    modes = [(m[1], m[2]) for m in rec.mode_changes()]
    report(after_outage, out)
    assert any("link drop" in e for e in rec.events())
    assert Phase.LINK_LOST in phases
    assert ("HOLD", "failsafe") in modes  # the autopilot's own failsafe acted during the outage
    if after_outage == "resume":
        # Resumed on the autopilot's own report of its failsafe, not on the mode alone.
        assert any("Failsafe activated" in e for e in rec.events())
        assert r.outcome is Phase.LANDED and out.landing_error_m <= 0.10
        # OFFBOARD again, asked by the companion after the outage.
        assert [m for m in modes if m == ("OFFBOARD", "command")][1:]
    else:
        assert r.outcome is Phase.FALLBACK and rec.touchdown is None
        assert rec.mode_changes()[-1][1] == "HOLD"


@pytest.mark.parametrize("outage_s", [1.5, 4.0])  # shorter and longer than the time the pad estimate stays usable blind
def test_a_touchdown_during_a_short_outage_ends_the_landing(outage_s):
    scenario, path = load_scenario("touchdown_link_drop")
    drop = scenario.link_drops[0].model_copy(update={"duration_s": outage_s})
    scenario = scenario.model_copy(update={"link_drops": (drop,)})
    loaded = load_mission_for("touchdown_link_drop", ["link.after_outage=resume"])
    out = asyncio.run(simulate(loaded, scenario, path))
    rec, r = out.record, out.result
    report(f"touchdown, {outage_s} s outage", out)
    phases = [t.phase for t in r.transitions]
    drop_t = next(t for t, e in rec.raw["events"] if e.startswith("link drop"))
    assert Phase.LINK_LOST in phases and r.outcome is Phase.LANDED
    assert Phase.RETRY_CLIMB not in phases
    assert len([e for e in rec.events() if e.startswith("touchdown")]) == 1  # one touchdown, never airborne again
    # No setpoint after the outage climbs. The vehicle came down in the autopilot's failsafe HOLD,
    # where PX4's land detector never declares a landing (no descent is commanded): the only
    # mode the companion may ask for after the outage is LAND, once on the ground, so that the
    # autopilot declares it and disarms (it refuses a disarm before).
    late = [c for c in rec.commands() if c[0] > drop_t and c[1] in MODE_COMMANDS]
    assert all(c[1] == 21 for c in late) and all(c[0] > rec.touchdown["t"] for c in late)
    assert not [s for s in rec.setpoints() if s[0] > drop_t + outage_s and s[5] < -0.05]
    assert late and rec.mode_changes()[-1][1] == "LAND"
    assert out.landing_error_m < 0.10
    assert "by the companion's estimate" in r.transitions[-1].reason


def test_a_pilots_hold_during_an_outage_is_left_alone():
    out = fly("pilot_hold_link_drop")
    rec, r = out.record, out.result
    report("pilot HOLD during an outage", out)
    t_pilot = rec.time_of_mode("HOLD", cause="pilot")
    assert t_pilot is not None and rec.time_of_mode("HOLD", cause="failsafe") is None
    assert r.outcome is Phase.PILOT_OVERRIDE
    assert not [c for c in rec.commands() if c[0] > t_pilot and c[1] in MODE_COMMANDS]
    assert rec.mode_changes()[-1][1] == "HOLD" and rec.touchdown is None
