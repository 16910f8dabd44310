"""The MAVLink-rendered camera (`--camera render:mavlink`) against autopilot behaviours seen on
PX4 SITL: a clock that runs at its own rate, and the simulator's ground truth next to the
autopilot's estimate."""

import threading
import time

import numpy as np
import pytest

from companion.geometry import geodetic_to_ned
from sitl.autopilot import FakeAutopilot
from sitl.mavlink_camera import POSE_SOURCE_TRUTH, ClockMap, MavlinkRenderSource
from sitl.scenario import Scenario


def test_clock_map_follows_a_clock_that_runs_slow():
    """PX4's lockstep clock fell 0.5-1.1 s behind the wall clock in a 2-minute flight: the offset
    of the least delayed message changes all the time, and the map must follow it."""
    rng = np.random.default_rng(3)
    clock = ClockMap()
    for i in range(6000):  # 2 min at 50 Hz, the autopilot's clock at 0.99 of the wall clock
        t = i * 0.02
        clock.add(t + rng.exponential(0.01) + (0.2 if rng.random() < 0.05 else 0.0), 0.99 * t + 7.0)
    true_offset = 120.0 - (0.99 * 120.0 + 7.0)
    assert abs(clock.offset_at(120.0) - true_offset) < 0.01


def test_clock_map_starts_again_after_a_clock_reset():
    clock = ClockMap()
    for i in range(200):
        clock.add(i * 0.02, 50.0 + i * 0.02)
    for i in range(200, 300):
        clock.add(i * 0.02, (i - 200) * 0.02)  # the autopilot rebooted: its clock starts at 0
    assert abs(clock.offset_at(6.0) - 4.0) < 0.01


@pytest.fixture
def fake_autopilot():
    started = []

    def start(**autopilot):
        ap = FakeAutopilot(Scenario(name="unit", autopilot=autopilot), (2.0, 1.0), 0.0, (0.0, 0.0, -8.0), 0.0)
        stop = threading.Event()
        th = threading.Thread(target=ap.run, args=(stop.is_set,), daemon=True)
        th.start()
        started.append((stop, th))
        return ap

    yield start
    for stop, th in started:
        stop.set()
        th.join(timeout=3)


@pytest.mark.sim
def test_frames_are_stamped_right_on_a_slow_autopilot_clock_and_drawn_from_the_truth(fake_autopilot, demo_mission):
    ap = fake_autopilot(clock_rate=0.95)
    source = MavlinkRenderSource(f"udpout:127.0.0.1:{ap.port}", demo_mission)
    source.start()
    try:
        assert source.pose_source == POSE_SOURCE_TRUTH
        ages = []
        t0 = time.monotonic()
        seq = 0
        while time.monotonic() - t0 < 7.0:
            frame = source.wait_newer(seq, 1.0)
            assert frame is not None
            seq = frame.seq
            if time.monotonic() - t0 > 5.0:
                ages.append(frame.arrival - frame.timestamp)
        # The pose is at most one truth message old (50 Hz) plus rendering: a frame stamped on
        # the smallest offset ever seen would be 0.05 x 5 s = 0.25 s too old by now.
        assert 0.0 <= float(np.median(ages)) < 0.06, ages[:5]
        offset = source.true_offset_from_pad()
        assert offset is not None
        pad = demo_mission.mission.pad
        home = (ap.sc.home.latitude_deg, ap.sc.home.longitude_deg, ap.sc.home.altitude_amsl_m)
        pad_ned = geodetic_to_ned(pad.latitude_deg, pad.longitude_deg, home[2], home)
        assert abs(offset[0] - float(np.hypot(*pad_ned[:2]))) < 0.05 and abs(offset[1] - 8.0) < 0.1
    finally:
        source.stop()
