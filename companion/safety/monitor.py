"""The obstacle-aware safety checker: is the pad clear, and how do we know?

Evidence arrives from the perception threads (pad looks with their surface check, obstacle
detections projected onto the ground); the landing phases only ask `assess`. The answer is
blocked (hold now), not clear (do not descend, without holding yet) or clear, with the reason
in words short enough for a ground station's STATUSTEXT.

Rules, in order:
  1. a confirmed obstacle track (the class detector's, or the landing-zone check's: something
     standing above the ground or moving on it) whose footprint lies within the margin of the pad
     -> blocked;
  2. a moving track whose path over the prediction horizon enters the margin -> blocked;
  3. an image-plane hit (no ground projection possible) overlapping the pad's box -> blocked;
  4. the pad's surface differs from the printed pad (occlusion) -> blocked;
  5. another aircraft inside the pad's cylinder (ADSB_VEHICLE traffic) -> blocked;
  6. no evidence is not clearance: below the safe height, no recent usable look at the pad
     (pad lost, frame too dark, camera or detector stalled) -> not clear, then blocked.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from ..config import SafetyConfig
from ..estimation.obstacle_tracks import GroundFootprint, GroundTrack, GroundTracker
from ..geometry import polygon_distance, polygons_overlap
from .checker import SafetyVerdict
from .occlusion import PadSurfaceReport
from .overlap import pad_polygon_ne

IMAGE_HIT_MEMORY_S = 0.5
DARK_FRAME_GREY = 20.0
PREDICTION_STEPS = 8


@dataclass(frozen=True)
class PadLook:
    """One frame's view of the pad area, from the pad thread."""

    t: float
    pad_seen: bool
    brightness: float
    surface: PadSurfaceReport | None = None


