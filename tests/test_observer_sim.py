"""The ground observer node in simulation, with the shipped drone model: a ground station hears
its ADSB_VEHICLE reports where the drone is, an intruder it sees over the pad holds a landing,
and `companion observe --sim` prints the table of true vs measured heights."""

import asyncio
import math
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from companion.config import load_mission
from companion.geometry import ned_to_geodetic
from companion.landing.phases import Phase
from companion.vehicle.mavlink2 import mavutil
from sitl.ground_node import free_udp_port
from sitl.observer_study import observe_in_sim
from sitl.run import simulate
from sitl.scenario import load_scenario

from .conftest import DEMO_MISSION, REPO

pytestmark = pytest.mark.sim  # the ground node over simulated scenarios, in real time


class GroundStation:
    """Listens like QGroundControl on a UDP port: every ADSB_VEHICLE, with its arrival time."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
        self.heard: list[tuple[float, object]] = []
        self.heartbeats = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            msg = self.conn.recv_match(type=["ADSB_VEHICLE", "HEARTBEAT"], blocking=True, timeout=0.1)
            if msg is None:
                continue
            if msg.get_type() == "HEARTBEAT":
                self.heartbeats += 1
            else:
                self.heard.append((time.monotonic(), msg))

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()


def test_a_ground_station_hears_the_drone_at_20m_within_3m_of_where_it_is():
    scenario, path = load_scenario("observer_overhead")
    loaded = load_mission(DEMO_MISSION)
    port = free_udp_port()
    gcs = GroundStation(port)
    try:
        record = observe_in_sim(loaded, scenario, path, outputs=[f"udpout:127.0.0.1:{port}"])
    finally:
        gcs.close()
    assert gcs.heartbeats >= 3 and len(gcs.heard) >= 6
    home = scenario.home
    ref = (home.latitude_deg, home.longitude_deg, home.altitude_amsl_m)
    traj = np.array([row[:4] for row in record["flight"]["trajectory"]])
    errors, heights = [], []
    for t, msg in gcs.heard:
        i = int(np.argmin(np.abs(traj[:, 0] - t)))
        lat, lon, alt = ned_to_geodetic(traj[i, 1:4], ref)
        north = (msg.lat / 1e7 - lat) * math.radians(1) * 6_371_000
        east = (msg.lon / 1e7 - lon) * math.radians(1) * 6_371_000 * math.cos(math.radians(lat))
        errors.append(math.hypot(north, east))
        heights.append((msg.altitude / 1000.0 - (home.altitude_amsl_m + 0.3), -traj[i, 3] - 0.3))
        assert msg.emitter_type == mavutil.mavlink.ADSB_EMITTER_TYPE_UAV and msg.ICAO_address == 0xF10001
    print(f"\n{len(errors)} reports: horizontal error max {max(errors):.2f} m, median {np.median(errors):.2f} m; "
          f"heights (measured, true) {heights[-1]}")
    assert max(errors) <= 3.0
    assert all(abs(m - h) < 0.1 * h for m, h in heights)


def test_an_intruder_seen_over_the_pad_holds_the_landing_which_resumes_after_it_has_gone():
    scenario, path = load_scenario("intruder_crosses")
    loaded = load_mission(DEMO_MISSION, scenario.mission_overrides)
    out = asyncio.run(simulate(loaded, scenario, path))
    r = out.result
    assert r.outcome is Phase.LANDED and out.landing_error_m <= 0.05
    holds = [t for t in r.transitions if t.phase is Phase.SAFETY_HOLD]
    assert len(holds) == 1 and "aircraft OBS" in holds[0].reason
    after = [t for t in r.transitions if t.t > holds[0].t]
    assert after[0].phase is Phase.CENTER_DESCEND and "clear" in after[0].reason
    # The hold came while the intruder was inside the pad's cylinder, and the descent resumed only once
    # it had been out of it for the clear time.
    rows = out.record.raw["intruders"]
    cfg = loaded.mission.safety
    pad = np.array(out.record.raw["pad_ned"])

    def inside(row):
        active, n, e, d, _ = row[1][0]
        return active > 0.5 and math.hypot(n - pad[0], e - pad[1]) <= cfg.traffic.radius_m

    inside_t = [row[0] for row in rows if inside(row)]
    assert inside_t and inside_t[0] <= holds[0].t <= inside_t[-1]
    assert after[0].t >= inside_t[-1] + cfg.clear_for_s - 0.5
    # Our own vehicle, which the node also reports, never held the descent.
    assert out.ground_node["reports"] and all("aircraft" not in t.reason or t is holds[0] for t in r.transitions)
    assert any(t.startswith("PL safety_hold: aircraft") for t in out.record.statustexts())


def test_the_observe_command_prints_the_table_of_true_and_measured_heights(tmp_path):
    text = (REPO / "sitl" / "scenarios" / "observer_heights.yaml").read_text()
    short = text.split("intruders:")[0] + """intruders:
  - speed_m_s: 10.0
    accel_m_s2: 6.0
    appears_after_s: 3.0
    path:
      - {north_m: 1.0, east_m: 1.5, height_m: 10.3, wait_s: 2.0}
      - {north_m: -3.0, east_m: -1.0, height_m: 30.3, wait_s: 2.0}
      - {north_m: 5.0, east_m: -6.0, height_m: 50.3, wait_s: 2.0}
"""
    short = short.replace("ground_node:\n", f"ground_node:\n  config: {REPO / 'config' / 'observer_sim.yaml'}\n")
    scenario = tmp_path / "heights.yaml"
    scenario.write_text(short)
    proc = subprocess.run([sys.executable, "-m", "companion", "observe", "--sim", str(scenario)], capture_output=True,
                          text=True, timeout=180, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    print(proc.stdout)
    rows = [line.split() for line in proc.stdout.splitlines() if line.strip()[:1].isdigit() and "." in line.split()[0]]
    table = {float(r[0]): (int(r[1]), float(r[2]), float(r[3])) for r in rows}
    assert set(table) == {10.0, 30.0, 50.0}
    for h, (n, measured, median_error_pct) in table.items():
        assert n >= 2, h
        assert median_error_pct < (10.0 if h <= 30 else 15.0), (h, measured)
