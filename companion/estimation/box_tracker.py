"""Kalman tracking of detection boxes (the Ghost-YOLOv11n paper's §3.1.6), for pads and obstacles alike.

State [cx, cy, vx, vy, w, h] in pixels, constant velocity (filterpy). A track smooths its
boxes, bridges short dropouts by prediction, and rejects a box that lies too far from its
prediction (Mahalanobis gate). The multi-object tracker pairs boxes to tracks by the same
distance (Hungarian assignment, scipy).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment

GATE_CHI2_4DOF = 18.47  # 99.9 % for a 4-dimensional measurement
POSITION_NOISE_PX = 3.0
SIZE_NOISE_PX = 4.0
ACCEL_NOISE_PX_S2 = 200.0
# Sizes change by a fraction per second (approach, descent), so their noise scales with size.
SIZE_RATE_FRACTION_S = 0.6
RELATIVE_MEAS_NOISE = 0.02


def box_to_z(box) -> np.ndarray:
    x1, y1, x2, y2 = box
    return np.array([(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1], float)


def z_to_box(z) -> tuple[float, float, float, float]:
    cx, cy, w, h = (float(v) for v in z)
    return cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2


class BoxTrack:
    _ids = itertools.count(1)

    def __init__(self, box, t: float, label: str = ""):
        self.id = next(self._ids)
        self.label = label
        kf = KalmanFilter(dim_x=6, dim_z=4)
        z = box_to_z(box)
        kf.x = np.array([z[0], z[1], 0.0, 0.0, z[2], z[3]]).reshape(6, 1)
        kf.H = np.zeros((4, 6))
        kf.H[0, 0] = kf.H[1, 1] = kf.H[2, 4] = kf.H[3, 5] = 1.0
        kf.R = np.diag([POSITION_NOISE_PX**2] * 2 + [SIZE_NOISE_PX**2] * 2)
        kf.P = np.diag([POSITION_NOISE_PX**2] * 2 + [200.0**2] * 2 + [SIZE_NOISE_PX**2] * 2)
        self.kf = kf
        self.t = t
        self.hits = 1
        self.misses = 0

    def predict(self, t: float) -> None:
        dt = max(t - self.t, 0.0)
        if dt == 0:
            return
        f = np.eye(6)
        f[0, 2] = f[1, 3] = dt
        q = np.zeros((6, 6))
        a = ACCEL_NOISE_PX_S2**2
        for p, v in ((0, 2), (1, 3)):
            q[p, p], q[p, v], q[v, p], q[v, v] = a * dt**4 / 4, a * dt**3 / 2, a * dt**3 / 2, a * dt**2
        x = self.kf.x.ravel()
        q[4, 4] = (SIZE_RATE_FRACTION_S * max(x[4], 10.0) * dt) ** 2
        q[5, 5] = (SIZE_RATE_FRACTION_S * max(x[5], 10.0) * dt) ** 2
        self.kf.predict(F=f, Q=q)
        size = max(x[4], x[5])
        pos_noise = max(POSITION_NOISE_PX, RELATIVE_MEAS_NOISE * size)
        self.kf.R = np.diag([pos_noise**2] * 2 + [max(SIZE_NOISE_PX, RELATIVE_MEAS_NOISE * size) ** 2] * 2)
        self.t = t

    def mahalanobis2(self, box) -> float:
        z = box_to_z(box).reshape(4, 1)
        y = z - self.kf.H @ self.kf.x
        s = self.kf.H @ self.kf.P @ self.kf.H.T + self.kf.R
        return (y.T @ np.linalg.solve(s, y)).item()

    def update(self, box) -> bool:
        """Take a box at the current time; False (and ignored) if it fails the gate."""
        if self.mahalanobis2(box) > GATE_CHI2_4DOF:
            self.misses += 1
            return False
        self.kf.update(box_to_z(box).reshape(4, 1))
        self.hits += 1
        self.misses = 0
        return True

    def mark_missed(self) -> None:
        self.misses += 1

    @property
    def box(self) -> tuple[float, float, float, float]:
        x = self.kf.x.ravel()
        return z_to_box([x[0], x[1], x[4], x[5]])

    @property
    def velocity_px_s(self) -> np.ndarray:
        return self.kf.x.ravel()[2:4].copy()


@dataclass
class TrackerConfig:
    confirm_hits: int = 3
    max_misses: int = 10  # frames bridged by prediction before a track is dropped


class MultiBoxTracker:
    def __init__(self, cfg: TrackerConfig | None = None):
        self.cfg = cfg or TrackerConfig()
        self.tracks: list[BoxTrack] = []

    def step(self, t: float, boxes: list, labels: list[str] | None = None) -> list[BoxTrack]:
        """Advance to time t with this frame's boxes; returns the confirmed tracks."""
        labels = labels or [""] * len(boxes)
        for tr in self.tracks:
            tr.predict(t)
        unmatched = set(range(len(boxes)))
        if self.tracks and boxes:
            cost = np.array([[tr.mahalanobis2(b) if tr.label == lb else 1e9 for b, lb in zip(boxes, labels)]
                             for tr in self.tracks])
            rows, cols = linear_sum_assignment(cost)
            matched_tracks = set()
            for r, c in zip(rows, cols):
                if cost[r, c] <= GATE_CHI2_4DOF and self.tracks[r].update(boxes[c]):
                    unmatched.discard(c)
                    matched_tracks.add(r)
            for i, tr in enumerate(self.tracks):
                if i not in matched_tracks:
                    tr.mark_missed()
        else:
            for tr in self.tracks:
                tr.mark_missed()
        self.tracks = [tr for tr in self.tracks if tr.misses <= self.cfg.max_misses]
        for c in sorted(unmatched):
            self.tracks.append(BoxTrack(boxes[c], t, labels[c]))
        return self.confirmed()

    def confirmed(self) -> list[BoxTrack]:
        return [tr for tr in self.tracks if tr.hits >= self.cfg.confirm_hits]
