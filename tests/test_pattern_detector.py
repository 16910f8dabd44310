"""The shipped pattern-pad model (real onnxruntime) with seed 000's positioning, on rendered
frames whose truth is known: the simulator's 1280x720 camera and the synthetic-data renderer."""

import math

import numpy as np
import pytest

from companion.camera import CameraModel
from companion.config import CameraConfig, load_mission
from companion.geometry import camera_rotation_in_body, rot_ned_from_body
from companion.pads import PatternPadGeometry
from companion.perception.pattern_pad import DEFAULT_PATTERN_MODEL, PatternPadDetector
from companion.perception.pattern_positioning import LEVELLED_TOLERANCE, best_pad_box, find_triangle, level_boxes, plausible_pads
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
