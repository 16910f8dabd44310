"""ADSB_VEHICLE over pymavlink: the ground node's reports out, the landing companion's traffic in.

A ground station (QGroundControl) draws every ADSB_VEHICLE it hears on its map as traffic, so the
node's tracks appear there with no plugin; the landing companion hears the same messages and
treats an aircraft near the pad as an obstacle.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

from .mavlink2 import BackgroundLink, mavlink, open_side_connection

log = logging.getLogger(__name__)

HEARTBEAT_PERIOD_S = 1.0
ICAO_TRACK_SPAN = 4096  # synthetic addresses: base + track number modulo this
REPORT_FLAGS = (mavlink.ADSB_FLAGS_VALID_COORDS | mavlink.ADSB_FLAGS_VALID_ALTITUDE | mavlink.ADSB_FLAGS_VALID_HEADING
                | mavlink.ADSB_FLAGS_VALID_VELOCITY | mavlink.ADSB_FLAGS_VALID_CALLSIGN
                | mavlink.ADSB_FLAGS_VERTICAL_VELOCITY_VALID)
NO_SQUAWK = 0


@dataclass(frozen=True)
class TrafficReport:
    """One ADSB_VEHICLE, as heard."""

    icao: int
    callsign: str
    latitude_deg: float
    longitude_deg: float
    altitude_m: float  # AMSL (geometric or pressure, as the sender says)
    velocity_ne: tuple[float, float]  # m/s
    climb_m_s: float
    emitter_type: int
    received_t: float  # monotonic clock of the listener
    age_at_send_s: float  # tslc: time since the sender last measured it
    source_system: int

    @property
    def measured_t(self) -> float:
        return self.received_t - self.age_at_send_s


class AdsbPublisher:
    """Sends ADSB_VEHICLE for each track, and a heartbeat as an ADS-B component, on every URL."""

    def __init__(self, urls, system_id: int, component_id: int, icao_base: int, callsign_prefix: str):
        self.conns = [open_side_connection(u, None, component_id, "ADSB output", system_id=system_id) for u in urls]
        self.icao_base = icao_base
        self.callsign_prefix = callsign_prefix
        self.sent = 0
        self._next_hb = 0.0

    def icao_of(self, track_id: int) -> int:
        return (self.icao_base + track_id % ICAO_TRACK_SPAN) & 0xFFFFFF

    def callsign_of(self, track_id: int) -> str:
        return f"{self.callsign_prefix}{track_id % 10000:04d}"[:8]

    def heartbeat(self, now: float) -> None:
        if now < self._next_hb:
            return
        self._next_hb = now + HEARTBEAT_PERIOD_S
        for c in self.conns:
            c.mav.heartbeat_send(mavlink.MAV_TYPE_ADSB, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)

    def send(self, track_id: int, lat_deg: float, lon_deg: float, alt_amsl_m: float, vel_ned, age_s: float) -> None:
        vn, ve, vd = (float(v) for v in vel_ned)
        speed = math.hypot(vn, ve)
        heading_cdeg = int(round(math.degrees(math.atan2(ve, vn)) % 360 * 100)) % 36000
        args = (self.icao_of(track_id), int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)),
                mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC, int(round(alt_amsl_m * 1000)), heading_cdeg,
                min(int(round(speed * 100)), 65535), max(min(int(round(-vd * 100)), 32767), -32768),
                self.callsign_of(track_id).encode(), mavlink.ADSB_EMITTER_TYPE_UAV, min(int(age_s), 255), REPORT_FLAGS,
                NO_SQUAWK)
        for c in self.conns:
            c.mav.adsb_vehicle_send(*args)
        self.sent += 1

    def close(self) -> None:
        for c in self.conns:
            c.close()


class TrafficListener(BackgroundLink):
    """Keeps the latest ADSB_VEHICLE per ICAO address heard on one connection (a thread)."""

    def __init__(self, url: str | None, system_id: int = 1, component_id: int = 196, link=None):
        self.url = url
        self.link = link
        self.system_id = system_id
        self.component_id = component_id
        self.conn = None
        self.heard = 0
        self._reports: dict[int, TrafficReport] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def open(self) -> "TrafficListener":
        self.conn = open_side_connection(self.url, self.link, self.component_id, "traffic", ("ADSB_VEHICLE",),
                                         system_id=self.system_id)
        self._thread = threading.Thread(target=self._run, name="traffic", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb and self.url is not None and self.url.startswith("udpout"):  # tells a udpin peer where to send
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                             mavlink.MAV_STATE_ACTIVE)
                next_hb = now + HEARTBEAT_PERIOD_S
            msg = self.conn.recv_match(type="ADSB_VEHICLE", blocking=True, timeout=0.1)
            if msg is None:
                continue
            self.add(msg, time.monotonic())

    def add(self, msg, received_t: float) -> TrafficReport | None:
        if not msg.flags & mavlink.ADSB_FLAGS_VALID_COORDS or not msg.flags & mavlink.ADSB_FLAGS_VALID_ALTITUDE:
            return None
        h = math.radians(msg.heading / 100.0)
        speed = msg.hor_velocity / 100.0 if msg.flags & mavlink.ADSB_FLAGS_VALID_VELOCITY else 0.0
        climb = msg.ver_velocity / 100.0 if msg.flags & mavlink.ADSB_FLAGS_VERTICAL_VELOCITY_VALID else 0.0
        callsign = msg.callsign.decode(errors="replace") if isinstance(msg.callsign, bytes) else str(msg.callsign)
        r = TrafficReport(int(msg.ICAO_address), callsign.rstrip("\x00 "), msg.lat / 1e7, msg.lon / 1e7,
                          msg.altitude / 1000.0, (speed * math.cos(h), speed * math.sin(h)), climb, int(msg.emitter_type),
                          received_t, float(msg.tslc), msg.get_srcSystem())
        with self._lock:
            self._reports[r.icao] = r
            self.heard += 1
        return r

    def reports(self, now: float, max_age_s: float) -> list[TrafficReport]:
        with self._lock:
            self._reports = {k: r for k, r in self._reports.items() if now - r.measured_t <= max_age_s}
            return list(self._reports.values())
