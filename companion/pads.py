"""Pad geometry: where each visual feature is on the pad, and how the pad is drawn.

Pad frame: origin at the pad centre (the landing point), x toward the pad heading, y to its
right, z down into the ground; the printed sheet has +x at its top edge and +y at its right.
The same drawing is what `make-pad` prints and what the simulator renders.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .config import ArucoMarker, ArucoPadConfig, PadConfig

# Default layout, as fractions of the pad side: the safety-aware landing paper's four corner markers, and a small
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
    def from_config(cls, cfg: ArucoPadConfig) -> ArucoPadGeometry:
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


# --------------------------------------------------------------------------- pattern pad (the A-YOLOX paper)
#
# The A-YOLOX paper's pad: a large square-and-circle pattern with six small patterns of the same
# structure inside. Each pattern is a black square frame with a black ring inscribed; the small
# ones carry a centre dot. Detector boxes are the boxes of the rings (circles: the same box at
# any yaw). Three small patterns form an isosceles triangle: the apex is the landing point (the
# pad centre), the apex-to-base-midpoint direction is the pad heading (+x).
#
# The small-pattern centres, as fractions of the pad side, pad frame (x to the heading, y to
# the right). Found by an optimiser (differential evolution) that maximised how far every other
# triple, and every other vertex taken as the apex, stays from the triangle's shape and scale
# over camera tilts up to 30 degrees (views from 0.8 m to 20 m with the triangle in a 1280x720
# frame). The triangle is wide (apex angle 89 deg, base / leg 1.40) so that no other vertex
# passes for the apex. tests/test_pattern_layout.py checks it with the run-time matcher.
PATTERN_MARKER_CENTRES = ((0.0, 0.0), (0.212, -0.208), (0.212, 0.208), (0.022, -0.231), (0.019, 0.287), (-0.233, -0.093))
PATTERN_TRIANGLE = (0, 1, 2)  # apex, base left, base right
# Outer pattern, fractions of the pad side: square frame at the sheet's edge, ring inside it.
OUTER_FRAME_WIDTH = 0.05
OUTER_RING_RADIUS = 0.44
OUTER_RING_WIDTH = 0.04
# Small pattern, fractions of its square's half-side (the half-side is a fraction of the pad side).
SMALL_HALF_SIDE = 0.06
SMALL_FRAME_WIDTH = 0.16
SMALL_RING_RADIUS = 0.78
SMALL_RING_WIDTH = 0.16
SMALL_DOT_RADIUS = 0.30


@dataclass(frozen=True)
class PatternPadGeometry:
    size_m: float = 1.0

    @classmethod
    def from_config(cls, cfg) -> PatternPadGeometry:
        return cls(cfg.size_m)

    @property
    def marker_centres_m(self) -> np.ndarray:
        """(6, 2) pad-frame x, y of the small patterns, metres."""
        return np.array(PATTERN_MARKER_CENTRES, dtype=np.float64) * self.size_m

    @property
    def marker_ring_radius_m(self) -> float:
        return SMALL_RING_RADIUS * SMALL_HALF_SIDE * self.size_m

    @property
    def pad_ring_radius_m(self) -> float:
        return OUTER_RING_RADIUS * self.size_m

    @property
    def triangle(self) -> tuple[int, int, int]:
        return PATTERN_TRIANGLE

    def triangle_shape(self) -> tuple[float, float]:
        """(base / leg, leg / small-ring diameter) of the isosceles triangle."""
        c = self.marker_centres_m
        a, b1, b2 = (c[i] for i in PATTERN_TRIANGLE)
        leg = (np.linalg.norm(b1 - a) + np.linalg.norm(b2 - a)) / 2
        return float(np.linalg.norm(b1 - b2) / leg), float(leg / (2 * self.marker_ring_radius_m))

    def draw(self, px_per_m: float) -> np.ndarray:
        """Grey image of the pad, top edge = +x (heading), at px_per_m (anti-aliased)."""
        side = int(round(self.size_m * px_per_m))
        img = np.full((side, side), 255, np.uint8)
        k = px_per_m
        shift = 4
        f = float(1 << shift)

        def px(x_m, y_m):  # pad (x, y) -> fixed-point pixel (col, row)
            return (int(round((y_m + self.size_m / 2) * k * f)), int(round((self.size_m / 2 - x_m) * k * f)))

        def square_frame(cx, cy, half, width):
            outer = [px(cx + half, cy - half), px(cx + half, cy + half), px(cx - half, cy + half), px(cx - half, cy - half)]
            h2 = half - width
            inner = [px(cx + h2, cy - h2), px(cx + h2, cy + h2), px(cx - h2, cy + h2), px(cx - h2, cy - h2)]
            cv2.fillPoly(img, [np.array(outer, np.int32)], 0, cv2.LINE_AA, shift)
            cv2.fillPoly(img, [np.array(inner, np.int32)], 255, cv2.LINE_AA, shift)

        def disc(cx, cy, r, value):
            cv2.circle(img, px(cx, cy), int(round(r * k * f)), value, -1, cv2.LINE_AA, shift)

        L = self.size_m
        square_frame(0.0, 0.0, L / 2, OUTER_FRAME_WIDTH * L)
        disc(0.0, 0.0, OUTER_RING_RADIUS * L, 0)
        disc(0.0, 0.0, (OUTER_RING_RADIUS - OUTER_RING_WIDTH) * L, 255)
        a = SMALL_HALF_SIDE * L
        for cx, cy in self.marker_centres_m:
            square_frame(cx, cy, a, SMALL_FRAME_WIDTH * a)
            disc(cx, cy, SMALL_RING_RADIUS * a, 0)
            disc(cx, cy, (SMALL_RING_RADIUS - SMALL_RING_WIDTH) * a, 255)
            disc(cx, cy, SMALL_DOT_RADIUS * a, 0)
        return img


def pad_geometry_of(pad: PadConfig):
    """The geometry of a configured pad (one place to add pad types)."""
    if pad.type == "aruco":
        return ArucoPadGeometry.from_config(pad.aruco)
    if pad.type == "pattern":
        return PatternPadGeometry.from_config(pad.pattern)
    raise ValueError(f"unknown pad type {pad.type!r}")
