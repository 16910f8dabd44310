"""LANDING_TARGET over pymavlink: the autopilot's own precision landing flies, the companion
only says where the pad is (MAVSDK-Python has no API for this message).

Two dialects:
  px4        MAV_FRAME_LOCAL_NED, position_valid = 1, x/y/z = the pad in the autopilot's local
             frame (relative to its origin), q = the pad's heading; flown by PX4's precland
             (AUTO.PRECLAND, commanded with DO_SET_MODE 4/9).
  ardupilot  MAV_FRAME_BODY_FRD, position_valid = 1, x/y/z = the pad from the vehicle in the body
             frame (forward, right, down) with distance = their norm, and angle_x / angle_y the
             same line of sight as image angles, for older firmware; flown by LAND with
             PLND_ENABLED = 1, PLND_TYPE = 1 (MAVLink).
The link also reads the autopilot's HEARTBEAT, so the exact flight mode is known (MAVSDK has no
name for PX4's precland mode).
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from ..errors import LinkError
from ..geometry import rot_ned_from_body
from .mavlink2 import BackgroundLink, mavlink, open_side_connection

log = logging.getLogger(__name__)

COMPONENT_ID = 197  # MAV_COMP_ID_ONBOARD_COMPUTER3: MAVSDK's own link uses 195
HEARTBEAT_PERIOD_S = 1.0
COMMAND_TIMEOUT_S = 1.5
# A body-frame target must be below the vehicle; on the ground a held estimate may not be.
MIN_LINE_OF_SIGHT_DOWN_M = 0.05
PX4_MODES = {"HOLD": (4, 3), "LAND": (4, 6), "PRECLAND": (4, 9), "RTL": (4, 5)}
PX4_MODE_NAMES = {v: k for k, v in PX4_MODES.items()}


def url_problem(url: str, kind: str) -> str | None:
    """What is wrong with a connection URL (None: nothing). kind "mavsdk": udpin://HOST:PORT,
    udpout://HOST:PORT, tcpin:// / tcpout://, serial:///dev/X[:BAUD]; kind "pymavlink": udpin:HOST:PORT,
    udpout:HOST:PORT, udp:, tcp:, tcpin:, or a serial device /dev/X[,BAUD]."""
    import re

    if kind == "mavsdk":
        m = re.fullmatch(r"(udpin|udpout|tcpin|tcpout)://([^:/\s]*):(\d+)", url)
        serial = re.fullmatch(r"serial://(/dev/[^:\s]+|COM\d+)(:\d+)?", url)
        form = "udpin://HOST:PORT, udpout://HOST:PORT, tcpin://, tcpout:// or serial:///dev/DEVICE:BAUD"
    else:
        m = re.fullmatch(r"(udpin|udpout|udp|udpbcast|tcp|tcpin):([^:/\s]*):(\d+)", url)
        serial = re.fullmatch(r"(/dev/[^,\s]+|COM\d+)(,\d+)?", url)
        form = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device /dev/DEVICE[,BAUD]"
    if serial:
        return None
    if not m:
        return f"not a {kind} URL ({form})"
    if not 0 < int(m.group(3)) < 65536:
        return f"port {m.group(3)} is not between 1 and 65535"
    if m.group(1).endswith("out") and not m.group(2):
        return "an outgoing connection needs a host"
    return None


def pymavlink_url(mavsdk_url: str) -> str | None:
    """A second connection beside MAVSDK's: only where the autopilot serves several clients."""
    if mavsdk_url.startswith("udpout://"):
        return "udpout:" + mavsdk_url.removeprefix("udpout://")
    return None


