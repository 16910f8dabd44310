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


def count(gcs, kind, seconds):
    t0, n = time.monotonic(), 0
    while time.monotonic() - t0 < seconds:
        if gcs.recv_match(type=kind, blocking=True, timeout=0.3) is not None:
            n += 1
    return n


def test_heartbeat_rate_is_fixed_as_on_px4(autopilot):
    """PX4 refuses SET_MESSAGE_INTERVAL for HEARTBEAT: it stays at 1 Hz."""
    ap, gcs = autopilot()
    assert command(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1e5) \
        == mavlink.MAV_RESULT_FAILED
    assert count(gcs, "HEARTBEAT", 2.0) <= 3
    hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert (hb.custom_mode >> 16) & 0xFF == 4 and (hb.custom_mode >> 24) & 0xFF == 3  # AUTO.LOITER


def test_heartbeat_rate_follows_set_message_interval_where_settable(autopilot):
    ap, gcs = autopilot(autopilot={"heartbeat_rate_settable": True})
    assert command(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1e5) == 0
    gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
    assert 8 <= count(gcs, "HEARTBEAT", 1.0) <= 12


def test_current_mode_reports_a_mode_change_at_once(autopilot):
    """PX4 sends CURRENT_MODE when its status changes, at the rate asked for: the way to see a
    pilot's mode change well before the next 1 Hz heartbeat."""
    ap, gcs = autopilot()
    assert command(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_CURRENT_MODE, 5e4) == 0
    assert gcs.recv_match(type="CURRENT_MODE", blocking=True, timeout=2) is not None
    # Unchanged, it comes at about 2 Hz, not at the 20 Hz asked for.
    assert count(gcs, "CURRENT_MODE", 2.0) <= 6
    gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.0:
        msg = gcs.recv_match(type="CURRENT_MODE", blocking=True, timeout=0.5)
        if msg is not None and (msg.custom_mode >> 16) & 0xFF == 4 and (msg.custom_mode >> 24) & 0xFF == 6:
            break
    else:
        raise AssertionError("no CURRENT_MODE with AUTO.LAND")
    assert time.monotonic() - t0 < 0.15


def test_px4_land_detector_needs_a_commanded_descent(autopilot):
    """On the ground with a slow or no descent commanded (as when a landing pauses for a gust),
    PX4 declares nothing: ground contact needs >= 1.1 x LNDMC_Z_VEL_MAX down and low thrust,
    which comes from winding the velocity loop down against the ground."""
    ap, gcs = autopilot(height=0.6, autopilot={"auto_disarm_s": 0.5})

    def stream(vd, seconds):
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            setpoint(gcs, vd=vd)
            time.sleep(0.05)

    stream(0.3, 0.2)
    assert set_offboard(gcs) == mavlink.MAV_RESULT_ACCEPTED
    stream(0.3, 2.5)  # down at 0.3 m/s: on the ground after ~2 s
    assert ap.vehicle.s.on_ground
    stream(0.2, 2.0)  # pressing down at less than 0.275 m/s: no ground contact for PX4
    assert not ap.landed and ap.armed
    stream(0.0, 1.0)
    assert not ap.landed and ap.armed
    t0 = time.monotonic()
    while ap.armed and time.monotonic() - t0 < 4.0:
        setpoint(gcs, vd=0.8)
        time.sleep(0.05)
    assert not ap.armed
    # Landed 1 s (LNDMC_TRIG_TIME) after ground contact, then disarmed after COM_DISARM_LAND.
    assert 1.2 <= time.monotonic() - t0 <= 2.5


def test_autopilot_clock_runs_at_its_own_rate(autopilot):
    """PX4's lockstep SITL clock runs slower than the wall clock on a loaded machine."""
    ap, gcs = autopilot(autopilot={"clock_rate": 0.9, "clock_offset_s": 100.0})
    samples = []  # (arrival, autopilot time): the least delayed of each end gives the rate
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:
        msg = gcs.recv_match(type="ATTITUDE", blocking=True, timeout=0.5)
        if msg is not None:
            samples.append((time.monotonic(), msg.time_boot_ms * 1e-3))
    assert samples[0][1] >= 100.0
    first = [s for s in samples if s[0] < t0 + 0.7]
    last = [s for s in samples if s[0] > t0 + 2.3]
    start = min(first, key=lambda s: s[0] - s[1])
    end = min(last, key=lambda s: s[0] - s[1])
    rate = (end[1] - start[1]) / (end[0] - start[0])
    assert 0.85 < rate < 0.95, rate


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


