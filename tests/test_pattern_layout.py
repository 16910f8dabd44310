"""The pattern pad's layout: exactly one triple of small patterns is the triangle, at any yaw and
under camera tilts up to 30 degrees, for the run-time matcher and its tolerance (boxes levelled
with the attitude, as in flight); and, without an attitude, up to 20 degrees from 1.5 m."""

import itertools
import math

import numpy as np
import pytest

from companion.pads import PatternPadGeometry
from companion.perception.pattern_positioning import (
    LEVELLED_TOLERANCE,
    TRIANGLE_TOLERANCE,
    Box,
    find_triangle,
    level_boxes,
    triangle_candidates,
    triangle_deviations,
)

PAD = PatternPadGeometry(1.0)
RIM = np.stack([np.cos(np.linspace(0, 2 * np.pi, 48, endpoint=False)), np.sin(np.linspace(0, 2 * np.pi, 48, endpoint=False))], 1)
F_PX = 914.0  # the simulator's 1280x720 camera, ~70 deg across
HALF_W, HALF_H = 640.0, 360.0


def _look_at(camera_pos: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """Rows: camera x, y, z axes in the pad frame (z down into the ground, camera z to the target)."""
    z = target - camera_pos
    z /= np.linalg.norm(z)
    up = np.array([math.cos(roll), math.sin(roll), 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def _views(tilts=(0, 10, 20, 30), ranges=(0.8, 2.0, 20.0)):
    """Camera tilts 0..30 deg from the pad normal, every 20 deg of azimuth, ranges from 0.8 m
    (perspective strongest) to 20 m, three rolls about the optical axis, aimed at the pad centre
    and at two off-centre points."""
    for tilt, az, rng, roll, aim in itertools.product(tilts, range(0, 360, 20), ranges, (0.0, 2.1, 4.2),
                                                      ((0.0, 0.0), (0.15, -0.1), (-0.1, 0.15))):
        t, a = math.radians(tilt), math.radians(az)
        target = np.array([*aim, 0.0])
        cam = target + rng * np.array([math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), -math.cos(t)])
        yield _look_at(cam, target, roll), cam


def _boxes(rot, cam) -> list[Box]:
    out = []
    for c in PAD.marker_centres_m:
        pts = np.column_stack([c + RIM * PAD.marker_ring_radius_m, np.zeros(len(RIM))])
        q = (pts - cam) @ rot.T
        uv = F_PX * q[:, :2] / q[:, 2:3]
        out.append(Box(*uv.min(0), *uv.max(0), 0.9))
    return out


def _in_frame(b: Box) -> bool:
    return b.x1 > -HALF_W and b.x2 < HALF_W and b.y1 > -HALF_H and b.y2 < HALF_H


# The views in which the whole triangle is in the frame (close up, the camera sees only part of the pad).
VIEWS = [(r, c) for r, c in _views() if all(_in_frame(b) for b in _boxes(r, c)[:3])]


def test_the_views_cover_close_range_and_full_tilt():
    cams = np.array([c for _, c in VIEWS])
    assert len(VIEWS) > 1000
    assert (-cams[:, 2]).min() < 0.8
    tilts = [math.degrees(math.acos(float(r[2] @ np.array([0, 0, 1.0])))) for r, _ in VIEWS]
    assert max(tilts) > 29.0
    assert len(RAW_VIEWS) > 1000


K = np.array([[F_PX, 0, 0], [0, F_PX, 0], [0, 0, 1.0]])


def _levelled(rot, boxes):
    """What the detector does in flight: level the boxes with gravity (the pad's normal)."""
    return level_boxes(boxes, np.array([b.centre for b in boxes]), K, rot @ np.array([0.0, 0.0, 1.0]))


# Without an attitude: tilts up to 20 deg, from 1.5 m.
RAW_VIEWS = [(r, c) for r, c in _views(tilts=(0, 10, 20), ranges=(1.5, 3.0, 20.0))
             if all(_in_frame(b) for b in _boxes(r, c)[:3])]


@pytest.mark.parametrize("with_attitude", [True, False], ids=["levelled", "raw"])
def test_the_designed_triangle_is_found_from_every_view(with_attitude):
    shape = PAD.triangle_shape()
    for rot, cam in (VIEWS if with_attitude else RAW_VIEWS):
        boxes = [b for b in _boxes(rot, cam) if _in_frame(b)]
        if with_attitude:
            match = find_triangle(boxes, shape, LEVELLED_TOLERANCE, _levelled(rot, boxes))
        else:
            match = find_triangle(boxes, shape)
        assert match is not None, f"triangle not found from camera at {cam.round(2)}"
        assert (match.apex, match.base_left, match.base_right) == (0, 1, 2), f"wrong triple from {cam.round(2)}"


@pytest.mark.parametrize("with_attitude", [True, False], ids=["levelled", "raw"])
def test_no_other_triple_comes_within_the_tolerance_from_any_view(with_attitude):
    shape = PAD.triangle_shape()
    tol = np.asarray(LEVELLED_TOLERANCE if with_attitude else TRIANGLE_TOLERANCE)
    closest = np.inf
    for rot, cam in (VIEWS if with_attitude else RAW_VIEWS):
        boxes = [b for b in _boxes(rot, cam) if _in_frame(b)]
        if with_attitude:
            boxes = _levelled(rot, boxes)
        centres = np.array([b.centre for b in boxes])
        diameters = np.array([b.diameter for b in boxes])
        # Every triple with each of its three as the apex, but the designed triangle itself.
        apex, a, b = triangle_candidates(len(boxes))
        other = ~((apex == 0) & (a == 1) & (b == 2))
        deviations = triangle_deviations(centres, diameters, apex[other], a[other], b[other], *shape)
        closest = min(closest, float(np.min(np.max(deviations / tol, axis=1))))
    assert closest > 1.0, f"another triple came within the tolerance ({closest:.2f} of it)"


@pytest.mark.parametrize("missing", [3, 4, 5])
def test_the_triangle_is_found_with_an_extra_pattern_hidden(missing):
    rot, cam = VIEWS[len(VIEWS) // 3]
    boxes = [b for i, b in enumerate(_boxes(rot, cam)) if i != missing]
    match = find_triangle(boxes, PAD.triangle_shape())
    assert match is not None and (match.apex, match.base_left, match.base_right) == (0, 1, 2)


def test_no_triangle_without_one_of_its_patterns():
    rot, cam = VIEWS[5]
    boxes = [b for i, b in enumerate(_boxes(rot, cam)) if i != 1]
    assert find_triangle(boxes, PAD.triangle_shape()) is None
