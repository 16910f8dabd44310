"""The shipped pattern-pad model (real onnxruntime) with the A-YOLOX paper's positioning, on rendered
frames whose truth is known: the simulator's 1280x720 camera and the synthetic-data renderer."""

import dataclasses
import math

import numpy as np
import pytest

from companion.camera import CameraModel
from companion.config import CameraConfig, load_mission
from companion.geometry import camera_rotation_in_body, rot_ned_from_body
from companion.pads import PatternPadGeometry
from companion.perception.pattern_pad import DEFAULT_PATTERN_MODEL, OUTER_FEATURE, PatternPadDetector
from companion.perception.pattern_positioning import (
    LEVELLED_TOLERANCE,
    best_pad_box,
    find_triangle,
    level_boxes,
    plausible_pads,
)
from companion.training.synthetic import PadPose, paste_pad, ring_labels
from sitl.render import SceneRenderer, camera_pose

from .conftest import REPO

PAD = PatternPadGeometry(1.0)
MISSION = load_mission(REPO / "missions" / "pattern.yaml")
CAMERA = CameraModel.from_config(MISSION.camera)
MOUNT = MISSION.vehicle.camera_mount
HEADING = math.radians(30.0)


@pytest.fixture(scope="module")
def detector():
    return PatternPadDetector(PAD, CAMERA, DEFAULT_PATTERN_MODEL)


def _view(height, north, east, yaw, roll=0.02, pitch=-0.03):
    renderer = SceneRenderer(CAMERA, PAD, (0.0, 0.0), HEADING, seed=3)
    pos = np.array([north, east, -height])
    pose = camera_pose(pos, roll, pitch, yaw, MOUNT.offset_frd_m, MOUNT.yaw_deg)
    img = renderer.render(pose)
    gravity = (rot_ned_from_body(roll, pitch, yaw) @ camera_rotation_in_body(MOUNT.yaw_deg)).T @ np.array([0.0, 0.0, 1.0])
    return img, pose, gravity


def _project(pose, pad_xy):
    """A pad-frame point to distorted pixels, through the renderer's camera pose."""
    c, s = math.cos(HEADING), math.sin(HEADING)
    ned = np.array([c * pad_xy[0] - s * pad_xy[1], s * pad_xy[0] + c * pad_xy[1], 0.0])
    cam = pose.rotation_cam_from_ned @ (ned - pose.position_ned)
    return CAMERA.project(cam[None], np.zeros(3), np.zeros(3))[0]


@pytest.mark.parametrize(("height", "north", "east", "yaw_deg"), [(2.5, 0.2, -0.1, 55.0), (4.0, -0.3, 0.4, -20.0)])
def test_low_altitude_heading_and_landing_point_on_rendered_frames(detector, height, north, east, yaw_deg):
    img, pose, gravity = _view(height, north, east, math.radians(yaw_deg))
    detector.window = None
    detector.detect(img, 0.0, gravity)  # finds the pad in the whole frame, then looks in its window
    obs = detector.detect(img, 0.0, gravity)
    assert obs is not None and obs.heading_known and {0, 1, 2} <= set(obs.features_seen)  # the low-altitude pose
    markers = [b for lab, b in detector.last_boxes if lab == "marker"]
    ideal = CAMERA.undistort_points(np.array([m.centre for m in markers]))
    match = find_triangle(markers, PAD.triangle_shape(), LEVELLED_TOLERANCE, level_boxes(markers, ideal, CAMERA.matrix, gravity))
    assert match is not None
    apex_true = _project(pose, (0.0, 0.0))
    base_true = _project(pose, (PAD.marker_centres_m[1][0], 0.0))
    d = base_true - apex_true
    theta_true = math.degrees(math.atan2(-d[0], d[1]))
    assert abs(math.remainder(match.theta_deg - theta_true, 360.0)) < 2.0
    assert np.linalg.norm(match.apex_px - apex_true) < 2.0


