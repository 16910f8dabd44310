"""Pattern-pad detector: the learned A-YOLOX model, the A-YOLOX paper's positioning, then a metric pose.

Pixels first (issue "mind the pixels"): a 1 m pad 30 m below a 1280x720, 70 degree camera is
about 30 px wide, 7 px after shrinking the frame into a 320 px network input. So the frame is
searched whole at the larger acquisition input (640: 15 px), and, once the pad is found, only a
window around where it was is looked at, at full resolution (the tracking input, 320 px; the
window grows with the pad and is shrunk into the input once the pad is bigger than it).

The boxes then go through the positioning rules of the A-YOLOX paper's §3.3 (pattern_positioning). Beyond
the paper, the triangle names the small patterns, and a planar PnP over their centres gives the
pad's pose (offsets, height and yaw in metres and radians, not pixels). From high up, with the
outer pattern only, the pose is the ray through the box centre at the range its ring's size
gives, the pad lying level (gravity), and its heading unknown.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .. import assets
from ..camera import CameraModel
from ..pads import PatternPadGeometry
from .onnx_models import OnnxDetector
from .pad import PadObservation, solve_level_pose, solve_planar_pose
from .pattern_positioning import (
    LEVELLED_TOLERANCE,
    TRIANGLE_TOLERANCE,
    Box,
    best_pad_box,
    choose_algorithm,
    find_triangle,
    level_boxes,
)

LABELS = ["pad", "marker"]
REPO_MODELS = assets.models() / "pad"
DEFAULT_PATTERN_MODEL = REPO_MODELS / "pattern-ayolox.onnx"
# The tracking window: this many times the pad's box, at least tracking_window_px.
WINDOW_BOX_FACTOR = 2.5
DEFAULT_WINDOW_PX = 320
DEFAULT_TRACKING_INPUT = 416  # the shipped model's input: a 320 px window enlarged 1.3x
# Frames in a row without the pad before the window is dropped for a whole-frame search.
WINDOW_MISSES_BEFORE_SEARCH = 3
# A small pattern belongs to a pad-frame position if it lies within this many ring diameters.
MATCH_DIAMETERS = 0.6
HIGH_ALTITUDE_QUALITY = 0.35
EDGE_PX = 2.0  # a box this close to the edge of what was looked at is cut by it
NMS_IOU = 0.45
# An outer box smaller than this fraction of what the small patterns' size, or the measured
# height, implies is not the whole ring.
SIZE_AGREEMENT = 0.75
# A ray this close to the pad's plane (cosine to the down direction) gives no useful range.
MIN_RAY_DOWN_COSINE = 0.2
MIN_REFINE_RADIUS_PX = 5.0  # smaller patterns keep the network's centre
REFINE_WINDOW_RADII = 1.6  # the window around a small pattern for its refinement, in ring radii
OUTER_FEATURE = 6  # features_seen id of the outer pattern (the small ones are 0..5)


class PatternPoseSolver:
    """The A-YOLOX paper's positioning on the boxes of one frame, then the pad's pose (no network here)."""

    def __init__(self, pad: PatternPadGeometry, camera: CameraModel):
        self.pad = pad
        self.camera = camera
        self.last_algorithm = ""
        self._shape = pad.triangle_shape()
        self._marker_obj = np.column_stack([pad.marker_centres_m, np.zeros(6)])
        self.outer_boxes_cut_by_height = 0  # lone outer boxes that the measured height shows to be part of the ring

    def observe(self, boxes: list[tuple[str, Box]], timestamp: float, gravity_cam=None,
                height_m: float | None = None) -> PadObservation | None:
        """The paper's switching rule picks the algorithm. Beyond it: if that one gives nothing, the
        other is tried; and a triangle inside the chosen pad's box is used whatever the count (a
        second pad or a spurious box in view pushes N past 7, and the paper would then discard a
        visible triangle and the heading with it). height_m: the camera's measured height above
        the pad's plane, if known (see _consistent_pads)."""
        pads = [b for lab, b in boxes if lab == "pad"]
        markers = [b for lab, b in boxes if lab == "marker"]
        self.last_algorithm = choose_algorithm(len(boxes))
        if self.last_algorithm == "low":
            return self._low_altitude(markers, pads, timestamp, gravity_cam) or \
                self._high_altitude(self._consistent_pads(pads, markers, gravity_cam, height_m), timestamp, gravity_cam)
        pads = self._consistent_pads(pads, markers, gravity_cam, height_m)
        high = self._high_altitude(pads, timestamp, gravity_cam)
        chosen = best_pad_box(pads)
        inside = markers
        if chosen is not None and not chosen.truncated:
            inside = [m for m in markers if chosen.contains(m.centre, 0.1 * chosen.diameter)] or markers
        low = self._low_altitude(inside, pads, timestamp, gravity_cam) if len(inside) >= 3 else None
        return low or high

    def _consistent_pads(self, pads: list[Box], markers: list[Box], gravity_cam=None, height_m: float | None = None) -> list[Box]:
        """Outer boxes whose size agrees with the small patterns' and with the measured height (an
        outer ring bigger than the view comes out as a smaller box that does not touch the edge:
        its size would lie about the range, and its centre about the pad's). Those that disagree
        are kept, marked as cut. The height matters where no small pattern is seen: close up, the
        small patterns drop out for a frame or two and only part of the ring is boxed."""
        if not pads:
            return pads
        by_markers = 0.0
        if markers:
            by_markers = float(np.median([m.diameter for m in markers])) * self.pad.pad_ring_radius_m / self.pad.marker_ring_radius_m
        out = []
        for p in pads:
            at_height = self._ring_diameter_at_height(p, gravity_cam, height_m)
            # A ring bigger than the frame cannot be seen whole, whatever its box: the network
            # may end a cut ring's box a few pixels short of the frame's edge.
            fits = at_height <= min(self.camera.width, self.camera.height)
            if fits and p.diameter > SIZE_AGREEMENT * max(by_markers, at_height):
                out.append(p)
                continue
            if not markers:
                self.outer_boxes_cut_by_height += 1
            out.append(Box(p.x1, p.y1, p.x2, p.y2, p.score, True))
        return out

    def _ray(self, pixel: np.ndarray) -> np.ndarray:
        """The camera ray (x, y, 1) through a distorted pixel."""
        ideal = self.camera.undistort_points(np.asarray(pixel, float)[None])[0]
        return np.linalg.inv(self.camera.matrix) @ np.array([ideal[0], ideal[1], 1.0])

    def _ring_diameter_at_height(self, box: Box, gravity_cam, height_m: float | None) -> float:
        """The outer ring's image diameter (px) if the box's centre is on a level pad height_m
        below the camera; 0 if unknown. Its size goes with the depth along the optical axis (the
        direction along the image plane is not foreshortened): for the ray (x, y, 1) of the box's
        centre, that depth is height_m / (ray . down)."""
        if height_m is None or not np.isfinite(height_m) or height_m <= 0:
            return 0.0
        down = np.asarray(gravity_cam, float) if gravity_cam is not None else np.array([0.0, 0.0, 1.0])
        down = down / np.linalg.norm(down)
        ray = self._ray(box.centre)
        along = float(ray @ down)
        if along < MIN_RAY_DOWN_COSINE * float(np.linalg.norm(ray)):
            return 0.0
        return self.camera.fx * 2 * self.pad.pad_ring_radius_m * along / height_m

    def _low_altitude(self, markers: list[Box], pads: list[Box], t: float, gravity_cam) -> PadObservation | None:
        if gravity_cam is not None:  # in flight: match on the boxes as a level camera sees them
            ideal = self.camera.undistort_points(np.array([m.centre for m in markers]).reshape(-1, 2))
            tri = find_triangle(markers, self._shape, LEVELLED_TOLERANCE, level_boxes(markers, ideal, self.camera.matrix, gravity_cam))
        else:
            tri = find_triangle(markers, self._shape, TRIANGLE_TOLERANCE)
        if tri is None:
            return None
        named = {0: tri.apex, 1: tri.base_left, 2: tri.base_right}
        pose = self._solve(named, markers, gravity_cam)
        if pose is None:
            return None
        # The triangle's pose says where the other small patterns are: name those seen too.
        rvec, tvec, _ = pose
        proj = self.camera.project(self._marker_obj, rvec, tvec)
        used = set(named.values())
        for pid in range(3, 6):
            best, best_d = None, np.inf
            for i, m in enumerate(markers):
                d = float(np.linalg.norm(m.centre - proj[pid]))
                if i not in used and d < MATCH_DIAMETERS * m.diameter and d < best_d:
                    best, best_d = i, d
            if best is not None:
                named[pid] = best
                used.add(best)
        if len(named) > 3:
            pose = self._solve(named, markers, gravity_cam) or pose
        rvec, tvec, err = pose
        rot, _ = cv2.Rodrigues(rvec)
        ids = sorted(named)
        img = np.array([markers[named[i]].centre for i in ids])
        seen_boxes = [markers[named[i]] for i in ids] + ([best_pad_box(pads)] if pads else [])
        box = (min(b.x1 for b in seen_boxes), min(b.y1 for b in seen_boxes), max(b.x2 for b in seen_boxes), max(b.y2 for b in seen_boxes))
        quality = min(1.0, len(ids) / 6.0) * float(np.exp(-err / 2.0))
        features = tuple((b.x1, b.y1, b.x2, b.y2) for b in seen_boxes)
        return PadObservation(t, rot, tvec.reshape(3), box, tuple(ids) + ((OUTER_FEATURE,) if pads else ()),
                              self._expected(rvec, tvec), err, quality, img, self._marker_obj[ids], heading_known=True,
                              feature_boxes_px=features)

    def _solve(self, named: dict[int, int], markers: list[Box], gravity_cam):
        """With the attitude known, the level-pad pose (4 unknowns); without, planar PnP."""
        ids = sorted(named)
        obj = self._marker_obj[ids]
        img = np.array([markers[named[i]].centre for i in ids])
        limit = max(3.0, 0.15 * markers[named[0]].diameter)
        if gravity_cam is not None:
            pose = solve_level_pose(obj, img, self.camera, gravity_cam)
            return pose if pose is not None and pose[2] <= limit else None
        return solve_planar_pose(obj, img, self.camera, None, max_error_px=limit)

    def _high_altitude(self, pads: list[Box], t: float, gravity_cam) -> PadObservation | None:
        box = best_pad_box(pads)
        if box is None or box.truncated:  # a cut ring's size gives no range
            return None
        ray = self._ray(box.centre)
        ray /= np.linalg.norm(ray)
        # Similar triangles on the ring: its diameter seen at range r is f * D / r pixels.
        rng = self.camera.fx * 2 * self.pad.pad_ring_radius_m / max(box.diameter, 1.0)
        down = np.asarray(gravity_cam, float) if gravity_cam is not None else np.array([0.0, 0.0, 1.0])
        down /= np.linalg.norm(down)
        # Level pad, heading unknown: x along the camera's up direction projected onto the pad plane.
        x = np.array([0.0, -1.0, 0.0]) - down * (-down[1])
        x /= np.linalg.norm(x)
        rot = np.column_stack([x, np.cross(down, x), down])
        pts = np.array([box.centre])
        corners = (box.x1, box.y1, box.x2, box.y2)
        return PadObservation(t, rot, ray * rng, corners, (OUTER_FEATURE,), (), 0.0, HIGH_ALTITUDE_QUALITY * box.score, pts,
                              np.zeros((1, 3)), heading_known=False, feature_boxes_px=(corners,))

    def _expected(self, rvec, tvec) -> tuple[int, ...]:
        proj = self.camera.project(self._marker_obj, rvec, tvec)
        r = self.pad.marker_ring_radius_m * self.camera.fx / max(float(np.ravel(tvec)[2]), 0.05)
        w, h = self.camera.width, self.camera.height
        inside = (proj[:, 0] > r) & (proj[:, 0] < w - r) & (proj[:, 1] > r) & (proj[:, 1] < h - r)
        return tuple(int(i) for i in np.nonzero(inside)[0])


