"""Randomized landing campaigns: the draws (the same spec and seed, the same landings, in any
order), the summary, and a 4-landing campaign on a local Ray instance through the command line."""

import csv
import json
import math
import subprocess
import sys

import pytest

from sitl.campaign import draw_landing, load_campaign, summarize

from .conftest import REPO

SMOKE = REPO / "sitl" / "campaigns" / "smoke.yaml"


def spec_file(tmp_path, text: str, landings: int = 6):
    p = tmp_path / "c.yaml"
    p.write_text(f"name: c\nlandings: {landings}\nmissions:\n  - mission: {REPO / 'missions' / 'demo.yaml'}\n"
                 f"  - mission: {REPO / 'missions' / 'pattern.yaml'}\n    conditions: {{start.height_m: {{value: 30}}}}\n{text}")
    return p


def test_the_same_spec_and_seed_draw_the_same_landings_in_any_order(tmp_path):
    path = spec_file(tmp_path, "seed: 5\nconditions: {wind.speed_m_s: {uniform: [3, 7]}, start.distance_m: {uniform: [8, 25]}}\n"
                               "faults: [{kind: link_drop, probability: 0.5}]\n")
    c = load_campaign(path)
    forward = [draw_landing(c, i) for i in range(6)]
    backward = [draw_landing(load_campaign(path), i) for i in reversed(range(6))][::-1]
    assert [d.scenario for d in forward] == [d.scenario for d in backward]
    assert len({d.scenario["wind"]["speed_m_s"] for d in forward}) == 6
    other = load_campaign(spec_file(tmp_path, "seed: 6\nconditions: {wind.speed_m_s: {uniform: [3, 7]}}\n"))
    assert draw_landing(other, 0).scenario["wind"]["speed_m_s"] != forward[0].scenario["wind"]["speed_m_s"]


def test_conditions_set_the_scenario_and_the_mission_and_a_missions_own_win(tmp_path):
    c = load_campaign(spec_file(tmp_path, "conditions: {start.distance_m: {value: 10}, start.bearing_deg: {value: 90}, "
                                          "start.height_m: {value: 20}, mission.pad.heading_deg: {value: 45}, "
                                          "gps.bias_m: {value: 2}, gps.bias_bearing_deg: {value: 180}}\n"))
    aruco, pattern = draw_landing(c, 0), draw_landing(c, 1)
    assert (aruco.scenario["start"]["north_m"], aruco.scenario["start"]["east_m"]) == pytest.approx((0.0, 10.0), abs=1e-9)
    assert aruco.scenario["gps"]["bias_north_m"] == pytest.approx(-2.0)
    assert "pad.heading_deg=45" in aruco.overrides
    assert (aruco.scenario["start"]["height_m"], pattern.scenario["start"]["height_m"]) == (20, 30)
    assert pattern.mission_path.endswith("pattern.yaml") and draw_landing(c, 2).mission_path.endswith("demo.yaml")


def test_faults_are_drawn_at_their_probability_into_the_scenario(tmp_path):
    c = load_campaign(spec_file(tmp_path, "faults: [{kind: link_drop, probability: 1, params: {duration_s: {value: 2}}}, "
                                          "{kind: pilot_takeover, probability: 0.25}, {kind: camera_freeze, probability: 0}]\n", 400))
    draws = [draw_landing(c, i) for i in range(400)]
    assert all(d.scenario["link_drops"][0]["duration_s"] == 2 for d in draws)
    pilots = [d for d in draws if d.scenario["pilot"]]
    assert 70 <= len(pilots) <= 130
    assert {d.scenario["pilot"][0]["set_mode"] for d in pilots} == {"POSCTL", "HOLD"}
    assert not any(d.scenario["camera"]["faults"] for d in draws)


def row(landing, pad, outcome, error, faults="none", unsafe=False, success=None):
    ok = outcome == "landed" and error is not None and error <= 0.1 if success is None else success
    return {"landing": landing, "mission": pad, "pad": pad, "faults": faults, "outcome": outcome, "reason": "",
            "error_m": error, "success": ok, "unsafe": unsafe, "unsafe_crash": unsafe}


def test_the_summary_gives_tails_per_pad_the_fault_breakdown_and_the_failures():
    rows = [row(i, "aruco", "landed", 0.01 * (i + 1)) for i in range(20)]
    rows += [row(20, "pattern", "landed", 0.02), row(21, "pattern", "fallback", None, "link_drop"),
             row(22, "pattern", "pilot_override", None, "pilot_takeover"), row(23, "pattern", "error", None, "link_drop", unsafe=True)]
    s = summarize(rows)
    a = s["by_pad"]["aruco"]
    assert (a["landings"], a["success"], a["median_error_m"], a["max_error_m"]) == (20, 10, 0.105, 0.2)
    assert a["p95_error_m"] == pytest.approx(0.1905)
    assert s["faults"]["link_drop"] == {"drawn": 2, "fallback": 1, "error": 1, "unsafe": 1}
    assert s["unsafe_total"] == 1 and s["unsafe"]["crash"] == 1
    # Declared ends (a fallback, the pilot) are not failures; a landing off by > 10 cm and the crash are.
    assert [f["landing"] for f in s["failures"]] == list(range(10, 20)) + [23]


@pytest.mark.sim
def test_a_four_landing_campaign_on_a_local_ray_instance_through_the_command_line(tmp_path):
    out = tmp_path / "campaign"
    proc = subprocess.run([sys.executable, "-m", "companion", "campaign", "--spec", str(SMOKE), "--out", str(out),
                           "--workers", "1"], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    print(proc.stdout[-3000:], proc.stderr[-3000:])
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    with (out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    summary = json.loads((out / "summary.json").read_text())
    assert [int(r["landing"]) for r in rows] == [0, 1, 2, 3] and summary["unsafe_total"] == 0
    assert (out / "plots.png").stat().st_size > 10000 and "unsafe outcomes: 0" in (out / "summary.txt").read_text()
    c = load_campaign(SMOKE)
    for r in rows:
        d = draw_landing(c, int(r["landing"]))
        # The row is the landing drawn for its index (Ray flew it in a worker process of its own).
        assert math.isclose(float(r["c.start.distance_m"]), d.conditions["start.distance_m"], rel_tol=1e-9)
        faults = "+".join(f["kind"] for f in d.faults) or "none"
        assert r["faults"] == faults
        if faults == "pilot_takeover":
            assert r["outcome"] == "pilot_override"
        else:  # a 2 s link drop is ridden out
            assert r["outcome"] == "landed" and float(r["error_m"]) <= 0.10, r
