"""Pad geometry: where each visual feature is on the pad, and how the pad is drawn.

Pad frame: origin at the pad centre (the landing point), x toward the pad heading, y to its
right, z down into the ground; the printed sheet has +x at its top edge and +y at its right.
The same drawing is what `make-pad` prints and what the simulator renders.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .config import ArucoMarker, ArucoPadConfig

# Default layout, as fractions of the pad side: seed 001's four corner markers, and a small
# centre marker so that one marker stays fully in view for the last metre of descent.
CORNER_MARKER_FRACTION = 1.0 / 3.0
EDGE_MARGIN_FRACTION = 1.0 / 24.0
CENTRE_MARKER_FRACTION = 1.0 / 6.0


def default_aruco_markers(size_m: float) -> tuple[ArucoMarker, ...]:
    s = CORNER_MARKER_FRACTION * size_m
    c = size_m / 2 - EDGE_MARGIN_FRACTION * size_m - s / 2
    corners = [(c, -c), (c, c), (-c, c), (-c, -c)]  # front-left, front-right, back-right, back-left
    markers = [ArucoMarker(id=i, x_m=x, y_m=y, size_m=s) for i, (x, y) in enumerate(corners)]
    markers.append(ArucoMarker(id=4, x_m=0.0, y_m=0.0, size_m=CENTRE_MARKER_FRACTION * size_m))
    return tuple(markers)


@dataclass(frozen=True)
class ArucoPadGeometry:
    dictionary_name: str
    size_m: float
    markers: tuple[ArucoMarker, ...]

    @classmethod
    def from_config(cls, cfg: ArucoPadConfig) -> "ArucoPadGeometry":
        return cls(cfg.dictionary, cfg.size_m, cfg.markers or default_aruco_markers(cfg.size_m))

    @property
    def dictionary(self):
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary_name))

    @property
    def ids(self) -> frozenset[int]:
        return frozenset(m.id for m in self.markers)

    def marker(self, marker_id: int) -> ArucoMarker:
        for m in self.markers:
            if m.id == marker_id:
                return m
        raise KeyError(marker_id)

    def corner_points(self, marker_id: int) -> np.ndarray:
        """The marker's 4 corners in the pad frame (z=0), in ArUco's order TL, TR, BR, BL."""
        m = self.marker(marker_id)
        h = m.size_m / 2
        return np.array(
            [
                [m.x_m + h, m.y_m - h, 0.0],
                [m.x_m + h, m.y_m + h, 0.0],
                [m.x_m - h, m.y_m + h, 0.0],
                [m.x_m - h, m.y_m - h, 0.0],
            ],
            dtype=np.float64,
        )

    def draw(self, px_per_m: float) -> np.ndarray:
        """Grey image of the pad, top edge = +x (heading), at px_per_m."""
        side = int(round(self.size_m * px_per_m))
        img = np.full((side, side), 255, np.uint8)
        d = self.dictionary
        for m in self.markers:
            n = int(round(m.size_m * px_per_m))
            marker = cv2.aruco.generateImageMarker(d, m.id, n)
            # pad (x, y) -> pixel (col, row): col = (y + L/2) * k, row = (L/2 - x) * k
            col0 = int(round((m.y_m - m.size_m / 2 + self.size_m / 2) * px_per_m))
            row0 = int(round((self.size_m / 2 - m.x_m - m.size_m / 2) * px_per_m))
            img[row0 : row0 + n, col0 : col0 + n] = marker
        return img