class PadSafetyMonitor:
    def __init__(self, cfg: SafetyConfig, pad_size_m: float, pad_pose, detector_expected: bool, traffic=None,
                 context=None):
        """pad_pose(): the pad estimate now as ((north, east), heading rad), or None.
        detector_expected: an obstacle detector is configured, so its silence is a stall.
        traffic: a TrafficWatch (aircraft near the pad), or None; context: the landing's ContextBoard (where the pad
        is (NED, down = the ground) before the camera has found it, or None."""
        self.cfg = cfg
        self.traffic = traffic
        self.context = context
        self.pad_size_m = pad_size_m
        self.pad_pose = pad_pose
        self.detector_expected = detector_expected
        self.tracker = GroundTracker(cfg.confirm_detections, cfg.track_lost_after_s, cfg.track_memory_s)
        # The landing-zone check's findings: tracks of their own (the class detector's silence about
        # a thing without a class is not its absence), judged by the same rules.
        self.zone_tracker = GroundTracker(cfg.confirm_detections, cfg.track_lost_after_s, cfg.track_memory_s)
        self.last_zone_t = -math.inf
        self.zone_looks = self.zone_judged = 0
        self._lock = threading.Lock()
        self.last_look: PadLook | None = None
        self.last_clear_look_t = -math.inf  # pad seen, frame usable
        self.last_detector_t = -math.inf
        self.covered_since: float | None = None
        self.last_surface: PadSurfaceReport | None = None
        self.image_hits: list[tuple[float, str]] = []
        self.frames_seen = 0
        self.tracks_seen: dict[int, dict] = {}

    # ------------------------------------------------------------------ evidence in

    def add_look(self, look: PadLook) -> None:
        with self._lock:
            self.frames_seen += 1
            self.last_look = look
            if look.pad_seen and look.brightness > DARK_FRAME_GREY:
                self.last_clear_look_t = look.t
            s = look.surface
            if s is not None and s.judged:
                self.last_surface = s
                if s.covered_fraction >= self.cfg.occlusion_fraction:
                    self.covered_since = s.t if self.covered_since is None else self.covered_since
                else:
                    self.covered_since = None

    def add_detections(self, t: float, footprints: list[GroundFootprint], in_view=None,
                       image_hits: list[str] = ()) -> list[GroundTrack]:
        """One detector frame: footprints on the ground; image_hits: labels of detections that
        could not be put on the ground but overlap the pad's image box."""
        with self._lock:
            self.last_detector_t = t
            for label in image_hits:
                self.image_hits.append((t, label))
            self.image_hits = [h for h in self.image_hits if t - h[0] < IMAGE_HIT_MEMORY_S]
            confirmed = self.tracker.step(t, footprints, in_view)
            self._note_tracks(confirmed)
            return confirmed

    def add_zone(self, t: float, footprints: list[GroundFootprint], judged: bool, in_view=None) -> list[GroundTrack]:
        """One landing-zone check: footprints of what stands or moves in the zone. judged: the
        check could tell standing structure from ground in this frame (enough camera travel);
        where it could not, nothing it did not find counts as gone."""
        with self._lock:
            self.zone_looks += 1
            self.zone_judged += int(judged)
            self.last_zone_t = t
            confirmed = self.zone_tracker.step(t, footprints, in_view if judged else (lambda ne: False))
            self._note_tracks(confirmed, zone=True)
            return confirmed

    def _note_tracks(self, confirmed: list[GroundTrack], zone: bool = False) -> None:
        pad = self.pad_pose()
        if pad is None:
            return
        area = pad_polygon_ne(pad[0], pad[1], self.pad_size_m, 0.0)
        for tr in confirmed:
            d = polygon_distance(tr.footprint(), area)
            key = f"zone-{tr.id}" if zone else tr.id
            seen = self.tracks_seen.setdefault(key, {"label": tr.label, "closest_to_pad_m": d})
            seen["label"] = self.track_name(tr)
            seen["closest_to_pad_m"] = round(min(seen["closest_to_pad_m"], d), 3)
            seen["last_to_pad_m"] = round(d, 3)

    @staticmethod
    def track_name(tr: GroundTrack) -> str:
        """What a track is, in words: its class, or how tall the landing-zone check found it."""
        h = tr.height_m
        return f"object {h:.1f} m tall" if h is not None else tr.label

    def summary(self) -> dict:
        """What the monitor saw: confirmed tracks (label, closest and last distance to the pad's edge)."""
        with self._lock:
            out = {"tracks": {str(k): dict(v) for k, v in self.tracks_seen.items()}, "frames": self.frames_seen,
                   "zone_looks": self.zone_looks, "zone_judged": self.zone_judged}
        if self.traffic is not None:
            out["traffic"] = {k: dict(v) for k, v in self.traffic.seen.items()}
        return out

    # ------------------------------------------------------------------ verdict out

    def pad_area(self) -> np.ndarray | None:
        pose = self.pad_pose()
        if pose is None:
            return None
        centre, heading = pose
        return pad_polygon_ne(centre, heading, self.pad_size_m, self.cfg.margin_m)

    def assess(self, now: float, height_above_pad_m: float | None) -> SafetyVerdict:
        if not self.cfg.enabled:
            return SafetyVerdict(True)
        with self._lock:
            area = self.pad_area()
            if area is not None:
                tracks = self.tracker.confirmed() + self.zone_tracker.confirmed()
                for tr in tracks:
                    if polygons_overlap(tr.footprint(), area):
                        return SafetyVerdict(False, f"{self.track_name(tr)} #{tr.id} {self._where(tr)}", blocked=True,
                                             cause="obstacle")
                for tr in tracks:
                    eta = self._entry_time(tr, area)
                    if eta is not None:
                        return SafetyVerdict(False, f"{self.track_name(tr)} #{tr.id} heading for the pad, in {eta:.1f} s",
                                             blocked=True, cause="predicted")
            if self.image_hits:
                return SafetyVerdict(False, f"{self.image_hits[-1][1]} over the pad (image)", blocked=True, cause="obstacle")
            if self.covered_since is not None and self.last_surface is not None \
                    and self.last_surface.t - self.covered_since >= self.cfg.occlusion_confirm_s:
                pct = 100 * self.last_surface.covered_fraction
                return SafetyVerdict(False, f"pad occluded ({pct:.0f}% of it covered)", blocked=True, cause="occlusion")
        traffic = self._traffic(now)
        if traffic is not None:
            return traffic
        with self._lock:
            return self._evidence(now, height_above_pad_m)

    def _where(self, tr: GroundTrack) -> str:
        """On the pad, or how far inside the margin."""
        pose = self.pad_pose()
        d = polygon_distance(tr.footprint(), pad_polygon_ne(pose[0], pose[1], self.pad_size_m, 0.0)) if pose else 0.0
        return "on the pad" if d <= 0 else f"{max(self.cfg.margin_m - d, 0.0):.1f} m inside the margin"

    def _traffic(self, now: float) -> SafetyVerdict | None:
        if self.traffic is None:
            return None
        pad = self.context.latest.pad_expected_ned if self.context is not None else None
        if pad is None:
            return None
        pose = self.pad_pose()
        if pose is not None:
            pad = np.array([pose[0][0], pose[0][1], pad[2]])
        inside = self.traffic.intruders(now, np.asarray(pad, float))
        if not inside:
            return None
        a = min(inside, key=lambda i: i.distance_m)
        return SafetyVerdict(False, f"aircraft {a.name} {a.height_m:.0f} m up, {a.distance_m:.0f} m from the pad",
                             blocked=True, cause="traffic")

    def _entry_time(self, tr: GroundTrack, area: np.ndarray) -> float | None:
        """When the track's predicted footprint first enters the area, within the horizon."""
        horizon = self.cfg.prediction_horizon_s
        if horizon <= 0 or not tr.velocity_ne.any() or not polygons_overlap(tr.footprint(horizon), area):
            return None
        v = tr.velocity_ne
        for k in range(1, PREDICTION_STEPS + 1):
            dt = horizon * k / PREDICTION_STEPS
            box = tr.footprint() + v * dt
            if polygons_overlap(box, area):
                return dt
        return horizon

    def _evidence(self, now: float, height: float | None) -> SafetyVerdict:
        c = self.cfg
        if height is None or height >= c.safe_height_m or height < c.last_look_height_m:
            return SafetyVerdict(True)
        ages = [now - self.last_clear_look_t]
        if self.detector_expected:
            ages.append(now - self.last_detector_t)
        age = max(ages)
        if age <= c.evidence_max_age_s:
            return SafetyVerdict(True)
        why = self._why_no_evidence(now)
        if age > c.no_evidence_hold_s:
            since = "yet" if math.isinf(age) else f"for {age:.1f} s"
            return SafetyVerdict(False, f"no view of the pad {since}: {why}", blocked=True, cause="no_evidence")
        return SafetyVerdict(False, f"no recent view of the pad: {why}", blocked=False, cause="no_evidence")

    def _why_no_evidence(self, now: float) -> str:
        look = self.last_look
        if look is None or now - look.t > self.cfg.evidence_max_age_s:
            return "camera stalled"
        if look.brightness <= DARK_FRAME_GREY:
            return "frame too dark"
        if self.detector_expected and now - self.last_detector_t > self.cfg.evidence_max_age_s:
            return "obstacle detector stalled"
        return "pad not found"