def test_high_altitude_picks_the_nearer_pad_among_several(detector):
    rng = np.random.default_rng(4)
    img = np.clip(rng.normal(110, 12, (480, 640, 3)), 0, 255).astype(np.uint8)
    k = np.array([[457.0, 0, 320], [0, 457.0, 240], [0, 0, 1]])
    near = PadPose(k, np.eye(3), np.array([-2.0, -1.0, 14.0]))
    far = PadPose(k, np.eye(3), np.array([3.0, 1.5, 24.0]))
    for p in (near, far):
        assert paste_pad(img, p, PAD, rng)
    detector.window = None
    pads = [b for lab, b in detector.detect_boxes(img) if lab == "pad"]
    assert len(plausible_pads(pads)) == 2
    chosen = best_pad_box(pads)
    x, y, w, h = ring_labels(near, PAD, 640, None)[0].box
    assert abs(chosen.centre[0] - (x + w / 2)) < 2.0 and abs(chosen.centre[1] - (y + h / 2)) < 2.0


def test_no_pad_in_an_empty_field(detector):
    renderer = SceneRenderer(CAMERA, PAD, (500.0, 500.0), 0.0, seed=9)  # the pad far out of view
    img = renderer.render(camera_pose(np.array([0.0, 0.0, -15.0]), 0.0, 0.0, 0.0, MOUNT.offset_frd_m, MOUNT.yaw_deg))
    detector.window = None
    assert detector.detect(img, 0.0, np.array([0.0, 0.0, 1.0])) is None


def test_a_bad_model_file_is_named(tmp_path):
    from companion.errors import ModelFileError

    bad = tmp_path / "pad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(ModelFileError, match="pad.onnx"):
        PatternPadDetector(PAD, CameraModel.from_config(CameraConfig(image_size=(640, 480),
                                                                    camera_matrix=((500, 0, 320), (0, 500, 240), (0, 0, 1)))), bad)


def _watch_with(detector, pad_pipeline, boxes):
    from types import SimpleNamespace

    from companion.config import SafetyConfig
    from companion.estimation.ground import GroundProjector
    from companion.perception.onnx_models import Detection
    from companion.pipeline import ObstaclePerception
    from companion.safety.monitor import PadLook, PadSafetyMonitor

    monitor = PadSafetyMonitor(SafetyConfig(), PAD.size_m, lambda: (np.zeros(2), 0.0), detector_expected=True)
    monitor.add_look(PadLook(5.0, True, 120.0))  # the pad seen clear in this frame
    obstacles = SimpleNamespace(detect=lambda img, t: [Detection(b, 0.37, 0, label) for label, b in boxes])
    history = SimpleNamespace(pose_at=lambda t: None)  # judged in the image, against the pad's box
    watch = ObstaclePerception(None, obstacles, history, GroundProjector(CAMERA, MOUNT), monitor, pad_pipeline,
                               lambda: None, 0.5, 15.0, print_lookalikes=MISSION.mission.safety.obstacles.print_lookalikes)
    return watch, monitor


