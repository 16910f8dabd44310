"""Whole landings: the real MAVSDK against the fake autopilot over loopback UDP, the real OpenCV
ArUco detector on rendered frames. Each test judges the companion from the autopilot's log."""


import numpy as np
import pytest

from companion.landing.phases import Phase
from sitl.record import MODE_COMMANDS

from .conftest import fly

pytestmark = pytest.mark.sim  # whole landings flown in real time against the fake autopilot



def assert_no_setpoint_gap(out, limit_s=0.100):
    rec = out.record
    a, b, gap = rec.worst_setpoint_gap(excuse_host_stalls=True)
    if gap > limit_s:
        phase = [t.phase.value for t in out.result.transitions if t.t <= a][-1:]
        stalls = [(round(s0 - a, 3), round(s1 - s0, 3)) for s0, s1 in rec.host_stalls() if s1 > a - 0.3 and s0 < b + 0.3]
        raise AssertionError(f"setpoint gap of {gap * 1000:.0f} ms (raw {(b - a) * 1000:.0f} ms) in {phase}; "
                             f"host stalls nearby (start after gap start, length): {stalls}")


def report(name, outcome):
    s = outcome.summary()
    print(f"\n{name}: outcome={s['outcome']} error={s['landing_error_m']} m duration={s['duration_s']} s "
          f"phases={s['phases']} gap={s['autopilot']['max_setpoint_gap_s']} s "
          f"gap_excl_host_stalls={s['autopilot']['max_setpoint_gap_excluding_host_stalls_s']} s")


def test_wind_and_gps_bias_landing_within_10cm():
    out = fly("windy_gps_bias")
    report("windy_gps_bias", out)
    assert out.result.outcome is Phase.LANDED
    assert out.landing_error_m <= 0.10
    assert_no_setpoint_gap(out)


def test_pad_out_of_view_on_arrival_is_found_by_the_search():
    out = fly("pad_not_in_view")
    report("pad_not_in_view", out)
    assert out.result.outcome is Phase.LANDED
    assert out.landing_error_m <= 0.05
    assert any(t.startswith("PL acquire: pad not in view, searching") for t in out.record.statustexts())


@pytest.mark.parametrize("scenario", ["target_lost", "camera_frozen"])
def test_target_lost_mid_descent_climbs_retries_and_lands(scenario):
    # Lost to black frames, or to a stuck camera repeating its last frame under new time stamps
    # (the repeats are set aside: followed, they would hold the pad still in the image).
    out = fly(scenario)
    report(scenario, out)
    if scenario == "camera_frozen":
        assert out.result.perception["frames_repeated"] >= 0.8 * 3.0 * 30
    phases = [t.phase for t in out.result.transitions]
    assert Phase.RETRY_CLIMB in phases
    assert phases.index(Phase.RETRY_CLIMB) < phases.index(Phase.ACQUIRE, phases.index(Phase.RETRY_CLIMB))
    assert out.result.retries == 1
    assert out.result.outcome is Phase.LANDED
    assert out.landing_error_m <= 0.05
    # The climb really happened: the vehicle went up after first descending below 5 m.
    traj = out.record.trajectory()
    heights = -traj[:, 3]
    low = int(np.argmax(heights < 5.0))
    assert heights[low:].max() > 7.0


def test_pilot_takeover_stops_commanding_at_once():
    out = fly("pilot_takeover")
    report("pilot_takeover", out)
    rec = out.record
    assert out.result.outcome is Phase.PILOT_OVERRIDE
    t_pilot = rec.time_of_mode("POSCTL", cause="pilot")
    assert t_pilot is not None
    # No mode command from the companion after the pilot's change.
    assert not [c for c in rec.commands() if c[0] > t_pilot and c[1] in MODE_COMMANDS]
    # No setpoint with motion later than 0.2 s after the change (MAVSDK re-sends the last one by
    # itself); time during which the host froze the whole simulation does not count.
    assert rec.latest_moving_setpoint_after_foreign_mode_change() <= 0.2
    # And the stream stops altogether soon after.
    assert not [s for s in rec.setpoints() if s[0] > t_pilot + 1.0]
    assert rec.mode_changes()[-1][1] == "POSCTL"


