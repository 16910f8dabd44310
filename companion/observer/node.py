"""The observer node's loop: frame -> drone detections -> silhouettes and ranges -> air tracks
-> ADSB_VEHICLE reports. Runs on a ground computer beside the pad (`companion observe`), and in
`companion sim` as the simulated node's software, unchanged.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import time
from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import CameraModel
from ..config import LoadedObserver
from ..estimation.air_tracks import AirMeasurement, AirTrack, AirTracker
from ..geometry import ned_to_geodetic, rot_ned_from_sky_camera
from ..perception.onnx_models import OnnxDetector
from ..sensors.frames import Frame, FrameSource
from ..vehicle.adsb import AdsbPublisher
from .measure import measure

log = logging.getLogger(__name__)

FRAME_TIMEOUT_S = 2.0
REPORT_MAX_AGE_S = 1.0  # a track unmeasured for longer is not reported (until seen again or dropped)
MAX_AHEAD_S = 0.5  # reports carry a track on along its velocity for at most this long


def make_drone_detector(loaded: LoadedObserver) -> OnnxDetector:
    d = loaded.observer.detector
    threads = min(d.threads, len(os.sched_getaffinity(0)))
    return OnnxDetector(loaded.model_path, list(d.labels), d.format, threads, d.score_threshold, wanted=set(d.classes),
                        input_size=d.input_size)


def distinct_drones(dets: list) -> list:
    """One detection per drone: a box whose centre lies inside a stronger box is a part of the
    same drone (a rotor, a second box the NMS let through), not another one."""
    kept = []
    for d in sorted(dets, key=lambda d: -d.score):
        cx, cy = (d.box[0] + d.box[2]) / 2, (d.box[1] + d.box[3]) / 2
        if not any(k.box[0] <= cx <= k.box[2] and k.box[1] <= cy <= k.box[3] for k in kept):
            kept.append(d)
    return kept


@dataclass(frozen=True)
class TrackReport:
    """A confirmed track as published: where (NED from the camera, and WGS84) and how it moves."""

    track_id: int
    icao: int
    t: float
    offset_ned: np.ndarray
    velocity_ned: np.ndarray
    latitude_deg: float
    longitude_deg: float
    altitude_amsl_m: float

    @property
    def height_m(self) -> float:
        return float(-self.offset_ned[2])


class ObserverNode:
    def __init__(self, loaded: LoadedObserver, detector=None, publisher: AdsbPublisher | None = None):
        cfg = loaded.observer
        self.cfg = cfg
        self.camera = CameraModel.from_config(loaded.camera)
        p = cfg.pointing
        self.rot_ned_from_cam = rot_ned_from_sky_camera(p.elevation_deg, p.azimuth_deg, p.roll_deg)
        self.ref = (cfg.position.latitude_deg, cfg.position.longitude_deg, cfg.position.altitude_amsl_m)
        self.detector = detector if detector is not None else make_drone_detector(loaded)
        o = cfg.output
        self.publisher = publisher if publisher is not None else AdsbPublisher(o.urls, o.system_id, o.component_id,
                                                                               o.icao_base, o.callsign_prefix)
        self.tracker = AirTracker(cfg.tracking)
        self._last_sent: dict[int, float] = {}
        self._known: set[int] = set()
        self.frames_processed = 0
        self.measurements: list[AirMeasurement] = []  # the last frame's
        self.reports: list[TrackReport] = []  # everything published, for the caller's table

    def process(self, frame: Frame) -> list[AirTrack]:
        """One frame in; the confirmed tracks after it."""
        dets = distinct_drones(self.detector.detect(frame.image, frame.timestamp))
        grey = cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY)
        ms = [measure(self.camera, self.rot_ned_from_cam, grey, d.box, frame.timestamp, self.cfg.drone_width_m, d.score)
              for d in dets]
        self.measurements = [m for m in ms if m is not None]
        tracks = self.tracker.step(frame.timestamp, self.measurements)
        self.frames_processed += 1
        ids = {tr.id for tr in tracks}
        for tr in tracks:
            if tr.id not in self._known:
                log.info("track %s: confirmed, %.1f m up, %.1f m away", self.publisher.callsign_of(tr.id),
                         -tr.position[2], float(np.linalg.norm(tr.position)))
        for gone in self._known - ids:  # a confirmed track stays confirmed until it is dropped
            log.info("track %s: lost, dropped", self.publisher.callsign_of(gone))
            self._last_sent.pop(gone, None)
        self._known = ids
        return tracks

    def publish(self, now: float, tracks: list[AirTrack]) -> list[TrackReport]:
        """ADSB_VEHICLE for each confirmed track that is due (output.rate_hz), at its position now."""
        self.publisher.heartbeat(now)
        out = []
        period = 1.0 / self.cfg.output.rate_hz
        for tr in tracks:
            age = now - tr.last_measured_t
            if age > REPORT_MAX_AGE_S or now - self._last_sent.get(tr.id, -math.inf) < period:
                continue  # unseen for a while: the receivers keep its last report as long as they trust it
            self._last_sent[tr.id] = now
            pos = tr.reported_position(now, MAX_AHEAD_S)
            vel = tr.measured_state[3:]
            lat, lon, alt = ned_to_geodetic(pos, self.ref)
            self.publisher.send(tr.id, lat, lon, alt, vel, age)
            r = TrackReport(tr.id, self.publisher.icao_of(tr.id), now, pos, vel, lat, lon, alt)
            self.reports.append(r)
            out.append(r)
        return out

    async def run(self, frames: FrameSource, stop: asyncio.Event, duration_s: float | None = None) -> None:
        """Process frames at detector.rate_hz until stop is set (or duration_s has passed)."""
        start = time.monotonic()
        period = 1.0 / self.cfg.detector.rate_hz
        seq, last = 0, -math.inf
        while not stop.is_set():
            if duration_s is not None and time.monotonic() - start >= duration_s:
                return
            frame = await frames.next_frame(seq, timeout=FRAME_TIMEOUT_S)
            if frame is None:
                log.warning("no frame from the camera for %.0f s", FRAME_TIMEOUT_S)
                continue
            seq = frame.seq
            if frame.timestamp - last < period * 0.9:
                continue
            last = frame.timestamp
            tracks = await asyncio.to_thread(self.process, frame)
            self.publish(time.monotonic(), tracks)

    def close(self) -> None:
        self.publisher.close()
