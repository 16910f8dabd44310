"""Aircraft near the pad: ADSB_VEHICLE reports (a ground observer node's tracks, a transponder
receiver's traffic) checked against a cylinder around the pad.

A ground node by the pad sees the landing vehicle as well as any intruder; the report nearest
to our own position, within the own-ship gate, is taken as ourselves (and its address is then
ignored while it stays near us), so that only other aircraft hold the descent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import TrafficConfig
from ..geometry import geodetic_to_ned
from ..vehicle.adsb import TrafficReport

OWN_SHIP_KEEP_FACTOR = 2.0  # a recognised own-ship address stays ours within this many gates
VERTICAL_WEIGHT = 0.5  # heights from a ground node are less certain than its bearings


@dataclass(frozen=True)
class Intruder:
    name: str
    distance_m: float  # horizontal, from the pad centre
    height_m: float  # above the pad


class TrafficWatch:
    def __init__(self, cfg: TrafficConfig, listener, own_fix):
        """listener: has reports(now, max_age_s); own_fix(): ((north, east, down) local NED,
        (lat_deg, lon_deg, alt_amsl_m)) of the vehicle now, or None."""
        self.cfg = cfg
        self.listener = listener
        self.own_fix = own_fix
        self.own_icao: int | None = cfg.own_icao
        self.seen: dict[str, dict] = {}

    def _local(self, r: TrafficReport, fix) -> np.ndarray:
        own_ned, ref = fix
        return np.asarray(own_ned, float) + geodetic_to_ned(r.latitude_deg, r.longitude_deg, r.altitude_m, ref)

    def intruders(self, now: float, pad_ned: np.ndarray) -> list[Intruder]:
        """Other aircraft inside the pad's cylinder now."""
        fix = self.own_fix()
        if fix is None:
            return []
        reports = self.listener.reports(now, self.cfg.max_age_s)
        own = np.asarray(fix[0], float)
        local = {r.icao: self._local(r, fix) for r in reports}

        def gap(p):
            d = p - own
            return math.hypot(math.hypot(d[0], d[1]), VERTICAL_WEIGHT * d[2])

        if self.cfg.own_icao is None:
            if self.own_icao is not None and (self.own_icao not in local or
                                              gap(local[self.own_icao]) > OWN_SHIP_KEEP_FACTOR * self.cfg.own_ship_gate_m):
                self.own_icao = None
            if self.own_icao is None and local:
                icao, p = min(local.items(), key=lambda kv: gap(kv[1]))
                if gap(p) <= self.cfg.own_ship_gate_m:
                    self.own_icao = icao
        out = []
        for r in reports:
            if r.icao == self.own_icao:
                continue
            p = local[r.icao]
            dist = float(np.hypot(*(p[:2] - pad_ned[:2])))
            height = float(pad_ned[2] - p[2])
            name = r.callsign or f"{r.icao:06X}"
            seen = self.seen.setdefault(name, {"closest_to_pad_m": dist})
            seen["closest_to_pad_m"] = round(min(seen["closest_to_pad_m"], dist), 2)
            if dist <= self.cfg.radius_m and -2.0 <= height <= self.cfg.ceiling_m:
                out.append(Intruder(name, dist, height))
        return out