class LandingTargetLink(BackgroundLink):
    def __init__(self, url: str | None, dialect: str, system_id: int = 1, link=None):
        self.url = url
        self.link = link
        self.dialect = dialect
        self.target_system = 1
        self.conn = None
        self.system_id = system_id
        self.mode: str | None = None
        self.mode_t = 0.0
        self.sent = 0
        self._acks: dict[int, int] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def open(self) -> None:
        self.conn = open_side_connection(self.url, self.link, COMPONENT_ID, "LANDING_TARGET",
                                         ("HEARTBEAT", "COMMAND_ACK", "CURRENT_MODE"), system_id=self.system_id)
        self._thread = threading.Thread(target=self._run, name="landing-target-rx", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                with self._lock:
                    self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                 mavlink.MAV_STATE_ACTIVE)
                next_hb = now + HEARTBEAT_PERIOD_S
            msg = self.conn.recv_match(type=["HEARTBEAT", "COMMAND_ACK", "CURRENT_MODE"], blocking=True, timeout=0.1)
            if msg is None:
                continue
            kind = msg.get_type()
            autopilot = msg.get_srcComponent() == 1
            # PX4 sends HEARTBEAT at 1 Hz only; CURRENT_MODE comes on every change (MavsdkLink asks for it).
            if autopilot and (kind == "CURRENT_MODE" or kind == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS):
                main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
                self.mode = PX4_MODE_NAMES.get((main, sub), f"{main}.{sub}")
                self.mode_t = time.monotonic()
            elif kind == "COMMAND_ACK":
                self._acks[msg.command] = msg.result

    def wait_heard(self, timeout_s: float = 5.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.mode is None:
            if time.monotonic() > deadline:
                raise LinkError(f"no autopilot heartbeat on the LANDING_TARGET connection '{self.url or 'MAVSDK'}'")
            time.sleep(0.05)

    def set_mode(self, mode: str) -> bool:
        """DO_SET_MODE to a PX4 mode by name; True once ACCEPTED."""
        main, sub = PX4_MODES[mode]
        self._acks.pop(mavlink.MAV_CMD_DO_SET_MODE, None)
        with self._lock:
            self.conn.mav.command_long_send(self.target_system, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, 0, 0, 0, 0)
        deadline = time.monotonic() + COMMAND_TIMEOUT_S
        while time.monotonic() < deadline:
            result = self._acks.get(mavlink.MAV_CMD_DO_SET_MODE)
            if result is not None:
                return result == mavlink.MAV_RESULT_ACCEPTED
            time.sleep(0.01)
        return False

    def send_target(self, pad_ned: np.ndarray, pad_heading: float, pose, capture_t: float) -> None:
        """One LANDING_TARGET for the pad estimate, in this link's dialect.

        pose: the vehicle's pose now (position NED, roll, pitch, yaw) for the body-frame dialect.
        capture_t: the time the estimate is for, on time.monotonic(): CLOCK_MONOTONIC, the clock
        MAVSDK's timesync answers with; PX4 stamps the target on arrival until timesync has
        converged (MavlinkTimesync::sync_stamp), so this is right either way."""
        time_usec = int(capture_t * 1e6)
        q = [math.cos(pad_heading / 2), 0.0, 0.0, math.sin(pad_heading / 2)]
        kind = mavlink.LANDING_TARGET_TYPE_VISION_FIDUCIAL
        if self.dialect == "px4":
            fields = (time_usec, 0, mavlink.MAV_FRAME_LOCAL_NED, 0.0, 0.0, 0.0, 0.0, 0.0,
                      float(pad_ned[0]), float(pad_ned[1]), float(pad_ned[2]), q, kind, 1)
        else:
            rel = np.asarray(pad_ned, float) - np.asarray(pose.position_ned, float)
            body = rot_ned_from_body(pose.roll, pose.pitch, pose.yaw).T @ rel
            if body[2] <= MIN_LINE_OF_SIGHT_DOWN_M:
                return  # the estimate has the pad level with the vehicle or above: no line of sight to give
            dist = float(np.linalg.norm(body))
            angle_x = math.atan2(body[1], body[2])  # image right
            angle_y = math.atan2(-body[0], body[2])  # image down (toward the tail)
            fields = (time_usec, 0, mavlink.MAV_FRAME_BODY_FRD, angle_x, angle_y, dist, 0.0, 0.0,
                      float(body[0]), float(body[1]), float(body[2]), q, kind, 1)
        with self._lock:
            self.conn.mav.landing_target_send(*fields)
        self.sent += 1
