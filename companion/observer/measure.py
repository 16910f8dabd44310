"""From a detection box to a position: the Ghost-YOLOv11n paper's similar triangles, made exact off-axis.

The detector's box is only a coarse cue (at 60 m a 0.56 m drone is ten pixels wide, and a box
around a foreshortened disc is not its width). So the drone's silhouette is cut out of the full-
resolution frame around the box, each outline point's ray is laid on a level plane one metre
above the camera, and there the outline is the drone's planform shrunk by its height: the circle
that encloses the rotors has diameter W / H (Eq. 14, H = F W / w, is the centred, untilted case).
This holds wherever the drone is in the view, for a tilted camera and a distorted lens.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..camera import CameraModel
from ..estimation.air_tracks import AirMeasurement

ROI_MARGIN = 0.35  # of the box size, each side: the whole silhouette, and sky around it
ROI_MARGIN_MIN_PX = 4
MIN_CONTRAST = 14.0  # grey levels between the sky and a drone's pixel
CONTRAST_FRACTION = 0.2  # of the strongest contrast in the window (and above the sky's noise)
NOISE_SIGMAS = 4.0
CORE_FRACTION = 0.5  # parts of the silhouette must touch the box's central half
JOIN_FRACTION = 0.12  # of the box size: gaps between a drone's parts that are bridged
GROW_STEPS = 3  # window regrowths around a silhouette that runs off it
GROW_LIMIT = 4.0  # of the box size: a silhouette larger than that is not one drone
EDGE_PX = 2.0
MIN_UP = 0.05  # rays within 3 degrees of the horizon are not ranged


def silhouette_outline(grey: np.ndarray, box) -> np.ndarray | None:
    """Outline pixels (N, 2), full resolution, of the object inside a detection box: the pixels
    that differ from the sky around it; None where there is no clear silhouette.

    A box on a part of a drone (one rotor, the body: the detector sometimes gives those) has the
    rest of the drone running off its window; the window then grows around the whole silhouette,
    up to GROW_LIMIT times the box. What still runs off is sky structure and is left out."""
    size = max(box[2] - box[0], box[3] - box[1])
    window = tuple(map(float, box))
    for _ in range(GROW_STEPS):
        found = _silhouette_in(grey, box, window, size)
        if found is None:
            return None
        outline, grown = found
        if grown is None:
            return outline
        if max(grown[2] - grown[0], grown[3] - grown[1]) > GROW_LIMIT * size:
            break
        window, size = grown, max(grown[2] - grown[0], grown[3] - grown[1])
    found = _silhouette_in(grey, box, tuple(map(float, box)), max(box[2] - box[0], box[3] - box[1]), grow=False)
    return None if found is None else found[0]


def _silhouette_in(grey: np.ndarray, box, window, size: float, grow: bool = True):
    """(outline or None, None) from the window around `window`, or (None, a larger window) when
    a part touching the box's core runs off it and grow is set; None: no clear silhouette."""
    h, w = grey.shape[:2]
    x1, y1, x2, y2 = window
    m = max(ROI_MARGIN * max(x2 - x1, y2 - y1), ROI_MARGIN_MIN_PX)
    a0, b0 = max(int(x1 - m), 0), max(int(y1 - m), 0)
    a1, b1 = min(int(np.ceil(x2 + m)), w), min(int(np.ceil(y2 + m)), h)
    if a1 - a0 < 4 or b1 - b0 < 4:
        return None
    roi = grey[b0:b1, a0:a1].astype(np.float32)
    border = np.concatenate([roi[0], roi[-1], roi[:, 0], roi[:, -1]])
    sky = float(np.median(border))
    noise = 1.4826 * float(np.median(np.abs(border - sky)))  # robust sigma of the sky around it
    diff = np.abs(roi - sky)
    strongest = float(np.percentile(diff, 99.5))
    if strongest < MIN_CONTRAST:
        return None
    # As low as the sky's noise allows: translucent rotor discs and their anti-aliased rims are
    # the outline that the width is measured on.
    mask = (diff > max(MIN_CONTRAST, NOISE_SIGMAS * noise, CONTRAST_FRACTION * strongest)).astype(np.uint8)
    # The rotor discs can be islands apart from the body: join nearby parts before choosing.
    r = max(1, int(round(JOIN_FRACTION * size)))
    joined = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(joined, connectivity=8)
    bx1, by1, bx2, by2 = box
    cx, cy = (bx1 + bx2) / 2 - a0, (by1 + by2) / 2 - b0
    hx, hy = CORE_FRACTION * (bx2 - bx1) / 2, CORE_FRACTION * (by2 - by1) / 2
    wanted, running_off = [], []
    for i in range(1, n):
        left, top, cw, ch, _area = stats[i]
        touches_core = left <= cx + hx and left + cw >= cx - hx and top <= cy + hy and top + ch >= cy - hy
        off_edge = left == 0 or top == 0 or left + cw >= a1 - a0 or top + ch >= b1 - b0
        if touches_core:
            (running_off if off_edge else wanted).append(i)
    if running_off and grow:
        ext = np.array([[stats[i][0], stats[i][1], stats[i][0] + stats[i][2], stats[i][1] + stats[i][3]] for i in running_off])
        grown = (min(x1, a0 + ext[:, 0].min()), min(y1, b0 + ext[:, 1].min()),
                 max(x2, a0 + ext[:, 2].max()), max(y2, b0 + ext[:, 3].max()))
        return None, grown
    if not wanted:
        return None
    sel = (np.isin(labels, wanted) & (mask > 0)).astype(np.uint8)
    contours, _ = cv2.findContours(sel, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return None
    pts = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float64)
    return pts + [a0, b0], None  # through the boundary pixels' centres: with the low threshold, that is the rim


