"""`companion run --connect URL --camera render:mavlink` against the fake autopilot: the frames are
rendered from the pose the autopilot reports over MAVLink, so the whole landing uses nothing but
MAVLink (as against PX4 or ArduPilot SITL). The test process judges it by the simulator's truth."""

import subprocess
import sys

import pytest

from sitl.harness import SimulatedVehicle
from sitl.host import pin, split_cores
from sitl.scenario import load_scenario

from .conftest import DEMO_MISSION, REPO

pytestmark = pytest.mark.sim  # `companion run` flown against the fake autopilot over MAVLink


def test_run_lands_on_a_simulator_with_nothing_but_mavlink(tmp_path, demo_mission):
    import yaml

    scenario, _ = load_scenario("short_calm")
    # The demo mission, approached at the scenario's 12 m (no climb to 20 m first).
    data = yaml.safe_load(DEMO_MISSION.read_text())
    data.update(vehicle=str((DEMO_MISSION.parent / data["vehicle"]).resolve()),
                camera=str((DEMO_MISSION.parent / data["camera"]).resolve()))
    data["approach"]["altitude_m"] = 12
    data["descent"] = {"speed_gain_per_s": 0.5}  # twice the default: a shorter test (this one is about the link)
    mission = tmp_path / "mission.yaml"
    mission.write_text(yaml.safe_dump(data))
    vehicle = SimulatedVehicle(scenario, demo_mission).start()
    companion_cores, sim_cores = split_cores()
    pin(vehicle.pid, sim_cores)
    try:
        proc = subprocess.Popen([sys.executable, "-m", "companion", "run", "--mission", str(mission),
                                 "--connect", vehicle.url, "--camera", "render:mavlink", "--now",
                                 "--record-dir", str(tmp_path)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        pin(proc.pid, companion_cores)
        out, err = proc.communicate(timeout=180)
    finally:
        record = vehicle.stop()
    print(out[-1500:])
    assert proc.returncode == 0, err[-3000:]
    assert "outcome: landed" in out
    assert record.touchdown is not None
    print(f"landing error {record.landing_error_m * 100:.1f} cm")
    assert record.landing_error_m <= 0.10
    # The camera drew from the simulator's truth (HIL_STATE_QUATERNION), so the error that
    # `companion run` reports is the true one, not its estimate's.
    import re

    said = re.search(r"([0-9.]+) cm from the pad by the simulator's truth", out)
    assert said is not None, out[-500:]
    assert abs(float(said.group(1)) / 100 - record.landing_error_m) < 0.02
    # Only the companion commanded the vehicle, in OFFBOARD, as in a real flight.
    assert any(m[1] == "OFFBOARD" and m[2] == "command" for m in record.mode_changes())
