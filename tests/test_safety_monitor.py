"""The safety checker's rules (obstacles, prediction, occlusion, evidence) and the pad surface
check on rendered frames."""

import math

import cv2
import numpy as np
import pytest

from companion.camera import CameraModel
from companion.config import SafetyConfig
from companion.estimation.obstacle_tracks import GroundFootprint
from companion.geometry import polygon_distance
from companion.pads import ArucoPadGeometry
from companion.perception.aruco_pad import ArucoPadDetector
from companion.safety.monitor import PadLook, PadSafetyMonitor
from companion.safety.occlusion import PadSurfaceCheck, PadSurfaceReport
from sitl.render import SceneRenderer, camera_pose
from sitl.scenario import ObstacleWaypoint, SimObstacle

PAD_SIZE = 1.2


def monitor(**cfg):
    return PadSafetyMonitor(SafetyConfig(**cfg), PAD_SIZE, lambda: (np.zeros(2), 0.0), detector_expected=True)


def person_at(ne, half=0.3):
    c = np.asarray(ne, float)
    poly = np.array([c + [-half, -half], c + [half, -half], c + [half, half], c + [-half, half]])
    return GroundFootprint(poly, "person", 0.9)


def feed(m, t0, t1, positions, height_ok=True):
    """Detector frames at 15 Hz from t0 to t1 with an obstacle at positions(t); fresh pad looks."""
    t = t0
    while t < t1:
        m.add_look(PadLook(t, True, 120.0))
        m.add_detections(t, [person_at(positions(t))] if positions is not None else [])
        t += 1 / 15
    return t


def test_a_person_inside_the_margin_blocks():
    m = monitor(margin_m=0.5)
    t = feed(m, 0.0, 0.5, lambda t: (0.0, 1.2))  # 0.9 m from the centre line: inside 0.6 + 0.5
    v = m.assess(t, 4.0)
    assert v.hold and v.cause == "obstacle" and "person" in v.reason


def test_a_person_beside_the_margin_does_not_block():
    m = monitor(margin_m=0.5)
    t = feed(m, 0.0, 1.0, lambda t: (0.0, 2.0))  # edge 1.7 m: 0.6 m outside the margin
    assert m.assess(t, 4.0).clear


def test_a_person_walking_towards_the_pad_blocks_before_arriving():
    m = monitor(margin_m=0.5, prediction_horizon_s=2.0)
    t = feed(m, 0.0, 0.8, lambda t: (0.0, 4.0 - 1.2 * t))  # at 3.0 m, walking in at 1.2 m/s
    v = m.assess(t, 4.0)
    assert v.hold and v.cause == "predicted", v
    eta = float(v.reason.split("in ")[-1].split(" s")[0])
    assert 0.5 < eta <= 2.0


def test_a_person_walking_past_does_not_block():
    m = monitor(margin_m=0.5, prediction_horizon_s=2.0)
    t = feed(m, 0.0, 1.5, lambda t: (-3.0 + 1.2 * t, 3.0))  # along a line 3 m beside the pad
    assert m.assess(t, 4.0).clear


def covered_report(t, fraction):
    n = 144
    covered = int(round(fraction * n))
    return PadSurfaceReport(t, n, covered, 200.0, np.zeros((12, 12), bool))


def test_occlusion_blocks_once_it_persists():
    m = monitor(occlusion_fraction=0.04, occlusion_confirm_s=0.3)
    m.add_look(PadLook(0.0, True, 120.0, covered_report(0.0, 0.1)))
    m.add_detections(0.0, [])
    assert m.assess(0.0, 4.0).clear  # one look is not yet an occlusion
    for k in range(1, 12):
        m.add_look(PadLook(k / 30, True, 120.0, covered_report(k / 30, 0.1)))
    m.add_detections(11 / 30, [])
    v = m.assess(11 / 30, 4.0)
    assert v.hold and v.cause == "occlusion" and "10%" in v.reason
    m.add_look(PadLook(0.5, True, 120.0, covered_report(0.5, 0.0)))
    assert m.assess(0.5, 4.0).clear


@pytest.mark.parametrize("height, expected", [(6.0, "clear"), (3.0, "pause"), (1.0, "clear")])
def test_no_evidence_below_the_safe_height_stops_the_descent(height, expected):
    m = monitor(safe_height_m=5.0, last_look_height_m=1.5, evidence_max_age_s=0.5, no_evidence_hold_s=1.5)
    feed(m, 0.0, 0.5, None)
    v = m.assess(1.0, height)  # 0.5 s without a look
    assert {"clear": v.clear, "pause": not v.clear and not v.hold}[expected]
    later = m.assess(2.5, height)
    if expected == "pause":
        assert later.hold and later.cause == "no_evidence" and "camera stalled" in later.reason


def test_no_evidence_names_the_cause():
    m = monitor()
    for k in range(30):
        m.add_look(PadLook(k / 30, False, 4.0))  # black frames
        m.add_detections(k / 30, [])
    assert "too dark" in m.assess(1.2, 3.0).reason
    m2 = monitor()
    for k in range(30):
        m2.add_look(PadLook(k / 30, True, 120.0))  # the pad is seen, the detector is silent
    assert "detector stalled" in m2.assess(1.0, 3.0).reason