def test_the_px4_loop_scenarios_velocity_loop_follows_as_slowly_as_px4s_did_on_sih():
    """PX4 v1.16 SIH's horizontal loop, fitted on its flights against SIH's truth (2026-12-24, ten
    landings): acceleration 1.0/s x (setpoint - its own velocity), drag 0.25/s; a first-order
    fit of the loop in flight: 0.9-1.3 s. The fake's default loop follows in 0.3 s; the
    px4_sitl_loop scenario must follow as PX4 did."""
    import math

    import numpy as np

    from sitl.physics import Multicopter, VehicleTruth
    from sitl.scenario import load_scenario

    scenario, _ = load_scenario("px4_sitl_loop")
    truth = VehicleTruth(pos=np.array([0.0, 0.0, -10.0]), on_ground=False)
    vehicle = Multicopter(scenario.airframe, truth)
    dt, reached, speeds = 0.005, None, []
    for k in range(int(6.0 / dt)):
        vehicle.step(dt, np.array([1.0, 0.0, 0.0]), 0.0, None, np.zeros(3), truth.vel.copy(), True)
        speeds.append(truth.vel[0])
        if reached is None and truth.vel[0] >= 1.0 - math.exp(-1.0):
            reached = (k + 1) * dt
    assert reached is not None and 0.8 <= reached <= 1.3, reached
    assert 0.95 <= speeds[-1] <= 1.05 and max(speeds) <= 1.1  # it gets there (an integrator), without ringing


def test_estimator_error_wanders_as_px4s_ekf_did_on_sih():
    """PX4 EKF2 against SIH's truth (sitl/px4, demo mission, 2026-12-20): the horizontal error
    changed by 1.3 cm (rms) over 0.1 s, 11 cm over 1 s, 32 cm over 5 s and 40 cm over 10 s; the
    vertical by 0.9, 9, 33 and 50 cm. Its velocity was not that error's rate (2026-12-24, two
    landings): 0.13-0.32 m/s off per horizontal axis, changing by 0.07-0.10 m/s (rms) within
    0.5 s, and integrated it left PX4's own position by 0.26-0.36 m within 1 s and 0.68-1.01 m
    within 3 s. The px4_sitl scenario's estimator must do the same."""
    import numpy as np

    from sitl.physics import GpsErrorModel
    from sitl.scenario import load_scenario

    scenario, _ = load_scenario("px4_sitl")
    model = GpsErrorModel(scenario.gps, np.random.default_rng(4))
    dt, every = 0.005, 4
    err, vel = [], []
    for i in range(int(900 / dt)):
        e = model.step(dt)
        if i % every == 0:
            err.append(e.copy())
            vel.append(model.velocity_error.copy())
    err, vel = np.array(err), np.array(vel)
    step = dt * every

    def rms_change(lag_s, axes):
        k = int(round(lag_s / step))
        d = err[k:, axes] - err[:-k, axes]
        return float(np.sqrt((d ** 2).sum(axis=1).mean()))

    for lag, horizontal, vertical in ((0.1, 0.013, 0.009), (1.0, 0.107, 0.089), (5.0, 0.323, 0.328), (10.0, 0.401, 0.505)):
        assert abs(rms_change(lag, [0, 1]) - horizontal) < 0.35 * horizontal, lag
        assert abs(rms_change(lag, [2]) - vertical) < 0.35 * vertical, lag
    assert np.all((0.13 <= vel[:, :2].std(axis=0)) & (vel[:, :2].std(axis=0) <= 0.32))
    k = int(0.5 / step)
    changed = np.sqrt(((vel[k:, :2] - vel[:-k, :2]) ** 2).mean(axis=0))
    assert np.all((0.8 * 0.065 < changed) & (changed < 1.2 * 0.10)), changed
    # Integrated, the velocity leaves the position estimate: a landing that dead-reckons on the
    # autopilot's velocity drifts by this much against the autopilot's own position.
    drift = np.cumsum(vel[:, :2], axis=0) * step
    for lag, low, high in ((1.0, 0.26, 0.36), (3.0, 0.68, 1.01)):
        k = int(lag / step)
        apart = (drift[k:] - drift[:-k]) - (err[k:, :2] - err[:-k, :2])
        assert 0.8 * low < np.sqrt((apart ** 2).sum(axis=1).mean()) < 1.2 * high, lag


