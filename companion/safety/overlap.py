"""Does an obstacle overlap the pad (plus its safety margin)?

The safety-aware landing paper's Algorithm 1 tests whether a corner of one box lies inside the other (its Eqs. 1-2).
That misses a cross-shaped overlap, where neither box has a corner inside the other: pad
[0,10]x[0,10] and obstacle [-5,15]x[4,6]. The tests here are exact: interval overlap on both
axes for image boxes, and convex-polygon intersection in the ground plane in metres, where the
pad pose is known (a tilted camera makes image boxes poor stand-ins for ground areas).
"""

from __future__ import annotations

import cv2
import numpy as np

Box = tuple[float, float, float, float]  # x1, y1, x2, y2 with x1 <= x2, y1 <= y2


def paper_overlap(pad: Box, obstacle: Box) -> bool:
    """The safety-aware landing paper's Eqs. (1) and (2), as published (kept to show what it misses)."""
    x1, y1, x2, y2 = pad
    a1, b1, a2, b2 = obstacle
    eq1 = (x1 <= a1 <= x2 or x1 <= a2 <= x2) and (y1 <= b1 <= y2 or y1 <= b2 <= y2)
    eq2 = (a1 <= x1 <= a2 or a1 <= x2 <= a2) and (b1 < y1 <= b2 or b1 <= y2 <= b2)
    return eq1 or eq2


def expand(box: Box, margin: float) -> Box:
    x1, y1, x2, y2 = box
    return x1 - margin, y1 - margin, x2 + margin, y2 + margin


def boxes_overlap(pad: Box, obstacle: Box, margin: float = 0.0) -> bool:
    """Exact test: the boxes share area (touching edges do not count), pad grown by margin."""
    x1, y1, x2, y2 = expand(pad, margin)
    a1, b1, a2, b2 = obstacle
    return a1 < x2 and x1 < a2 and b1 < y2 and y1 < b2


def box_iou(a: Box, b: Box) -> float:
    """Intersection over union of two image boxes."""
    iw = min(a[2], b[2]) - max(a[0], b[0])
    ih = min(a[3], b[3]) - max(a[1], b[1])
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def is_printed_feature(obstacle: Box, feature_boxes, min_iou: float) -> bool:
    """Whether an obstacle box is one of the pad's own printed features (a small pattern, an
    ArUco marker, the outer ring). A COCO detector takes the pattern pad's ringed circles for
    balls. The pad detector having found that feature there means its print is in view,
    uncovered: an object lying on it would hide it, and one beside it cannot fill the same box."""
    return any(box_iou(obstacle, f) >= min_iou for f in feature_boxes)


def pad_polygon_ne(centre_ne, heading_rad: float, size_m: float, margin_m: float = 0.0) -> np.ndarray:
    """The pad square grown by the margin, as 4 (north, east) corners."""
    h = size_m / 2 + margin_m
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    local = np.array([[h, -h], [h, h], [-h, h], [-h, -h]])
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(centre_ne, float) + local @ rot.T


def footprint_on_ground(box_px: Box, pixel_to_ground) -> np.ndarray:
    """An obstacle's image box projected onto the ground plane: its 4 corners in (north, east).

    pixel_to_ground maps (N, 2) pixels to (N, 2) ground points (the camera pose and model)."""
    x1, y1, x2, y2 = box_px
    corners = np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]], float)
    pts = np.asarray(pixel_to_ground(corners), float)
    hull = cv2.convexHull(pts.astype(np.float32)).reshape(-1, 2)
    return hull