def test_polygon_distance():
    a = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert polygon_distance(a, a + [3.0, 0.0]) == pytest.approx(2.0, abs=1e-4)
    assert polygon_distance(a, a + [0.5, 0.5]) == 0.0


# ----------------------------------------------------------------------------- pad surface


@pytest.fixture(scope="module")
def scene(demo_mission):
    cam = CameraModel.from_config(demo_mission.camera)
    pad = ArucoPadGeometry.from_config(demo_mission.mission.pad.aruco)
    obstacles = (SimObstacle(kind="box", path=(ObstacleWaypoint(north_m=0.1, east_m=0.25),)),
                 SimObstacle(kind="person", path=(ObstacleWaypoint(north_m=0.3, east_m=0.0),)))
    renderer = SceneRenderer(cam, pad, (0.0, 0.0), math.radians(30), seed=2, obstacles=obstacles)
    return cam, pad, renderer, demo_mission.vehicle.camera_mount


def look(scene, height, active, gain=1.0, seed=0):
    cam, pad, renderer, mount = scene
    pose = camera_pose([0.3, -0.2, -height], 0.03, -0.02, 0.5, mount.offset_frd_m, 0.0)
    st = np.array([[a, o.path[0].north_m, o.path[0].east_m, 0.3] for a, o in zip(active, renderer.obstacles)])
    img = renderer.render(pose, None, st).astype(np.float32) * gain
    img += np.random.default_rng(seed).normal(0, 2.0, img.shape)
    img = np.clip(img, 0, 255).astype(np.uint8)
    obs = ArucoPadDetector(pad, cam).detect(img, 0.0)
    assert obs is not None
    return PadSurfaceCheck(pad, cam).check(img, obs)


@pytest.mark.parametrize("height", [2.0, 4.0, 8.0])
@pytest.mark.parametrize("gain", [0.5, 1.0, 1.3])
def test_a_clear_pad_reads_clear_in_any_light(scene, height, gain):
    rep = look(scene, height, [0, 0], gain)
    assert rep.judged and rep.covered_fraction < SafetyConfig().occlusion_fraction / 2, rep


@pytest.mark.parametrize("height", [2.0, 4.0, 8.0])
def test_a_box_on_the_pad_reads_covered(scene, height):
    rep = look(scene, height, [1, 0])
    assert rep.covered_fraction >= 2 * SafetyConfig().occlusion_fraction, rep


@pytest.mark.parametrize("offset_m", [0.3, 0.6])
def test_a_pose_that_is_off_is_no_evidence_not_a_covered_pad(scene, offset_m):
    """On PX4 SITL a pose that was off (the camera drawn from the autopilot's estimate) read as
    the pad 35-100 % covered and held the landing; it is no look at the pad at all."""
    import dataclasses

    cam, pad, renderer, mount = scene
    pose = camera_pose([0.3, -0.2, -4.0], 0.03, -0.02, 0.5, mount.offset_frd_m, 0.0)
    img = renderer.render(pose, None, np.zeros((2, 4)))
    obs = ArucoPadDetector(pad, cam).detect(img, 0.0)
    off = dataclasses.replace(obs, translation_cam_m=obs.translation_cam_m + np.array([offset_m, 0.0, 0.0]))
    check = PadSurfaceCheck(pad, cam)
    assert check.check(img, obs).judged  # the true pose: judged, and clear
    rep = check.check(img, off)
    assert not rep.judged and rep.misregistered, rep


