"""The real OpenCV ArUco detector on frames rendered by the simulator's camera model."""

import math

import numpy as np
import pytest

from companion.camera import CameraModel
from companion.config import ArucoPadConfig, CameraMount, load_camera
from companion.estimation.target import measurement_from_observation
from companion.estimation.vehicle_state import Pose
from companion.geometry import camera_rotation_in_body, rot_ned_from_body
from companion.pads import ArucoPadGeometry
from companion.perception.aruco_pad import ArucoPadDetector
from sitl.render import SceneRenderer, camera_pose

from .conftest import REPO

MOUNT = CameraMount(offset_frd_m=(0.1, 0.0, 0.05), yaw_deg=0.0)
PAD_NED = (3.0, -2.0)
PAD_HEADING = math.radians(30)


@pytest.fixture(scope="module")
def scene():
    cam = CameraModel.from_config(load_camera(REPO / "config" / "camera_sim.yaml"))
    pad = ArucoPadGeometry.from_config(ArucoPadConfig())
    return cam, pad, SceneRenderer(cam, pad, PAD_NED, PAD_HEADING, seed=3), ArucoPadDetector(pad, cam)


def observe(scene, pos, roll=0.0, pitch=0.0, yaw=0.0, crop=None):
    cam, pad, renderer, det = scene
    pose = camera_pose(pos, roll, pitch, yaw, MOUNT.offset_frd_m, MOUNT.yaw_deg)
    img = renderer.render(pose)
    if crop is not None:
        img = img.copy()
        img[crop] = 90  # cover part of the view
    r_nb = rot_ned_from_body(roll, pitch, yaw)
    gravity = (r_nb @ camera_rotation_in_body(0.0)).T @ [0, 0, 1]
    obs = det.detect(img, 1.0, gravity)
    return obs, Pose(1.0, np.asarray(pos, float), roll, pitch, yaw)


@pytest.mark.parametrize("height", [20.0, 10.0, 4.0, 1.5, 0.7])
def test_pad_pose_from_all_heights(scene, height):
    off = 0.3 if height > 1.0 else 0.05
    pos = (PAD_NED[0] + off, PAD_NED[1] - 0.7 * off, -height)
    obs, pose = observe(scene, pos, roll=0.05, pitch=-0.08, yaw=0.4)
    assert obs is not None, f"pad not found at {height} m"
    m = measurement_from_observation(obs, pose, MOUNT)
    err = np.linalg.norm(m.pad_ned[:2] - np.array(PAD_NED))
    assert err < max(0.01, 0.004 * height), err  # better than 0.4 % of height
    # PnP range from a pad 60 px wide (20 m) is the weakest figure: within 2.5 %.
    assert abs(m.height_above_pad_m - height) < max(0.02, 0.025 * height)
    assert abs(math.degrees(math.remainder(m.pad_heading - PAD_HEADING, 2 * math.pi))) < 1.5


def test_box_is_min_max_of_all_corners(scene):
    _cam, pad, _r, det = scene
    obs, _ = observe(scene, (PAD_NED[0], PAD_NED[1], -6.0), yaw=0.2)
    cam, _, renderer, _ = scene
    img = renderer.render(camera_pose((PAD_NED[0], PAD_NED[1], -6.0), 0, 0, 0.2, MOUNT.offset_frd_m, 0))
    corners = np.concatenate(list(det.detect_markers(img).values()))
    assert obs.box_px == pytest.approx((corners[:, 0].min(), corners[:, 1].min(), corners[:, 0].max(), corners[:, 1].max()))
    assert set(obs.features_seen) == {0, 1, 2, 3, 4}


def test_one_marker_in_view_still_gives_the_pose(scene):
    # Vehicle displaced so that one corner marker is near the image centre; cover all but that one.
    cam, pad, renderer, det = scene
    m0 = pad.marker(0)
    ch, sh = math.cos(PAD_HEADING), math.sin(PAD_HEADING)
    mn = PAD_NED[0] + ch * m0.x_m - sh * m0.y_m
    me = PAD_NED[1] + sh * m0.x_m + ch * m0.y_m
    pos = (mn - 0.1, me, -2.0)
    obs, pose = observe(scene, pos, yaw=PAD_HEADING, pitch=-0.05)
    assert obs is not None
    assert 0 in obs.features_seen
    # Cover everything except a window around the image centre so only marker 0 remains.
    mask = np.ones((cam.height, cam.width), bool)
    mask[200:520, 440:840] = False
    obs1, pose = observe(scene, pos, yaw=PAD_HEADING, pitch=-0.05, crop=mask)
    assert obs1 is not None and obs1.features_seen == (0,)
    m = measurement_from_observation(obs1, pose, MOUNT)
    assert np.linalg.norm(m.pad_ned[:2] - np.array(PAD_NED)) < 0.03
    assert abs(m.height_above_pad_m - 2.0) < 0.05
    # The markers that should be in view but are covered are reported as expected-not-seen.
    assert set(obs1.features_expected) - set(obs1.features_seen)


def test_no_pad_in_view_gives_none(scene):
    obs, _ = observe(scene, (PAD_NED[0] + 30, PAD_NED[1], -10.0))
    assert obs is None


def test_markers_of_other_ids_are_ignored(scene):
    cam, pad, renderer, det = scene
    other = ArucoPadGeometry.from_config(ArucoPadConfig(markers=(
        {"id": 20, "x_m": 0.0, "y_m": 0.0, "size_m": 0.5},)))
    r2 = SceneRenderer(cam, other, PAD_NED, 0.0)
    img = r2.render(camera_pose((PAD_NED[0], PAD_NED[1], -4.0), 0, 0, 0, MOUNT.offset_frd_m, 0))
    assert det.detect(img, 0.0) is None
