"""The class-agnostic landing-zone check on its own: the class detector switched off
(`safety.obstacles.source=none`), people, a car and a box rendered as solid objects with their
real heights, and nothing but parallax and motion against the ground to see them by. The real
MAVSDK against the fake autopilot; judged by the truth (obstacle footprints, the vehicle's true
descent), never by what the companion believed."""

import asyncio
import json

import pytest

from companion.landing.phases import Phase
from companion.records import FlightRecorder
from sitl.run import simulate
from sitl.safety_study import safety_metrics
from sitl.scenario import load_scenario

from .conftest import load_mission_for
from .test_safety_sim import height_at, outcome_and_metrics

pytestmark = pytest.mark.sim  # landings flown in real time against the fake autopilot

ZONE_ONLY = ("safety.obstacles.source=none", "safety.zone.enabled=true")


def flown(name, *overrides):
    return outcome_and_metrics(name, "safety.obstacles.source=none", *overrides, zone=True)


def zone_events(folder):
    """(capture time, findings, confirmed tracks) of each landing-zone look in a flight record."""
    rows = [json.loads(line) for line in open(folder / "log.jsonl", encoding="utf-8")]
    return [(r["capture_t"], r["findings"], r["tracks"]) for r in rows if r["kind"] == "zone"]


def test_a_person_walking_onto_the_pad_is_held_for_before_reaching_the_margin():
    out, m = flown("person_walks_on")
    assert m.margin_entry_t is not None and m.first_hold_t is not None
    assert m.first_hold_t < m.margin_entry_t, "the hold came after the person was inside the margin"
    assert "moving" in m.hold_reasons[0] or "tall" in m.hold_reasons[0], m.hold_reasons
    phases = [t.phase for t in out.result.transitions]
    hold = phases.index(Phase.SAFETY_HOLD)
    assert Phase.CENTER_DESCEND in phases[hold + 1:]  # resumed once they had left
    assert out.result.outcome is Phase.LANDED and m.landing_error_m <= 0.10
    assert not m.touchdown_with_obstacle


def test_a_person_staying_on_the_pad_aborts():
    out, m = flown("person_stays")
    r = out.result
    assert r.outcome is Phase.FALLBACK and "abort" in r.transitions[-1].reason
    assert out.record.touchdown is None
    hold = next(t for t in r.transitions if t.phase is Phase.SAFETY_HOLD)
    assert r.transitions[-1].t - hold.t >= 8.0  # the scenario's hold_timeout_s: held all along
    # The hold is the landing-zone check's; once the person stands on the print, the occlusion
    # check names it too.
    assert "tall" in hold.reason or "moving" in hold.reason, hold.reason


def test_a_car_parked_inside_the_margin_holds_and_is_never_landed_beside():
    out, m = flown("car_in_margin")
    r = out.result
    assert m.holds >= 1 and out.record.touchdown is None and r.outcome is Phase.FALLBACK
    # Seen by parallax alone, inside the margin, with about its height (the car is 1.5 m tall). Its
    # roof, seen in perspective, also covers the pad's print: the occlusion check may hold first.
    # (The car is black: its roof shows few corners, and often only those of its far side, 1.6 m
    # from the pad's edge, are tracked.)
    tall = [float(v["label"].split()[1]) for v in r.safety["tracks"].values() if v["label"].endswith("m tall")]
    assert tall and any(0.9 <= h <= 1.9 for h in tall), r.safety


def test_a_standing_person_in_the_margin_is_seen_from_8_m_up(tmp_path):
    loaded = load_mission_for("person_in_margin", ZONE_ONLY)
    scenario, path = load_scenario("person_in_margin")
    out = asyncio.run(simulate(loaded, scenario, path, recorder=FlightRecorder(tmp_path)))
    m = safety_metrics(out, loaded)
    r = out.result
    print(f"holds={m.hold_reasons} outcome={m.outcome} statustexts={out.record.statustexts()}")
    first = next((t for t, findings, _ in zone_events(tmp_path) if any(f[0] == "standing" for f in findings)), None)
    assert first is not None, "the landing-zone check never found the person"
    assert height_at(out, first) >= 8.0, f"first evidence at {height_at(out, first):.1f} m"
    assert m.holds >= 1 and out.record.touchdown is None and r.outcome is Phase.FALLBACK
    assert any("m tall" in t and "inside the margin" in t for t in out.record.statustexts()), out.record.statustexts()


def test_an_unclassified_box_dropped_on_the_pad_holds():
    out, m = flown("box_dropped")
    assert m.holds >= 1 and m.first_hold_t >= m.margin_entry_t  # no hold before the box was there
    assert m.descent_stopped_after_entry_s is not None and m.descent_stopped_after_entry_s <= 1.0
    assert out.result.outcome is Phase.LANDED and m.landing_error_m <= 0.10  # once it was picked up
    assert not m.touchdown_with_obstacle
