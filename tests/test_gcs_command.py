"""The ground station starts the landing: a COMMAND_LONG addressed to the companion, routed by
the (fake) autopilot, ACKed by the companion; a command it cannot act on is DENIED."""

import socket
import threading
import time

import pytest
from pymavlink import mavutil

from companion.landing.phases import Phase
from companion.vehicle.gcs_commands import COMPANION_COMPONENT, CommandListener

from .conftest import fly

pytestmark = pytest.mark.sim  # landings triggered by the ground station, flown against the fake autopilot

mavlink = mavutil.mavlink
MAV_CMD_USER_1 = 31010


class GroundStation(threading.Thread):
    """A pymavlink ground station: heartbeats, then the command (re-sent each second, as a GCS
    does) until it is ACKed."""

    def __init__(self, url: str, send_after_s: float):
        super().__init__(daemon=True)
        self.url = url
        self.send_after_s = send_after_s
        self.acks: list[tuple[float, int, int, int]] = []
        self.sent_t: float | None = None
        self.stop = threading.Event()

    def run(self):
        conn = mavutil.mavlink_connection(self.url, source_system=255, source_component=190)
        start = time.monotonic()
        next_hb = next_cmd = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_hb = now + 1.0
            if not self.acks and now - start > self.send_after_s and now >= next_cmd:
                conn.mav.command_long_send(1, COMPANION_COMPONENT, MAV_CMD_USER_1, 0, 0, 0, 0, 0, 0, 0, 0)
                self.sent_t = self.sent_t or now
                next_cmd = now + 1.0
            msg = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.05)
            if msg is not None and msg.command == MAV_CMD_USER_1 and msg.target_system == 255:
                self.acks.append((time.monotonic(), msg.result, msg.get_srcSystem(), msg.get_srcComponent()))
        conn.close()


def test_the_ground_stations_command_starts_the_landing():
    gcs = {}

    def started(vehicle):
        gcs["station"] = GroundStation(f"udpout:127.0.0.1:{vehicle.port}", send_after_s=4.0)
        gcs["station"].start()

    out = fly("gcs_command", on_started=started)
    station = gcs["station"]
    station.stop.set()
    station.join(timeout=3)
    assert station.acks, "no COMMAND_ACK reached the ground station"
    t_ack, result, sysid, compid = station.acks[0]
    assert result == mavlink.MAV_RESULT_ACCEPTED and (sysid, compid) == (1, COMPANION_COMPONENT)
    rec = out.record
    # Nothing was commanded before the command: no setpoint, no mode change asked.
    assert not [s for s in rec.setpoints() if s[0] < station.sent_t]
    assert not [c for c in rec.commands() if c[0] < station.sent_t and c[1] == mavlink.MAV_CMD_DO_SET_MODE]
    routed = [r for r in rec.raw["routed"] if r[1] in ("COMMAND_LONG", "COMMAND_ACK")]
    assert routed  # through the autopilot, both ways
    phases = [t.phase for t in out.result.transitions]
    assert phases[0] is Phase.WAIT_TRIGGER and phases[1] is Phase.GPS_RETURN
    assert out.result.outcome is Phase.LANDED and out.landing_error_m <= 0.05


def test_a_command_the_companion_cannot_act_on_is_denied():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    listener = CommandListener(f"udpin:127.0.0.1:{port}", MAV_CMD_USER_1, lambda: (False, "vehicle is not flying"))
    listener.open()
    station = GroundStation(f"udpout:127.0.0.1:{port}", send_after_s=0.2)
    station.start()
    deadline = time.monotonic() + 5
    while not station.acks and time.monotonic() < deadline:
        time.sleep(0.05)
    station.stop.set()
    station.join(timeout=2)
    listener.close()
    assert station.acks and station.acks[0][1] == mavlink.MAV_RESULT_DENIED
    assert not listener.accepted.is_set()
