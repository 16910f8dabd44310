"""The A-YOLOX paper's positioning rules and the pattern pad's pose, on boxes projected from known poses
(the network's part is tested on rendered frames in test_pattern_detector.py)."""

import math

import cv2
import numpy as np
import pytest

from companion.camera import CameraModel
from companion.config import CameraConfig
from companion.pads import PatternPadGeometry
from companion.perception.pattern_pad import OUTER_FEATURE, PatternPoseSolver
from companion.perception.pattern_positioning import Box, best_pad_box, choose_algorithm, image_offset

CAMERA = CameraModel.from_config(CameraConfig(image_size=(1280, 720), camera_matrix=((914, 0, 640), (0, 914, 360), (0, 0, 1)),
                                              distortion=(-0.06, 0.012, 0, 0, 0)))
PAD = PatternPadGeometry(1.0)
RIM = np.stack([np.cos(np.linspace(0, 2 * np.pi, 64, endpoint=False)), np.sin(np.linspace(0, 2 * np.pi, 64, endpoint=False))], 1)


@pytest.mark.parametrize(("n", "algorithm"), [(0, "high"), (1, "high"), (3, "high"), (4, "low"), (7, "low"), (8, "high")])
def test_switching_rule(n, algorithm):
    assert choose_algorithm(n) == algorithm


def test_high_altitude_scores_area_and_confidence():
    small_sure = Box(0, 0, 10, 10, 0.95)
    big_unsure = Box(100, 100, 130, 130, 0.6)  # S = 0.5 * 1 + 0.6 = 1.1 > 0.5 * 0.11 + 0.95
    assert best_pad_box([small_sure]) is small_sure
    assert best_pad_box([small_sure, big_unsure]) is big_unsure
    assert best_pad_box([Box(0, 0, 30, 30, 0.3), Box(100, 100, 129, 129, 0.9)]).score == 0.9
    # A box around another pad is no pad (the area term would favour it).
    around = Box(-50, -50, 60, 60, 0.7)
    assert best_pad_box([small_sure, around]) is small_sure
    assert image_offset(Box(600, 300, 700, 400, 0.9), 1280, 720) == (10.0, -10.0)


def _pose(height, yaw_deg, tilt_deg=0.0, offset=(0.0, 0.0)):
    """Camera from pad: the camera `height` above a point `offset` (pad frame), looking down, its
    image top toward pad yaw `yaw_deg`, tilted about the camera's x axis."""
    yaw = math.radians(yaw_deg)
    # Camera axes in the pad frame: image up (-y_cam) along the heading direction turned by yaw.
    up = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, 1.0])
    y = -up  # image down
    x = np.cross(y, z)  # image right (x = y cross z in a right-handed camera frame)
    r_pad_from_cam = np.column_stack([x, y, z])
    tilt, _ = cv2.Rodrigues(np.array([math.radians(tilt_deg), 0.0, 0.0]))
    r_cam_from_pad = (r_pad_from_cam @ tilt).T
    centre = np.array([*offset, -height])
    tvec = -r_cam_from_pad @ centre
    return r_cam_from_pad, tvec


def _boxes(r, t, with_outer=True):
    rvec, _ = cv2.Rodrigues(r)
    out = []
    rings = [(c, PAD.marker_ring_radius_m, "marker") for c in PAD.marker_centres_m]
    if with_outer:
        rings.append((np.zeros(2), PAD.pad_ring_radius_m, "pad"))
    for c, radius, label in rings:
        pts = np.column_stack([c + RIM * radius, np.zeros(len(RIM))])
        uv = CAMERA.project(pts, rvec, t)
        out.append((label, Box(*uv.min(0), *uv.max(0), 0.9)))
    return out


@pytest.mark.parametrize(("height", "yaw", "tilt"), [(3.0, 0.0, 0.0), (2.0, 40.0, 8.0), (1.2, -120.0, 15.0), (5.0, 170.0, -10.0)])
def test_low_altitude_pose_from_the_triangle(height, yaw, tilt):
    r, t = _pose(height, yaw, tilt, offset=(0.05, -0.08))
    solver = PatternPoseSolver(PAD, CAMERA)
    gravity = r @ np.array([0.0, 0.0, 1.0])
    obs = solver.observe(_boxes(r, t), 1.0, gravity)
    assert solver.last_algorithm == "low"
    assert obs is not None and obs.heading_known
    assert set(obs.features_seen) >= {0, 1, 2, OUTER_FEATURE}
    # Box centres of tilted rings are a little off their true centres: centimetres at most.
    assert np.linalg.norm(obs.translation_cam_m - t) < 0.02 * height + 0.01
    heading_err = math.degrees(math.acos(np.clip((obs.rotation_cam_from_pad[:, 0] @ r[:, 0]), -1, 1)))
    assert heading_err < 2.0


def test_high_altitude_pose_from_the_outer_ring_only():
    r, t = _pose(30.0, 60.0, 3.0, offset=(1.0, 2.0))
    solver = PatternPoseSolver(PAD, CAMERA)
    boxes = [b for b in _boxes(r, t) if b[0] == "pad"]
    obs = solver.observe(boxes, 1.0, r @ np.array([0.0, 0.0, 1.0]))
    assert solver.last_algorithm == "high"
    assert obs is not None and not obs.heading_known
    assert obs.features_seen == (OUTER_FEATURE,)
    # Range from the ring's size: within a few per cent at 30 m.
    assert abs(np.linalg.norm(obs.translation_cam_m) - np.linalg.norm(t)) < 0.03 * np.linalg.norm(t)
    direction = obs.translation_cam_m / np.linalg.norm(obs.translation_cam_m)
    assert math.degrees(math.acos(direction @ (t / np.linalg.norm(t)))) < 0.2


