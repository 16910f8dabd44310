"""Obstacles tracked on the ground, in metres (the Ghost-YOLOv11n paper's Kalman tracking, moved to the ground
plane so that the vehicle's own motion does not look like the obstacle's).

Each track: a constant-velocity Kalman filter (filterpy) on the footprint centre [n, e, vn, ve],
and the latest footprint outline (the image box projected onto the ground, which keeps its
true orientation: an axis-aligned box in north/east would grow a car parked askew). Footprints are paired with tracks by Mahalanobis distance
(Hungarian assignment, scipy). A track counts only once confirmed by several detections; it is
dropped when its place has been in view for a while without a detection, and kept, frozen in
place, while its place is out of view: an obstacle the camera no longer sees is not gone.
Confirmation takes several detections within a short window, so that scattered false alarms
never make a track.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import cv2
import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment

from ..geometry import polygon_distance

GATE_CHI2_2DOF = 13.82  # 99.9 % for a 2-dimensional measurement
MIN_POSITION_NOISE_M = 0.15
RELATIVE_POSITION_NOISE = 0.15  # of the footprint's half-size: box edges wander with pose
ACCEL_NOISE_M_S2 = 1.5  # people start, stop and turn
MIN_SPEED_M_S = 0.2
SPEED_SIGMAS = 2.5
TRUNCATED_NOISE_FACTOR = 4.0
MAX_JUMP_M = 1.0
# A track is confirmed by enough detections close together in time (M of N): false alarms
# scattered over the view do not add up to an obstacle; a tentative track unseen this long goes.
CONFIRM_WINDOW_S = 0.6
CONFIRM_HIT_RATIO = 0.6  # and in at least this share of the detector's frames since it began
# A detection this many times larger or smaller than the track's last whole one is something else
# (false alarms come in all sizes); a box cut by the image border may be any smaller size.
MAX_SIZE_RATIO = 2.5
# A box cut by the image border says little about what it is a part of: it joins a confirmed
# track only if of the track's class and touching its outline, give or take this much plus how far
# the thing could have moved since (in flight, false alarms cut by the border, 0.5-1.2 m off a
# parked car, became the car's outline and put it in the pad's margin).
TRUNCATED_GAP_M = 0.4
TENTATIVE_TIMEOUT_S = 0.35
MAX_OBSTACLE_SPEED_M_S = 4.0
HEIGHT_MEMORY = 10  # measured heights a track keeps
MEASURED_VELOCITY_SIGMA_M_S = 0.3  # a velocity measured between frames (the landing-zone check's)


@dataclass(frozen=True)
class GroundFootprint:
    """One detection on the ground: its outline (a convex polygon, north/east metres) and what."""

    polygon: np.ndarray  # (N, 2)
    label: str
    score: float
    # Cut by the image border: it is there, but its centre moves as more of it comes into view.
    truncated: bool = False
    # Its height above the ground where measured (the landing-zone check's parallax), metres.
    height_m: float | None = None
    # Its velocity on the ground where measured (the landing-zone check's motion between frames), m/s.
    velocity_ne: np.ndarray | None = None

    @property
    def centre_ne(self) -> np.ndarray:
        lo, hi = self.polygon.min(axis=0), self.polygon.max(axis=0)
        return (lo + hi) / 2

    @property
    def radius_m(self) -> float:
        return float(np.max(np.linalg.norm(self.polygon - self.centre_ne, axis=1)))


class GroundTrack:
    _ids = itertools.count(1)

    def __init__(self, fp: GroundFootprint, t: float):
        self.id = next(self._ids)
        self.labels: dict[str, int] = {fp.label: 1}
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = np.array([fp.centre_ne[0], fp.centre_ne[1], 0.0, 0.0]).reshape(4, 1)
        kf.H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
        sigma = self._noise(fp)
        kf.R = np.eye(2) * sigma**2
        kf.P = np.diag([sigma**2, sigma**2, 1.5**2, 1.5**2])
        if fp.velocity_ne is not None:
            kf.x[2:4, 0] = fp.velocity_ne
            kf.P[2, 2] = kf.P[3, 3] = MEASURED_VELOCITY_SIGMA_M_S**2
        self.kf = kf
        self.outline = np.array(fp.polygon, float)  # the latest detection's outline on the ground
        self.outline_t = t
        self.t = t
        self.first_t = t
        self.last_seen_t = t
        self.hits = 1
        self.frames = 1  # detector frames since the track began
        self.hit_times = [t]
        self.confirmed = False
        self.score = fp.score
        self.heights: list[float] = [] if fp.height_m is None else [fp.height_m]

    @staticmethod
    def _noise(fp: GroundFootprint) -> float:
        sigma = max(MIN_POSITION_NOISE_M, RELATIVE_POSITION_NOISE * fp.radius_m)
        return sigma * TRUNCATED_NOISE_FACTOR if fp.truncated else sigma

    @property
    def label(self) -> str:
        return max(self.labels, key=self.labels.get)

    def predict(self, t: float) -> None:
        dt = t - self.t
        if dt <= 0:
            return
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt
        a = ACCEL_NOISE_M_S2**2
        q = np.zeros((4, 4))
        for p, v in ((0, 2), (1, 3)):
            q[p, p], q[p, v], q[v, p], q[v, v] = a * dt**4 / 4, a * dt**3 / 2, a * dt**3 / 2, a * dt**2
        self.kf.predict(F=f, Q=q)
        self.t = t

    def mahalanobis2(self, fp: GroundFootprint) -> float:
        y = np.asarray(fp.centre_ne, float).reshape(2, 1) - self.kf.H @ self.kf.x
        s = self.kf.H @ self.kf.P @ self.kf.H.T + np.eye(2) * self._noise(fp) ** 2
        return (y.T @ np.linalg.solve(s, y)).item()

    def update(self, fp: GroundFootprint, t: float) -> None:
        self.kf.R = np.eye(2) * self._noise(fp) ** 2
        if fp.velocity_ne is None:
            self.kf.update(np.asarray(fp.centre_ne, float).reshape(2, 1))
        else:
            sigma = self._noise(fp)
            self.kf.update(np.array([*fp.centre_ne, *fp.velocity_ne], float).reshape(4, 1),
                           R=np.diag([sigma**2, sigma**2, MEASURED_VELOCITY_SIGMA_M_S**2, MEASURED_VELOCITY_SIGMA_M_S**2]),
                           H=np.eye(4))
        # The outline is what was seen, as it was seen (a box cut by the border is exactly the
        # part in view, which is the part nearer the pad); the filter smooths the motion.
        self.outline = np.array(fp.polygon, float)
        self.outline_t = t
        self.labels[fp.label] = self.labels.get(fp.label, 0) + 1
        self.hits += 1
        self.hit_times = [h for h in self.hit_times if t - h <= CONFIRM_WINDOW_S] + [t]
        self.last_seen_t = t
        self.score = max(self.score, fp.score)
        if fp.height_m is not None:
            self.heights = (self.heights + [fp.height_m])[-HEIGHT_MEMORY:]

    @property
    def height_m(self) -> float | None:
        """Its measured height (the median of the latest), or None where never measured."""
        return float(np.median(self.heights)) if self.heights else None

    @property
    def position_ne(self) -> np.ndarray:
        return self.kf.x.ravel()[:2].copy()

    @property
    def velocity_ne(self) -> np.ndarray:
        """The velocity, only where it stands out of its noise (a standing person does not drift)."""
        v = self.kf.x.ravel()[2:4]
        sigma = float(np.sqrt(max(self.kf.P[2, 2], self.kf.P[3, 3])))
        speed = float(np.linalg.norm(v))
        if speed < max(MIN_SPEED_M_S, SPEED_SIGMAS * sigma):
            return np.zeros(2)
        return v.copy()

    @property
    def radius_m(self) -> float:
        centre = (self.outline.min(axis=0) + self.outline.max(axis=0)) / 2
        return float(np.max(np.linalg.norm(self.outline - centre, axis=1)))

    def footprint(self, after_s: float = 0.0) -> np.ndarray:
        """The outline (N, 2) now (the last one seen, moved on by the velocity since), or swept
        along the velocity over the next after_s."""
        box = self.outline + self.velocity_ne * max(self.t - self.outline_t, 0.0)
        if after_s <= 0:
            return box
        v = self.velocity_ne
        if not v.any():
            return box
        return cv2.convexHull(np.vstack([box, box + v * after_s]).astype(np.float32)).reshape(-1, 2).astype(float)


class GroundTracker:
    def __init__(self, confirm_hits: int = 3, lost_after_s: float = 1.0, memory_s: float = 30.0):
        self.confirm_hits = confirm_hits
        self.lost_after_s = lost_after_s
        self.memory_s = memory_s
        self.tracks: list[GroundTrack] = []

    def step(self, t: float, footprints: list[GroundFootprint], in_view=None) -> list[GroundTrack]:
        """Advance to time t with this frame's footprints. in_view(ne) says whether a ground
        point was inside this frame's view (None: everything was). Returns confirmed tracks."""
        seen_place = {}
        for tr in self.tracks:
            seen_place[tr.id] = in_view is None or in_view(tr.position_ne)
            if seen_place[tr.id] or not tr.confirmed:
                tr.predict(t)
            else:
                # Out of view: kept where it was last seen, neither moving nor growing vague
                # (no dead reckoning off the edge, no gate wide enough to catch anything).
                tr.kf.x[2:4] = 0.0
                tr.t = t
        unmatched = set(range(len(footprints)))
        if self.tracks and footprints:
            cost = np.array([[self._cost(tr, fp, t) for fp in footprints] for tr in self.tracks])
            for r, c in zip(*linear_sum_assignment(cost)):
                if cost[r, c] <= GATE_CHI2_2DOF:
                    self.tracks[r].update(footprints[c], t)
                    unmatched.discard(c)
        kept = []
        for tr in self.tracks:
            tr.frames += 1
            if not tr.confirmed and len(tr.hit_times) >= self.confirm_hits and tr.hits >= CONFIRM_HIT_RATIO * tr.frames:
                tr.confirmed = True
            unseen_for = t - tr.last_seen_t
            if seen_place[tr.id] and unseen_for > self.lost_after_s:
                continue  # its place is in view, and it is not there
            if unseen_for > self.memory_s or (not tr.confirmed and unseen_for > TENTATIVE_TIMEOUT_S):
                continue
            kept.append(tr)
        self.tracks = kept
        for c in sorted(unmatched):
            self.tracks.append(GroundTrack(footprints[c], t))
        return self.confirmed()

    @staticmethod
    def _cost(tr: GroundTrack, fp: GroundFootprint, t: float) -> float:
        """Mahalanobis distance, and never a jump further than something on foot or wheels
        could have gone since the track was last seen."""
        reach = MAX_JUMP_M + MAX_OBSTACLE_SPEED_M_S * (t - tr.last_seen_t) + tr.radius_m
        if np.linalg.norm(np.asarray(fp.centre_ne) - tr.position_ne) > reach:
            return 1e9
        ratio = fp.radius_m / max(tr.radius_m, 1e-3)
        if ratio > MAX_SIZE_RATIO or (ratio < 1 / MAX_SIZE_RATIO and not fp.truncated):
            return 1e9
        if fp.truncated and tr.confirmed:
            gap = TRUNCATED_GAP_M + MAX_OBSTACLE_SPEED_M_S * (t - tr.last_seen_t)
            if fp.label != tr.label or polygon_distance(fp.polygon, tr.footprint()) > gap:
                return 1e9
        return tr.mahalanobis2(fp)

    def confirmed(self) -> list[GroundTrack]:
        return [tr for tr in self.tracks if tr.confirmed]
