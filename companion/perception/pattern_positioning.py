"""The A-YOLOX paper's high- and low-altitude positioning (§3.3) on the pattern pad's detector boxes.

- Switching rule: N boxes in the frame (outer and small patterns together); N < 4 or N > 7 ->
  the high-altitude algorithm, 4 <= N <= 7 -> the low-altitude algorithm.
- High altitude (Algorithm 1): one outer box is the target; several are scored
  S = 0.5 * A + P, with A the box area divided by the largest outer box's area in the frame (so
  that A, like the confidence P, lies in 0..1), and the best wins. Offsets dx, dy from the image
  centre.
- Low altitude: the isosceles triangle of small patterns. For every triple of small-pattern
  boxes, and each choice of apex, three numbers: how unequal the legs are, base / leg against
  the pad's, and leg / ring diameter against the pad's (the scale cue that keeps the other
  triples apart). The triple within TRIANGLE_TOLERANCE is the triangle; the apex is the landing
  point; theta is the angle between apex->base midpoint and the image's vertical axis (Eq. 5,
  signed here, positive clockwise in the image, so that a controller can turn the right way).

Tilt distorts the triangle. With the vehicle's attitude known (always, in flight) the box
centres are first turned into the view of a level camera (`level_boxes`): a level pad seen
straight down is only rotated and scaled, so the tolerance can be tight (LEVELLED_TOLERANCE).
Without an attitude, the raw image is matched with TRIANGLE_TOLERANCE (good to 20 deg of tilt).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..geometry import level_rays

LOW_ALTITUDE_MIN_BOXES = 4
LOW_ALTITUDE_MAX_BOXES = 7
HIGH_ALTITUDE_AREA_WEIGHT = 0.5
# Accepted deviation of a triple from the pad's triangle: leg asymmetry |l1 - l2| / mean leg,
# relative error of base / leg, relative error of leg / ring diameter.
# On boxes levelled with the attitude (in flight): a level pad seen straight down is only turned
# and scaled, so the shape can be held tight; the scale cue is loose (a levelled box's size is an
# approximation). tests/test_pattern_layout.py: found from every view up to 30 deg of tilt and
# 0.8 m, and no other triple, nor another vertex as apex, within it.
LEVELLED_TOLERANCE = (0.08, 0.06, 0.35)
# On raw boxes (no attitude known): tilt itself distorts the triangle. This tolerance holds the
# same guarantee up to 20 deg of tilt from 1.5 m; at 30 deg close up some other triple comes
# nearer than the distorted triangle itself, so no tolerance could.
TRIANGLE_TOLERANCE = (0.18, 0.057, 0.068)


@dataclass(frozen=True)
class Box:
    x1: float
    y1: float
    x2: float
    y2: float
    score: float
    truncated: bool = False  # cut by the edge of the frame or of the window looked at

    @property
    def centre(self) -> np.ndarray:
        return np.array([(self.x1 + self.x2) / 2, (self.y1 + self.y2) / 2])

    @property
    def area(self) -> float:
        return max(self.x2 - self.x1, 0.0) * max(self.y2 - self.y1, 0.0)

    def contains(self, point, margin: float = 0.0) -> bool:
        return self.x1 - margin <= point[0] <= self.x2 + margin and self.y1 - margin <= point[1] <= self.y2 + margin

    @property
    def diameter(self) -> float:
        """A ring's diameter: its box's longer side (a tilted circle shortens one side only)."""
        return max(self.x2 - self.x1, self.y2 - self.y1)


def choose_algorithm(n_boxes: int) -> str:
    """'low' for 4..7 boxes in the frame, 'high' otherwise (the A-YOLOX paper's Fig. 1)."""
    return "low" if LOW_ALTITUDE_MIN_BOXES <= n_boxes <= LOW_ALTITUDE_MAX_BOXES else "high"


def plausible_pads(pads: list[Box]) -> list[Box]:
    """Outer boxes without another outer box inside: a pad's ring holds only small patterns, so
    a box around other pads is a false detection (the area term of S would otherwise favour it)."""
    return [p for p in pads if not any(q is not p and q.diameter < 0.5 * p.diameter and p.contains(q.centre) for q in pads)]


def best_pad_box(pads: list[Box]) -> Box | None:
    """Algorithm 1: the only outer box, or the one with the highest S = 0.5 * A + P (among the
    plausible ones)."""
    pads = plausible_pads(pads)
    if not pads:
        return None
    if len(pads) == 1:
        return pads[0]
    largest = max(p.area for p in pads) or 1.0
    return max(pads, key=lambda p: HIGH_ALTITUDE_AREA_WEIGHT * p.area / largest + p.score)


def image_offset(box: Box, width: int, height: int) -> tuple[float, float]:
    """dx = x_c - width / 2, dy = y_c - height / 2 (pixels)."""
    c = box.centre
    return float(c[0] - width / 2), float(c[1] - height / 2)


@dataclass(frozen=True)
class TriangleMatch:
    apex: int  # indices into the marker list given
    base_left: int  # left of the heading (pad -y)
    base_right: int
    error: float  # largest deviation as a fraction of its tolerance (<= 1)
    apex_px: np.ndarray
    base_mid_px: np.ndarray

    @property
    def theta_deg(self) -> float:
        """Signed angle from the image's vertical axis (top to bottom, P1P2) to apex->base midpoint."""
        d = self.base_mid_px - self.apex_px
        return math.degrees(math.atan2(-d[0], d[1]))


def triangle_deviations(centres: np.ndarray, diameters: np.ndarray, apex: np.ndarray, a: np.ndarray, b: np.ndarray,
                        base_over_leg: float, leg_over_diameter: float) -> np.ndarray:
    """For each candidate (apex[k], a[k], b[k]) (index arrays into centres), its three deviations
    (K, 3): how unequal the legs are, base / leg against the pad's, leg / diameter against the pad's."""
    l1 = np.linalg.norm(centres[a] - centres[apex], axis=-1)
    l2 = np.linalg.norm(centres[b] - centres[apex], axis=-1)
    leg = (l1 + l2) / 2
    base = np.linalg.norm(centres[a] - centres[b], axis=-1)
    diameter = (diameters[apex] + diameters[a] + diameters[b]) / 3
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.column_stack([np.abs(l1 - l2) / leg, np.abs(base / leg - base_over_leg) / base_over_leg,
                               np.abs(leg / diameter - leg_over_diameter) / leg_over_diameter])
    out[(leg <= 0) | (diameter <= 0)] = np.inf
    return out


def triangle_deviation(centres: np.ndarray, diameters: np.ndarray, apex: int, a: int, b: int,
                       base_over_leg: float, leg_over_diameter: float) -> np.ndarray:
    """triangle_deviations of one candidate: (3,)."""
    return triangle_deviations(centres, diameters, np.array([apex]), np.array([a]), np.array([b]),
                               base_over_leg, leg_over_diameter)[0]


@lru_cache(maxsize=16)
def triangle_candidates(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every triple of n boxes with each of its three as the apex: (apex, a, b) index arrays."""
    rows = [(apex, *(i for i in triple if i != apex)) for triple in itertools.combinations(range(n), 3) for apex in triple]
    apex, a, b = np.array(rows, int).T
    return apex, a, b


def find_triangle(markers: list[Box], shape: tuple[float, float],
                  tolerance: tuple[float, float, float] = TRIANGLE_TOLERANCE,
                  levelled: list[Box] | None = None) -> TriangleMatch | None:
    """The pad's isosceles triangle among the small-pattern boxes; shape is the pad's
    (base / leg, leg / ring diameter), from PatternPadGeometry.triangle_shape(). levelled: the
    same boxes through level_boxes, to match on (with LEVELLED_TOLERANCE); the pixels reported
    stay the image's. All candidates are scored at once (N boxes: 3 x C(N, 3) of them)."""
    if len(markers) < 3:
        return None
    compared = levelled if levelled is not None else markers
    centres = np.array([m.centre for m in compared])
    diameters = np.array([m.diameter for m in compared])
    apexes, others_a, others_b = triangle_candidates(len(markers))
    errors = np.max(triangle_deviations(centres, diameters, apexes, others_a, others_b, *shape) / np.asarray(tolerance), axis=1)
    k = int(np.argmin(errors))  # the first of equals, as a loop over the candidates in order would keep
    if not errors[k] <= 1.0:
        return None
    err, apex, a, b = float(errors[k]), int(apexes[k]), int(others_a[k]), int(others_b[k])
    centres = np.array([m.centre for m in markers])
    mid = (centres[a] + centres[b]) / 2
    d = mid - centres[apex]
    # The camera sees the pad from above without a mirror: the base point on the left of the
    # heading is the one with a negative cross product in image coordinates (x right, y down).
    cross = d[0] * (centres[a][1] - centres[apex][1]) - d[1] * (centres[a][0] - centres[apex][0])
    left, right = (a, b) if cross < 0 else (b, a)
    return TriangleMatch(apex, left, right, err, centres[apex], mid)


def level_boxes(boxes: list[Box], ideal_centres: np.ndarray, camera_matrix: np.ndarray, gravity_cam: np.ndarray) -> list[Box]:
    """The boxes as a level camera at the same place would see them (pinhole, same focal length).

    ideal_centres: the boxes' centres without lens distortion (N, 2); gravity_cam: the down
    direction in the camera frame. Each box keeps its diameter, scaled by how much the turn
    stretches the image at its centre."""
    if not boxes:
        return []
    c = np.asarray(ideal_centres, float).reshape(-1, 2)
    h = np.array([b.diameter / 2 for b in boxes])[:, None]
    ex, ey = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    # Each centre and the ends of its horizontal and vertical diameters, levelled at once.
    pts = np.stack([c, c + h * ex, c - h * ex, c + h * ey, c - h * ey], axis=1).reshape(-1, 2)
    r = level_rays(pts, camera_matrix, gravity_cam)
    lv = (camera_matrix[0, 0] * r[:, :2] / r[:, 2:3]).reshape(-1, 5, 2)
    radius = np.maximum(np.linalg.norm(lv[:, 1] - lv[:, 2], axis=1), np.linalg.norm(lv[:, 3] - lv[:, 4], axis=1)) / 2
    return [Box(x - rr, y - rr, x + rr, y + rr, b.score) for b, (x, y), rr in zip(boxes, lv[:, 0], radius)]