def test_no_pose_from_markers_that_do_not_form_the_triangle():
    r, t = _pose(2.0, 10.0)
    boxes = [b for i, b in enumerate(_boxes(r, t, with_outer=False)) if i not in (1,)]
    assert PatternPoseSolver(PAD, CAMERA).observe(boxes, 1.0, r @ np.array([0.0, 0.0, 1.0])) is None


@pytest.mark.parametrize(("height", "offset", "tilt"), [(30.0, (1.0, 2.0), 3.0), (8.0, (3.5, 1.5), 12.0), (2.5, (0.4, -0.3), -8.0)])
def test_a_whole_outer_ring_agrees_with_the_measured_height(height, offset, tilt):
    """The ring's size expected from a measured height matches the whole ring's box, off the axis
    and tilted too; so the box is used, and its range is the ring's."""
    r, t = _pose(height, 60.0, tilt, offset=offset)
    gravity = r @ np.array([0.0, 0.0, 1.0])
    (_, ring), = [b for b in _boxes(r, t) if b[0] == "pad"]
    solver = PatternPoseSolver(PAD, CAMERA)
    expected = solver._ring_diameter_at_height(ring, gravity, height)
    assert abs(expected / ring.diameter - 1.0) < 0.05
    obs = solver.observe([("pad", ring)], 1.0, gravity, height_m=height)
    assert obs is not None and obs.features_seen == (OUTER_FEATURE,)
    assert solver.outer_boxes_cut_by_height == 0


def test_part_of_the_outer_ring_alone_close_up_gives_no_pose():
    """At 0.65 m the 0.88 m ring is bigger than the 720 px view. When the small patterns drop out
    for a frame, the network may box part of the ring without reaching the frame's edge (seen in
    the windy landings): its size says 0.9 m and its centre is off the pad. With the measured
    height, that box is known for a part and gives no pose; the small patterns' boxes still do."""
    r, t = _pose(0.65, 30.0, 4.0, offset=(0.03, -0.02))
    gravity = r @ np.array([0.0, 0.0, 1.0])
    part = Box(380.0, 80.0, 1000.0, 700.0, 0.8)  # 620 px, inside the frame
    solver = PatternPoseSolver(PAD, CAMERA)
    alone = solver.observe([("pad", part)], 1.0, gravity)  # without a height: a pose, and a wrong one
    assert alone is not None and alone.translation_cam_m[2] > 0.65 * 1.25
    assert solver.observe([("pad", part)], 1.0, gravity, height_m=0.65) is None
    assert solver.outer_boxes_cut_by_height == 1
    # A box across nearly the whole frame, short of its edges: the size agrees with the height
    # (1270 px of 1240 expected), but a ring that big cannot be in the frame whole.
    wide = Box(5.0, 4.0, 1275.0, 716.0, 0.8)
    assert solver.observe([("pad", wide)], 1.0, gravity) is not None
    assert solver.observe([("pad", wide)], 1.0, gravity, height_m=0.65) is None
    assert solver.outer_boxes_cut_by_height == 2
    markers = [b for b in _boxes(r, t, with_outer=False)]
    obs = solver.observe(markers + [("pad", part)], 1.0, gravity, height_m=0.65)
    assert obs is not None and obs.heading_known
    assert abs(obs.translation_cam_m[2] - 0.65) < 0.05


def test_the_triangle_found_is_the_best_candidate_within_tolerance_of_all_triples_and_apexes():
    """find_triangle scores all candidates at once: it must pick what trying each triple and apex
    in turn picks (the smallest largest deviation within tolerance, the first of equals)."""
    import itertools

    from companion.perception.pattern_positioning import TRIANGLE_TOLERANCE, find_triangle, triangle_deviation

    shape = PAD.triangle_shape()
    unit = PAD.marker_centres_m[:, :2] / PAD.marker_ring_radius_m
    rng = np.random.default_rng(3)
    found = 0
    for _ in range(300):
        size, origin = rng.uniform(8, 60), rng.uniform(100, 500, 2)
        n = int(rng.integers(3, 9))
        centres = [origin + unit[i] * size / 2 if i < 6 else origin + rng.uniform(-5, 5, 2) * size for i in range(n)]
        centres = np.array(centres) + rng.normal(0, 0.02 * size, (n, 2))
        diameters = size * rng.uniform(0.9, 1.1, n)
        boxes = [Box(x - d / 2, y - d / 2, x + d / 2, y + d / 2, 0.9) for (x, y), d in zip(centres, diameters)]
        centres, diameters = np.array([b.centre for b in boxes]), np.array([b.diameter for b in boxes])
        best = None
        for triple in itertools.combinations(range(n), 3):
            for apex in triple:
                a, b = (i for i in triple if i != apex)
                err = float(np.max(triangle_deviation(centres, diameters, apex, a, b, *shape) / np.asarray(TRIANGLE_TOLERANCE)))
                if err <= 1.0 and (best is None or err < best[0]):
                    best = (err, apex, {a, b})
        match = find_triangle(boxes, shape)
        if best is None:
            assert match is None
            continue
        found += 1
        assert match.apex == best[1] and {match.base_left, match.base_right} == best[2]
        assert match.error == pytest.approx(best[0])
    assert found > 100  # most of these hold the pad's triangle
