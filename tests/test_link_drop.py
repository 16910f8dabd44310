"""A 5 s MAVLink outage in the middle of a landing: the autopilot's offboard-loss failsafe holds;
when the link is back the companion resumes (or hands over to its fallback), per mission."""

import pytest

from companion.landing.phases import Phase

from .conftest import fly, load_mission_for


@pytest.mark.parametrize("after_outage", ["resume"])  # fallback: tests/test_phases.py, without a simulator
def test_a_5s_link_drop_is_survived(after_outage):
    loaded = load_mission_for("link_drop", [f"link.after_outage={after_outage}", "fallback=hold"])
    out = fly("link_drop", mission=loaded)
    rec, r = out.record, out.result
    phases = [t.phase for t in r.transitions]
    modes = [(m[1], m[2]) for m in rec.mode_changes()]
    print(f"\n{after_outage}: outcome={r.outcome.value} error={out.landing_error_m} phases={[p.value for p in phases]} "
          f"modes={modes}")
    assert any("link drop" in e for e in rec.events())
    assert Phase.LINK_LOST in phases
    assert ("HOLD", "failsafe") in modes  # the autopilot's own failsafe acted during the outage
    if after_outage == "resume":
        assert r.outcome is Phase.LANDED and out.landing_error_m <= 0.10
        # OFFBOARD again, asked by the companion after the outage.
        assert [m for m in modes if m == ("OFFBOARD", "command")][1:]
    else:
        assert r.outcome is Phase.FALLBACK and rec.touchdown is None
        assert rec.mode_changes()[-1][1] == "HOLD"