def shadowed_look(demo_mission, height, sun, obstacle, colour_of_sheet=None):
    """The pad from `height` with the vehicle's own shadow and `obstacle` (kind, north, east)
    casting theirs; colour_of_sheet: a flat sheet of that BGR colour laid over a quarter of it."""
    from sitl.scenario import Sun

    cam = CameraModel.from_config(demo_mission.camera)
    pad = ArucoPadGeometry.from_config(demo_mission.mission.pad.aruco)
    mount = demo_mission.vehicle.camera_mount
    kind, north, east = obstacle
    renderer = SceneRenderer(cam, pad, (0.0, 0.0), math.radians(30), seed=2, sun=Sun(**sun),
                             obstacles=(SimObstacle(kind=kind, path=(ObstacleWaypoint(north_m=north, east_m=east),)),))
    pos = np.array([-0.2, 0.1, -height])
    pose = camera_pose(pos, 0.02, -0.01, math.radians(30), mount.offset_frd_m, 0.0)
    img = renderer.render(pose, None, np.array([[1.0, north, east, 0.3]]), vehicle=(pos, math.radians(30)))
    img = np.clip(img + np.random.default_rng(0).normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
    obs = ArucoPadDetector(pad, cam).detect(img, 0.0)
    assert obs is not None
    if colour_of_sheet is not None:  # a flat sheet over the pad's -y, +x quarter (its print hidden)
        corners = np.array([[0.6, -0.6, 0], [0.6, 0, 0], [0, 0, 0], [0, -0.6, 0]], float)
        rvec, _ = cv2.Rodrigues(obs.rotation_cam_from_pad)
        px, _ = cv2.projectPoints(corners, rvec, obs.translation_cam_m, cam.matrix, cam.distortion)
        cv2.fillConvexPoly(img, px.reshape(-1, 2).astype(np.int32), colour_of_sheet)
    return PadSurfaceCheck(pad, cam).check(img, obs)


@pytest.mark.parametrize("height", [0.8, 2.0, 4.0])
@pytest.mark.parametrize("sun", [dict(azimuth_deg=0, elevation_deg=20), dict(azimuth_deg=200, elevation_deg=35),
                                 dict(azimuth_deg=135, elevation_deg=75)])
def test_shadows_across_the_pad_read_clear(demo_mission, height, sun):
    """The vehicle's own shadow under it, and a long one of a person standing 1.5 m from the pad's
    centre, across the print: with the vehicle's shadow on by default, the old check (one light
    level for the whole pad) held landings on PX4-like runs (5-20 % of the pad 'covered')."""
    rep = shadowed_look(demo_mission, height, sun, ("person", 1.5 * math.cos(math.radians(sun["azimuth_deg"])),
                                                      1.5 * math.sin(math.radians(sun["azimuth_deg"]))))
    assert rep.judged and rep.covered_fraction < SafetyConfig().occlusion_fraction / 2, rep


@pytest.mark.parametrize("height", [2.7, 4.0])
@pytest.mark.parametrize("where", [(0.3, 0.2), (-0.4, 0.3)])
def test_a_person_in_grey_standing_on_the_pad_reads_covered(demo_mission, height, where):
    """Grey clothing over the print's white is as dark as a shadow and as neutral; it also covers
    black print, which a shadow leaves black, and that gives it away (the shade explanation taken
    alone read 5-11 % here, and let a person walking across the pad through in the study)."""
    from sitl.scenario import Sun

    cam = CameraModel.from_config(demo_mission.camera)
    pad = ArucoPadGeometry.from_config(demo_mission.mission.pad.aruco)
    mount = demo_mission.vehicle.camera_mount
    renderer = SceneRenderer(cam, pad, (0.0, 0.0), math.radians(30), seed=1, sun=Sun(azimuth_deg=13, elevation_deg=36),
                             obstacles=(SimObstacle(kind="person", path=(ObstacleWaypoint(north_m=where[0], east_m=where[1]),)),))
    pos = np.array([0.1, -0.1, -height])
    pose = camera_pose(pos, 0.01, -0.01, math.radians(59), mount.offset_frd_m, 0.0)
    img = renderer.render(pose, None, np.array([[1.0, *where, 0.8]]), vehicle=(pos, math.radians(59)))
    obs = ArucoPadDetector(pad, cam).detect(img, 0.0)
    assert obs is not None
    rep = PadSurfaceCheck(pad, cam).check(img, obs)
    assert rep.covered_fraction >= 0.12, rep


@pytest.mark.parametrize("sheet", [(70, 130, 175), (40, 40, 40), (120, 60, 20)])  # cardboard, black, navy
def test_a_flat_sheet_is_no_shadow(demo_mission, sheet):
    """What a second light level could explain in brightness is still covered where it changes
    the white's colour (cardboard, navy) or is darker than any shadow (black)."""
    rep = shadowed_look(demo_mission, 3.0, dict(azimuth_deg=0, elevation_deg=30), ("person", 1.5, 0.0), sheet)
    assert rep.covered_fraction >= 0.15, rep


def test_a_pad_too_small_in_the_image_is_not_judged(scene):
    assert not look(scene, 16.0, [1, 0]).judged


def test_a_detection_that_cannot_be_put_on_the_ground_is_judged_in_the_image(demo_mission):
    from types import SimpleNamespace

    from companion.estimation.ground import GroundProjector
    from companion.perception.onnx_models import Detection
    from companion.pipeline import ObstaclePerception

    cam = CameraModel.from_config(demo_mission.camera)
    m = monitor()
    pad = SimpleNamespace(last_observation=SimpleNamespace(box_px=(600, 300, 700, 400), range_m=5.0, timestamp=1.0,
                                                           feature_boxes_px=()))
    history = SimpleNamespace(pose_at=lambda t: None)  # no vehicle pose for this frame
    boxes = [(650, 380, 720, 460)]  # overlaps the pad's box in the image
    detector = SimpleNamespace(detect=lambda img, t: [Detection(b, 0.8, 0, "person") for b in boxes])
    watch = ObstaclePerception(None, detector, history, GroundProjector(cam, demo_mission.vehicle.camera_mount), m, pad,
                               lambda: None, 0.5, 15.0)
    watch.process(np.zeros((720, 1280, 3), np.uint8), 1.0)
    v = m.assess(1.0, 4.0)
    assert v.hold and "(image)" in v.reason
    boxes[:] = [(100, 100, 150, 150)]  # far from the pad in the image
    watch.process(np.zeros((720, 1280, 3), np.uint8), 2.0)
    assert not m.assess(2.0, 8.0).hold