def refine_centre(gray: np.ndarray, box: Box) -> Box:
    """A small pattern's centre to a fraction of a pixel, from the full-resolution image: the
    ellipse fitted to its ring's outer edge (the ring is a closed dark annulus apart from the
    square frame around it, so its outline is found whatever the lighting, by Otsu's threshold).
    The network's box centre, from an input shrunk 2-4 times, is good to a few pixels only; the
    pad's heading and landing point need better. The box is kept where no ring is found."""
    r = box.diameter / 2
    if r < MIN_REFINE_RADIUS_PX:
        return box
    h, w = gray.shape
    c = box.centre
    half = REFINE_WINDOW_RADII * r
    x0, y0 = int(max(c[0] - half, 0)), int(max(c[1] - half, 0))
    x1, y1 = int(min(c[0] + half, w)), int(min(c[1] + half, h))
    patch = gray[y0:y1, x0:x1]
    if patch.size == 0:
        return box
    _, dark = cv2.threshold(patch, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    contours, _ = cv2.findContours(dark, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    best, best_d = None, np.inf
    for cnt in contours:
        if len(cnt) < 12:
            continue
        (ex, ey), (a1, a2), _ = cv2.fitEllipse(cnt)
        major, minor = max(a1, a2), min(a1, a2)
        if not (0.75 * box.diameter < major < 1.25 * box.diameter) or minor < 0.6 * major:
            continue
        centre = np.array([ex + x0, ey + y0])
        d = float(np.linalg.norm(centre - c))
        if d < 0.5 * r and d < best_d:
            best, best_d = centre, d
    if best is None:
        return box
    d = best - c
    return Box(box.x1 + d[0], box.y1 + d[1], box.x2 + d[0], box.y2 + d[1], box.score, box.truncated)


class PatternPadDetector:
    def __init__(self, pad: PatternPadGeometry, camera: CameraModel, model: Path = DEFAULT_PATTERN_MODEL,
                 score_threshold: float = 0.3, acquisition_input_size: int = 640,
                 tracking_input_size: int = DEFAULT_TRACKING_INPUT, threads: int = 2,
                 tracking_window_px: int = DEFAULT_WINDOW_PX):
        self.pad = pad
        self.camera = camera
        self.search = OnnxDetector(model, LABELS, "yolox", threads, score_threshold, NMS_IOU, input_size=acquisition_input_size)
        self.track = OnnxDetector(model, LABELS, "yolox", threads, score_threshold, NMS_IOU, input_size=tracking_input_size)
        self.solver = PatternPoseSolver(pad, camera)
        self.window_px = tracking_window_px
        self.window: tuple[float, float, float] | None = None  # centre x, y and side of the next window
        self._misses = 0
        self.last_boxes: list[tuple[str, Box]] = []

    # ------------------------------------------------------------------ boxes

    def detect_boxes(self, image: np.ndarray) -> list[tuple[str, Box]]:
        """(label, box) in full-image pixels, from the window if there is one, else the whole frame."""
        h, w = image.shape[:2]
        x0 = y0 = 0
        if self.window is None:
            dets = self.search.detect(image)
        elif self.window[2] >= min(w, h):
            # Close up, the pad needs more than a square window: the whole frame, into the tracking input.
            dets = self.track.detect(image)
        else:
            cx, cy, side = self.window
            side = int(side)
            x0 = int(np.clip(cx - side / 2, 0, w - side))
            y0 = int(np.clip(cy - side / 2, 0, h - side))
            dets = self.track.detect(np.ascontiguousarray(image[y0:y0 + side, x0:x0 + side]))
            w = h = side
        gray = None
        out = []
        for d in dets:
            x1, y1, x2, y2 = d.box
            cut = x1 < EDGE_PX or y1 < EDGE_PX or x2 > w - EDGE_PX or y2 > h - EDGE_PX
            box = Box(x1 + x0, y1 + y0, x2 + x0, y2 + y0, d.score, cut)
            if d.label == "marker" and not cut:
                gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if gray is None else gray
                box = refine_centre(gray, box)
                # Two boxes on one ring (refined onto the same centre): keep the surer (first) one.
                if any(lab == "marker" and np.linalg.norm(o.centre - box.centre) < 0.2 * o.diameter for lab, o in out):
                    continue
            out.append((d.label, box))
        return out

    def _update_window(self, box: tuple[float, float, float, float] | None) -> None:
        if box is None:
            self._misses += 1
            if self._misses >= WINDOW_MISSES_BEFORE_SEARCH:
                self.window = None
            return
        self._misses = 0
        x1, y1, x2, y2 = box
        side = max(self.window_px, WINDOW_BOX_FACTOR * max(x2 - x1, y2 - y1))
        self.window = ((x1 + x2) / 2, (y1 + y2) / 2, side)

    @property
    def counters(self) -> dict[str, int]:
        return {"outer_ring_parts_dropped": self.solver.outer_boxes_cut_by_height}

    def detect(self, image: np.ndarray, timestamp: float, gravity_cam: np.ndarray | None = None,
               height_m: float | None = None) -> PadObservation | None:
        boxes = self.detect_boxes(image)
        self.last_boxes = boxes
        obs = self.solver.observe(boxes, timestamp, gravity_cam, height_m)
        self._update_window(obs.box_px if obs is not None else None)
        return obs