def test_the_px4_scenarios_attitude_is_off_the_truth_as_px4s_ekf_was_on_sih():
    """PX4 EKF2's roll and pitch against SIH's truth (sitl/px4, two landings, 2026-12-25): 13-38
    mrad rms per axis, autocorrelation about 0.5 at 5 s; the camera's measured pad moved by that
    tilt times the height (docs/results.md). The px4_sitl scenario's estimator does the same."""
    import numpy as np

    from sitl.physics import GpsErrorModel
    from sitl.scenario import load_scenario

    scenario, _ = load_scenario("px4_sitl")
    model = GpsErrorModel(scenario.gps, np.random.default_rng(4))
    dt = 0.02
    tilt = []
    for _ in range(int(1800 / dt)):
        model.step(dt)
        tilt.append(model.tilt_error.copy())
    tilt = np.array(tilt)
    rms = np.sqrt((tilt ** 2).mean(axis=0))
    assert np.all((0.013 < rms) & (rms < 0.038)), rms
    k = int(5.0 / dt)
    corr = [(tilt[k:, i] @ tilt[:-k, i]) / (tilt[:, i] @ tilt[:, i]) for i in range(2)]
    assert all(0.35 < c < 0.65 for c in corr), corr


def test_attitude_reports_the_estimators_tilt_error(autopilot):
    ap, gcs = autopilot(gps={"tilt_error_sigma_mrad": 30.0, "tilt_error_tau_s": 60.0})
    att = gcs.recv_match(type="ATTITUDE", blocking=True, timeout=2)
    att = gcs.recv_match(type="ATTITUDE", blocking=True, timeout=2)
    error = ap.gps.tilt_error
    assert abs(error[0]) + abs(error[1]) > 0.005  # drawn, not zero
    # Hovering: the truth is level to a fraction of a milliradian, the report is off by the error.
    assert abs(att.roll - ap.vehicle.s.roll - error[0]) < 0.003
    assert abs(att.pitch - ap.vehicle.s.pitch - error[1]) < 0.003


def test_scripted_vehicle_faults_glitch_reset_the_rangefinder_and_a_battery_failsafe(autopilot):
    ap, gcs = autopilot(gps={"drift_sigma_m": 0.0, "noise_m": 0.0}, vehicle_faults=[
        {"kind": "gps_glitch", "after_s": 1.0, "duration_s": 1.0, "jump_north_m": 5.0},
        {"kind": "ekf_reset", "after_s": 2.5, "jump_east_m": -2.0},
        {"kind": "rangefinder_dropout", "after_s": 1.0, "duration_s": 1.0},
        {"kind": "battery_failsafe", "after_s": 3.0, "action": "LAND"}])
    positions, ranges, texts = [], [], []
    while time.monotonic() - ap.boot < 3.5:
        msg = gcs.recv_match(type=["LOCAL_POSITION_NED", "DISTANCE_SENSOR", "STATUSTEXT"], blocking=True, timeout=0.3)
        t = time.monotonic() - ap.boot
        if msg is None:
            continue
        if msg.get_type() == "LOCAL_POSITION_NED":
            positions.append((t, msg.x, msg.y))
        elif msg.get_type() == "DISTANCE_SENSOR":
            ranges.append(t)
        else:
            texts.append(msg.text)

    # The position steps (the vehicle, holding its estimate, then drifts back some: PX4 would too).
    steps = [(round(b[0], 1), round(b[1] - a[1]), round(b[2] - a[2])) for a, b in zip(positions, positions[1:])
             if abs(b[1] - a[1]) + abs(b[2] - a[2]) > 1.0]
    assert [s[1:] for s in steps] == [(5, 0), (-5, 0), (0, -2)], steps  # the glitch, its end, the reset
    assert [abs(s[0] - t) < 0.2 for s, t in zip(steps, (1.0, 2.0, 2.5))] == [True] * 3, steps
    assert not [t for t in ranges if 1.1 < t < 1.9] and [t for t in ranges if 2.1 < t < 2.5]
    assert ap.mode == "LAND" and FlightRecord(ap.record).mode_changes()[-1][2] == "failsafe"
    assert any("Low battery" in t for t in texts)
