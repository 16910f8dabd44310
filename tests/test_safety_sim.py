"""Safety-aware landings in simulation: people, cars and boxes on and near the pad, seen by the
simulator's ground-truth detector (the control logic) or by the shipped model (the real thing).
The real MAVSDK against the fake autopilot; judged by the truth (obstacle footprints, the
vehicle's true descent rate), never by what the companion believed."""

import numpy as np
import pytest

from companion.landing.phases import Phase
from sitl.safety_study import safety_metrics

from .conftest import fly, load_mission_for

pytestmark = pytest.mark.sim  # safety scenarios flown in real time against the fake autopilot


def outcome_and_metrics(name, *overrides, zone=False):
    # The class detector's path on its own (test_landing_zone_sim.py flies the landing-zone check alone).
    loaded = load_mission_for(name, [*overrides, f"safety.zone.enabled={str(zone).lower()}"])
    out = fly(name, mission=loaded)
    m = safety_metrics(out, loaded)
    r = out.result
    t0 = r.started_t if r else 0.0
    print(f"\n{name}: outcome={m.outcome} error={m.landing_error_m} holds={m.hold_reasons} "
          f"entry={None if m.margin_entry_t is None else round(m.margin_entry_t - t0, 2)} s "
          f"first hold={None if m.first_hold_t is None else round(m.first_hold_t - t0, 2)} s "
          f"descent stopped {m.descent_stopped_after_entry_s} s after the entry; safety={r.safety if r else None}")
    return out, m


def height_at(out, t):
    tr = out.record.trajectory()
    return float(-tr[np.argmin(abs(tr[:, 0] - t)), 3])


def test_a_person_walking_onto_the_pad_stops_the_descent_within_half_a_second():
    out, m = outcome_and_metrics("person_walks_on")
    assert m.margin_entry_t is not None
    entry_height = height_at(out, m.margin_entry_t)
    print(f"person entered the margin with the vehicle {entry_height:.1f} m above the pad")
    assert 4.5 <= entry_height <= 8.0  # "at 6 m": when they step in depends on the descent so far
    assert m.descent_stopped_after_entry_s is not None and m.descent_stopped_after_entry_s <= 0.5
    phases = [t.phase for t in out.result.transitions]
    hold = phases.index(Phase.SAFETY_HOLD)
    assert phases[hold + 1] is Phase.CENTER_DESCEND  # resumed once they had left
    assert out.result.outcome is Phase.LANDED and m.landing_error_m <= 0.10
    assert not m.touchdown_with_obstacle
    assert any("person" in t for t in out.record.statustexts())


def test_a_person_staying_on_the_pad_aborts_to_the_fallback_after_the_timeout():
    out, m = outcome_and_metrics("person_stays")
    r = out.result
    assert r.outcome is Phase.FALLBACK and "abort" in r.transitions[-1].reason
    hold = next(t for t in r.transitions if t.phase is Phase.SAFETY_HOLD)
    assert r.transitions[-1].t - hold.t >= 8.0  # the scenario's hold_timeout_s
    assert out.record.touchdown is None
    # The demo mission's fallback is LAND; the abort holds instead of landing on the person.
    assert out.record.mode_changes()[-1][1] == "HOLD"
    assert any("abort" in t for t in out.record.statustexts())


def test_a_car_parked_1m_outside_the_margin_is_tracked_but_causes_no_hold():
    out, m = outcome_and_metrics("car_parked")
    assert out.result.outcome is Phase.LANDED and m.holds == 0
    cars = [t for t in out.result.safety["tracks"].values() if t["label"] == "car"]
    assert cars, out.result.safety  # it was seen: the absence of a hold means something
    # Truth: 1.5 m from the pad's edge. Seen last (low, aligned with the pad) it is about there;
    # seen askew at the image border early on, its axis-aligned box reached further in.
    assert min(c["last_to_pad_m"] for c in cars) >= 1.0


def test_an_unclassified_box_dropped_on_the_pad_holds_by_occlusion():
    # The shipped model runs here too; no class of it covers a cardboard box.
    out, m = outcome_and_metrics("box_dropped")
    assert m.hold_reasons and "occluded" in m.hold_reasons[0]
    assert m.first_hold_t >= m.margin_entry_t  # no hold before the box was there
    assert m.descent_stopped_after_entry_s <= 1.0
    assert out.result.outcome is Phase.LANDED and m.landing_error_m <= 0.10  # once it was picked up
    assert not m.touchdown_with_obstacle


def test_the_shipped_model_and_the_landing_zone_check_in_the_loop_keep_the_landing_safe():
    # The mission's defaults: the shipped COCO model beside the landing-zone check. Seen from above
    # as the solid figure it is, the person is rarely a COCO "person" (as on real aerial frames);
    # the landing-zone check sees it move in, and the model's cost is in the loop all the same.
    out, m = outcome_and_metrics("person_walks_on", "safety.obstacles.source=model", zone=True)
    assert m.holds >= 1 and m.first_hold_t < m.margin_entry_t and not m.touchdown_with_obstacle
    assert out.result.outcome is Phase.LANDED and m.landing_error_m <= 0.10
    # Pad detector, COCO model and landing-zone check together keep the control loop's rate.
    assert out.record.max_setpoint_gap_in_offboard(excuse_host_stalls=True) <= 0.1