def box_outline(box) -> np.ndarray:
    """The box's edge midpoints: where a round planform touches its bounding box."""
    x1, y1, x2, y2 = box
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    return np.array([[x1, cy], [x2, cy], [cx, y1], [cx, y2]], float)


def on_level_plane(camera: CameraModel, rot_ned_from_cam: np.ndarray, pixels: np.ndarray) -> np.ndarray | None:
    """Distorted pixels -> (N, 2) north/east points where their rays cross the level plane one
    metre above the camera; None if any ray is at or below the horizon."""
    ideal = camera.undistort_points(pixels)
    rays = np.column_stack([ideal, np.ones(len(ideal))]) @ np.linalg.inv(camera.matrix).T @ rot_ned_from_cam.T
    up = -rays[:, 2]
    if np.any(up < MIN_UP * np.linalg.norm(rays, axis=1)):
        return None
    return rays[:, :2] / up[:, None]


def enclosing_circle(points: np.ndarray, scale: float) -> tuple[tuple[float, float], float]:
    """The smallest circle around (N, 2) points: ((x, y), radius). OpenCV computes it in float32
    with tolerances made for pixels; on the level plane's small coordinates (a 10 px drone spans
    0.01 there, 0.1 off centre) it returned circles up to three times too small, and the drone
    that much too high. So it runs on the points centred and scaled by `scale` (the focal length:
    back to about pixels)."""
    centre = points.mean(axis=0)
    (x, y), r = cv2.minEnclosingCircle(((points - centre) * scale).astype(np.float32))
    return (float(centre[0] + x / scale), float(centre[1] + y / scale)), float(r) / scale


def measure(camera: CameraModel, rot_ned_from_cam: np.ndarray, grey: np.ndarray, box, t: float,
            width_m: float, score: float = 1.0) -> AirMeasurement | None:
    """A drone's offset from the camera, from its silhouette (or, failing that, its box); None
    for a drone cut by the frame's edge (its size cannot be known) or too near the horizon."""
    h, w = grey.shape[:2]
    if box[0] < EDGE_PX or box[1] < EDGE_PX or box[2] > w - EDGE_PX or box[3] > h - EDGE_PX:
        return None
    outline = silhouette_outline(grey, box)
    from_silhouette = outline is not None
    if outline is None:
        outline = box_outline(box)
    plane = on_level_plane(camera, rot_ned_from_cam, outline)
    if plane is None:
        return None
    (cn, ce), radius = enclosing_circle(plane, camera.fx)
    if radius <= 0:
        return None
    height = width_m / (2.0 * radius)
    if from_silhouette:
        (_, _), r_px = cv2.minEnclosingCircle(outline.astype(np.float32))
        width_px = 2.0 * r_px
    else:
        width_px = max(box[2] - box[0], box[3] - box[1])
    return AirMeasurement(t, np.array([cn * height, ce * height, -height]), tuple(map(float, box)), float(width_px),
                          from_silhouette, score)