def test_sim_command_lands_from_20m_within_5cm_prints_its_phases_and_writes_a_flight_record(tmp_path):
    """`companion sim` on the calm scenario (from 20 m), as a user runs it: the landing itself, its
    output, its flight record, the report and the replay of its camera stream."""
    import json
    import subprocess
    import sys

    from .conftest import REPO

    proc = subprocess.run([sys.executable, "-m", "companion", "sim", "--mission", "missions/demo.yaml",
                           "--scenario", "calm", "--json", "--record-dir", str(tmp_path), "--record-video"],
                          capture_output=True, text=True, timeout=240, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads(proc.stdout)
    print(f"\ncalm: error={summary['landing_error_m']} m duration={summary['duration_s']} s "
          f"gap={summary['autopilot']['max_setpoint_gap_excluding_host_stalls_s']} s")
    assert summary["outcome"] == "landed" and summary["landing_error_m"] <= 0.05
    assert summary["duration_s"] <= 120.0
    assert summary["phases"] == ["gps_return", "acquire", "align_yaw", "center_descend", "touchdown", "landed"]
    ap = summary["autopilot"]
    # Setpoints stream without a gap > 100 ms while the companion is in control (host freezes excused).
    assert ap["max_setpoint_gap_excluding_host_stalls_s"] <= 0.100
    # Landed facing the pad heading, disarmed by the companion.
    assert abs(ap["yaw_error_deg"]) < 5.0
    assert any("disarmed" in e for e in ap["events"])
    # Every transition reached the ground station as STATUSTEXT.
    for phase in ("gps_return", "acquire", "align_yaw", "center_descend", "touchdown", "landed"):
        assert any(t.startswith(f"PL {phase}") for t in ap["statustexts"]), phase
    # Phases were printed as they happened (on stderr with --json, so stdout stays parseable).
    for phase in ("gps_return", "center_descend", "touchdown", "landed"):
        assert f"] {phase}" in proc.stderr
    # The flight record: log, summary and report; `companion report` rebuilds the report from the log.
    (folder,) = list(tmp_path.iterdir())
    log = [json.loads(line) for line in (folder / "log.jsonl").read_text().splitlines()]
    kinds = {r["kind"] for r in log}
    assert {"frame", "control", "event"} <= kinds <= {"frame", "control", "event", "obstacles", "zone"}
    seen = [r for r in log if r["kind"] == "frame" and "pad_ned" in r]
    assert seen and len(seen[-1]["pad_cov"]) == 6 and seen[-1]["pad_cov"][0] > 0  # the estimate's covariance
    assert [r["phase"] for r in log if r["kind"] == "event" and r["event"] == "transition"][-1] == "landed"
    assert json.loads((folder / "summary.json").read_text())["outcome"] == "landed"
    report = folder / "report.png"
    first = report.stat().st_size
    report.unlink()
    proc = subprocess.run([sys.executable, "-m", "companion", "report", str(folder)], capture_output=True, text=True,
                          timeout=60, cwd=REPO)
    assert proc.returncode == 0 and report.is_file() and abs(report.stat().st_size - first) < 0.05 * first
    # The camera stream was recorded; `companion replay` runs the perception over it.
    video = folder / "camera.mp4"
    assert video.is_file() and (folder / "camera.csv").is_file()
    proc = subprocess.run([sys.executable, "-m", "companion", "replay", str(video), "--mission", "missions/demo.yaml",
                           "--no-obstacles"], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    print(proc.stdout.strip())
    import csv

    rows = list(csv.DictReader(open(folder / "replay" / "frames.csv")))
    recorded = len((folder / "camera.csv").read_text().splitlines()) - 1
    assert len(rows) == recorded > 100
    first = next(i for i, r in enumerate(rows) if r["pad_found"] == "True")  # the approach starts out of view
    # Until the committed final descent: below it the pad leaves the view by design, and the
    # vehicle stands there until the autopilot's land detector declares the landing (~1.5 s).
    captured = [float(r["capture_t"]) for r in csv.DictReader(open(folder / "camera.csv"))]
    touchdown_t = next(r["t"] for r in log if r["kind"] == "event" and r.get("phase") == "touchdown")
    last = max(i for i, t in enumerate(captured) if t < touchdown_t)
    looked = rows[first:last + 1]
    assert sum(r["pad_found"] == "True" for r in looked) > 0.9 * len(looked)
    assert not any(r["alert"] for r in rows)  # nothing on the pad in this scenario
    assert (folder / "replay" / "annotated.mp4").stat().st_size > 100_000


def _speed_rms_while_centring(out, settle_s=3.0):
    """RMS horizontal speed in center_descend after it settles, to its end or the run's end. The phases
    come from the STATUSTEXTs, which a run stopped at its time limit (no result) also has."""
    entries = out.record.phase_entries()
    start = next(t for t, phase in entries if phase == "center_descend")
    end = next((t for t, phase in entries if t > start and phase != "center_descend"), out.record.trajectory()[-1, 0])
    assert end - start > settle_s + 2.0, f"only {end - start:.1f} s in center_descend"
    return out.record.horizontal_speed_rms(start + settle_s, end)


def test_camera_latency_is_compensated_and_uncompensated_is_worse(demo_mission):
    from .conftest import load_mission_for, with_settings

    on = fly("latency_150ms")
    report("latency_150ms, compensation on", on)
    assert on.result.outcome is Phase.LANDED and on.landing_error_m <= 0.10
    rms_on = _speed_rms_while_centring(on)
    # No sustained oscillation: the vehicle sits still over the pad in the last seconds.
    cd = [t.t for t in on.result.transitions if t.phase is Phase.TOUCHDOWN][0]
    still = on.record.horizontal_speed_rms(cd - 4.0, cd)
    off_mission = with_settings(load_mission_for("latency_150ms"), estimation={"latency_compensation": False})
    import asyncio

    from sitl.run import simulate
    from sitl.scenario import load_scenario

    scenario, path = load_scenario("latency_150ms")
    off = asyncio.run(simulate(off_mission, scenario.model_copy(update={"time_limit_s": 12.0}), path))
    rms_off = _speed_rms_while_centring(off)
    print(f"\nlatency 150 +- 30 ms: compensation on: landing error {on.landing_error_m * 100:.1f} cm, "
          f"horizontal speed RMS while centring {rms_on:.3f} m/s, last 4 s {still:.3f} m/s; "
          f"compensation off: landing error {'none' if off.landing_error_m is None else f'{off.landing_error_m * 100:.1f} cm'}, "
          f"horizontal speed RMS {rms_off:.3f} m/s")
    assert rms_on < 0.15 and still < 0.08
    assert rms_off > 2 * rms_on


def test_moving_pad_is_followed_and_landed_on():
    out = fly("moving_pad")
    report("moving_pad", out)
    assert out.result.outcome is Phase.LANDED
    assert out.landing_error_m <= 0.15  # measured against the moving pad's centre at touchdown


def test_sigterm_during_a_landing_hands_the_vehicle_to_its_fallback_and_exits_0(tmp_path):
    import json
    import signal
    import subprocess
    import sys
    import time

    from .conftest import REPO

    proc = subprocess.Popen([sys.executable, "-m", "companion", "sim", "--scenario", "short_calm",
                             "--record-dir", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=REPO)
    deadline = time.monotonic() + 90
    for line in proc.stdout:
        if "center_descend" in line or time.monotonic() > deadline:
            break
    time.sleep(2.0)  # well into the descent
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err[-2000:]
    assert "fallback" in out and "companion asked to stop" in out
    (folder,) = list(tmp_path.iterdir())
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["outcome"] == "fallback"
    # The autopilot was commanded into the mission's fallback (land) and landed there.
    assert summary["autopilot"]["final_mode"] == "LAND"


def test_daemon_waits_for_rtl_then_takes_over_and_lands():
    from .conftest import load_mission_for, with_settings

    out = fly("rtl_trigger", mission=with_settings(load_mission_for("rtl_trigger"), trigger={"when": "rtl"}))
    report("rtl_trigger", out)
    rec = out.record
    t_rtl = rec.time_of_mode("RTL", cause="pilot")
    t_off = rec.time_of_mode("OFFBOARD", cause="command")
    assert t_rtl is not None and t_off is not None and t_off > t_rtl
    # Nothing was commanded before the trigger: no setpoint, no mode command.
    assert not [s for s in rec.setpoints() if s[0] < t_rtl]
    assert not [c for c in rec.commands() if c[0] < t_rtl and c[1] in MODE_COMMANDS]
    phases = [t.phase for t in out.result.transitions]
    assert phases[0] is Phase.WAIT_TRIGGER and phases[1] is Phase.GPS_RETURN
    assert out.result.outcome is Phase.LANDED and out.landing_error_m <= 0.05