@pytest.mark.parametrize("height", [16.0, 3.0])
def test_a_ball_that_is_the_pads_own_print_is_no_obstacle_but_a_person_there_or_a_ball_beside_it_is(detector, height):
    """In flight, NanoDet took the outer ring seen from 14-18 m for a sports ball on the pad and
    held the landing. Boxes from the real pad detector on a rendered frame: a ball detected on a
    printed feature it found is the print; a person there, or a ball where nothing is printed, is not."""
    from types import SimpleNamespace

    img, pose, gravity = _view(height, 0.0, 0.0, 0.0, 0.0, 0.0)
    detector.window = None
    detector.detect(img, 5.0, gravity)
    obs = detector.detect(img, 5.0, gravity)
    assert obs is not None and obs.feature_boxes_px
    if height < 10:
        assert obs.heading_known and 0 in obs.features_seen
        feature = obs.feature_boxes_px[0]  # the apex pattern
    else:
        assert OUTER_FEATURE in obs.features_seen
        feature = obs.feature_boxes_px[-1]  # the outer ring (listed after any small patterns)
    w = feature[2] - feature[0]
    nudged = (feature[0] + 0.08 * w, feature[1] - 0.05 * w, feature[2] + 0.1 * w, feature[3])  # the detector's own box
    pad = SimpleNamespace(last_observation=obs)
    ball = 0.3 * w
    beside = (obs.box_px[2] - ball, obs.box_px[3] - ball, obs.box_px[2], obs.box_px[3])  # a pad corner: nothing printed
    cases = [([("sports ball", nudged)], False), ([("person", nudged)], True), ([("sports ball", beside)], True)]
    for boxes, holds in cases:
        watch, monitor = _watch_with(detector, pad, boxes)
        watch.process(img, 5.0)
        assert monitor.assess(5.0, height).hold is holds, (boxes, obs.feature_boxes_px)
        assert watch.print_detections == (0 if holds else 1)
    # A pad look from another moment says nothing about this frame.
    stale = SimpleNamespace(last_observation=dataclasses.replace(obs, timestamp=5.0 - 1.0))
    watch, monitor = _watch_with(detector, stale, [("sports ball", nudged)])
    watch.process(img, 5.0)
    assert monitor.assess(5.0, height).hold


def test_the_tracking_window_goes_into_the_input_the_shipped_model_was_trained_for(tmp_path):
    """The model learned 320 px scenes enlarged to its input; the product must cut and enlarge
    its window the same way, or it runs the network at a pixel scale it was not trained for."""
    from companion.config import PatternPadConfig
    from companion.training.evaluation import DEFAULT_INPUT, model_input_size
    from companion.training.synthetic import IMAGE_SIZE

    cfg = PatternPadConfig()
    assert model_input_size(DEFAULT_PATTERN_MODEL) == cfg.tracking_input_size
    assert cfg.tracking_window_px == IMAGE_SIZE
    lone = tmp_path / "bare.onnx"
    lone.write_bytes(DEFAULT_PATTERN_MODEL.read_bytes())
    assert model_input_size(lone) == DEFAULT_INPUT  # no record beside it: the plain 320


def test_a_broken_model_record_is_named(tmp_path):
    from companion.errors import ModelFileError
    from companion.training.evaluation import model_input_size

    model = tmp_path / "m.onnx"
    model.write_bytes(DEFAULT_PATTERN_MODEL.read_bytes())
    model.with_suffix(".json").write_text("{not json")
    with pytest.raises(ModelFileError, match="m.json: not a readable model record"):
        model_input_size(model)


def test_the_evaluation_scores_the_boxes_the_products_detector_gives(detector, tmp_path):
    """companion eval measures the model as the product runs it: above the product's score
    threshold, the evaluated detections are the tracking network's (same NMS, same input)."""
    from companion.training.evaluation import coco_detections, model_input_size
    from companion.training.synthetic import HARD_CONDITIONS, write_dataset

    write_dataset(tmp_path, 6, seed=21, conditions=HARD_CONDITIONS, progress=False)
    size = model_input_size(DEFAULT_PATTERN_MODEL)
    results = coco_detections(DEFAULT_PATTERN_MODEL, tmp_path, size, threads=1, progress=False)
    threshold = detector.track.score_threshold
    import cv2

    compared = 0
    for k in range(6):
        img = cv2.imread(str(tmp_path / "images" / f"{k:06d}.jpg"))
        ours = sorted((d.class_id + 1, *np.round(d.box, 3)) for d in detector.track.detect(img))
        evaluated = sorted((r["category_id"], *np.round([r["bbox"][0], r["bbox"][1], r["bbox"][0] + r["bbox"][2],
                                                         r["bbox"][1] + r["bbox"][3]], 3))
                           for r in results if r["image_id"] == k + 1 and r["score"] >= threshold)
        assert evaluated == ours
        compared += len(ours)
    assert compared >= 6  # the scenes hold pads and markers to compare
