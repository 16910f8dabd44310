"""The fake autopilot's PX4 behaviours, driven over MAVLink with pymavlink as a plain client."""

import os
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from sitl.autopilot import FakeAutopilot  # noqa: E402
from sitl.record import FlightRecord  # noqa: E402
from sitl.scenario import Scenario  # noqa: E402

pytestmark = pytest.mark.sim  # starts the fake autopilot and waits on it in real time

mavlink = mavutil.mavlink
OFFBOARD = (6, 0)
VEL_YAW_MASK = 0x9C7


@pytest.fixture
def autopilot():
    holder = {}

    def start(height=10.0, **scenario):
        ap = FakeAutopilot(Scenario(name="unit", **scenario), (0.0, 0.0), 0.0, (0.0, 0.0, -height), 0.0)
        stop = threading.Event()
        th = threading.Thread(target=ap.run, args=(stop.is_set,), daemon=True)
        th.start()
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.port}", source_system=255, source_component=190)
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
        holder.update(ap=ap, stop=stop, th=th, gcs=gcs)
        return ap, gcs

    yield start
    if holder:
        holder["stop"].set()
        holder["th"].join(timeout=3)


def command(gcs, cmd, *params):
    p = list(params) + [0.0] * (7 - len(params))
    gcs.mav.command_long_send(1, 1, cmd, 0, *p)
    ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
    assert ack is not None and ack.command == cmd
    return ack.result


def setpoint(gcs, vn=0.0, ve=0.0, vd=0.0, yaw=0.0):
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, VEL_YAW_MASK,
                                               0, 0, 0, vn, ve, vd, 0, 0, 0, yaw, 0)


def set_offboard(gcs):
    return command(gcs, mavlink.MAV_CMD_DO_SET_MODE, 1 | 128, *OFFBOARD)


def test_offboard_is_refused_without_a_setpoint_stream(autopilot):
    ap, gcs = autopilot()
    assert set_offboard(gcs) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    setpoint(gcs)
    time.sleep(0.05)
    assert set_offboard(gcs) == mavlink.MAV_RESULT_ACCEPTED
    assert ap.mode == "OFFBOARD"


def test_offboard_loss_failsafe_after_one_second(autopilot):
    ap, gcs = autopilot(autopilot={"offboard_loss_action": "land"})
    setpoint(gcs, vn=1.0)
    time.sleep(0.05)
    assert set_offboard(gcs) == mavlink.MAV_RESULT_ACCEPTED
    time.sleep(1.5)
    rec = FlightRecord(ap.record)
    t_fs = rec.time_of_mode("LAND", cause="failsafe")
    t_last = rec.setpoints()[-1][0]  # when the last setpoint reached the autopilot
    assert t_fs is not None and t_fs - t_last >= 1.0
    # ... and not much later, not counting any time the host froze this machine.
    assert rec.running_time_between(t_last, t_fs) <= 1.1


def test_velocity_setpoints_move_the_vehicle_and_yaw_follows(autopilot):
    ap, gcs = autopilot()
    for _ in range(5):
        setpoint(gcs, vn=2.0, yaw=1.0)
        time.sleep(0.02)
    assert set_offboard(gcs) == mavlink.MAV_RESULT_ACCEPTED
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.5:
        setpoint(gcs, vn=2.0, yaw=1.0)
        time.sleep(0.05)
    s = ap.vehicle.s
    assert 1.7 < s.vel[0] < 2.3 and abs(s.yaw - 1.0) < 0.05 and s.pos[0] > 2.5


def test_landing_detection_and_auto_disarm(autopilot):
    ap, gcs = autopilot(height=1.0, autopilot={"auto_disarm_s": 0.5})
    assert command(gcs, mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    deadline = time.monotonic() + 6
    while ap.armed and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not ap.armed
    assert ap.record["touchdown"] is not None
    t0, state = time.monotonic(), None
    while time.monotonic() - t0 < 0.6:  # skip what was queued before the landing
        state = gcs.recv_match(type="EXTENDED_SYS_STATE", blocking=True, timeout=0.3) or state
    assert state.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_heartbeat_rate_follows_set_message_interval(autopilot):
    ap, gcs = autopilot()
    assert command(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1e5) == 0
    gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
    t0 = time.monotonic()
    n = 0
    while time.monotonic() - t0 < 1.0:
        if gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5) is not None:
            n += 1
    assert 8 <= n <= 12
    hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert (hb.custom_mode >> 16) & 0xFF == 4 and (hb.custom_mode >> 24) & 0xFF == 3  # AUTO.LOITER


def test_telemetry_reports_biased_gps_position(autopilot):
    ap, gcs = autopilot(gps={"bias_north_m": 3.0, "drift_sigma_m": 0.0, "noise_m": 0.0})
    lp = gcs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=2)
    assert abs(lp.x - 3.0) < 0.01 and abs(lp.z + 10.0) < 0.01
    ds = gcs.recv_match(type="DISTANCE_SENSOR", blocking=True, timeout=2)
    assert abs(ds.current_distance - 1000) <= 10
    for name in ("GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS", "BATTERY_STATUS", "GPS_RAW_INT", "HOME_POSITION"):
        assert gcs.recv_match(type=name, blocking=True, timeout=3) is not None, name


def test_a_device_that_fails_to_start_ends_the_simulation_with_its_error_and_no_vehicle_left(demo_mission, monkeypatch):
    """The vehicle and the camera start side by side: the camera's error comes out, and the
    vehicle, launched but never waited for, is ended rather than asked for a record."""
    import asyncio

    import sitl.run as run
    from sitl.scenario import load_scenario

    launched = []

    class Vehicle(run.SimulatedVehicle):
        def launch(self):
            launched.append(self)
            return super().launch()

    def broken_camera(*_args, **_kw):
        raise RuntimeError("camera config broken")

    monkeypatch.setattr(run, "SimulatedVehicle", Vehicle)
    monkeypatch.setattr(run, "SimulatedCamera", broken_camera)
    scenario, path = load_scenario("calm")
    with pytest.raises(RuntimeError, match="camera config broken"):
        asyncio.run(run.simulate(demo_mission, scenario, path))
    (vehicle,) = launched
    assert not vehicle.started and not vehicle._proc.is_alive()
