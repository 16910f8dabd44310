"""The camera's tilt measured against the level pad (real OpenCV ArUco on rendered frames): an
autopilot attitude off by PX4's 20-60 mrad is found and taken out of the pad's measurement."""

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.camera import CameraModel
from companion.config import ArucoPadConfig, CameraMount, load_camera
from companion.estimation.camera_tilt import CameraTiltEstimator
from companion.estimation.target import measurement_from_observation
from companion.estimation.vehicle_state import Pose
from companion.geometry import camera_rotation_in_body, rot_ned_from_body
from companion.pads import ArucoPadGeometry
from companion.perception.aruco_pad import ArucoPadDetector
from sitl.render import SceneRenderer, camera_pose

from .conftest import REPO

MOUNT = CameraMount(offset_frd_m=(0.1, 0.0, 0.05), yaw_deg=0.0)
PAD_NED = np.array([3.0, -2.0])
R_BC = camera_rotation_in_body(0.0)
# PX4 v1.16 EKF2 on SIH against SIH's truth, one landing (2026-12-25): roll +40, pitch -37 mrad.
ROLL_ERROR, PITCH_ERROR = 0.035, -0.02


@pytest.fixture(scope="module")
def scene():
    cam = CameraModel.from_config(load_camera(REPO / "config" / "camera_sim.yaml"))
    pad = ArucoPadGeometry.from_config(ArucoPadConfig())
    return SceneRenderer(cam, pad, tuple(PAD_NED), math.radians(30), seed=3), ArucoPadDetector(pad, cam)


def frames(scene, heights, roll_error=ROLL_ERROR, pitch_error=PITCH_ERROR, seed=1):
    """(observation, pose the autopilot reports, its rotation) per frame: the camera rendered from
    the true attitude, the autopilot's off by the error."""
    renderer, detector = scene
    rng = np.random.default_rng(seed)
    out = []
    for k, h in enumerate(heights):
        roll, pitch, yaw = rng.normal(0, 0.04), rng.normal(0, 0.04), 0.5
        pos = np.array([PAD_NED[0] + rng.normal(0, 0.05 * h), PAD_NED[1] + rng.normal(0, 0.05 * h), -h])
        img = renderer.render(camera_pose(pos, roll, pitch, yaw, MOUNT.offset_frd_m, MOUNT.yaw_deg))
        img = np.clip(img.astype(np.int16) + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
        pose = Pose(0.05 * k, pos, roll + roll_error, pitch + pitch_error, yaw)
        r_nb = rot_ned_from_body(pose.roll, pose.pitch, pose.yaw)
        obs = detector.detect(img, pose.t, (r_nb @ R_BC).T @ [0.0, 0.0, 1.0])
        assert obs is not None, h
        out.append((obs, pose, r_nb))
    return out


def horizontal_error(obs, pose, r_nb=None) -> float:
    m = measurement_from_observation(obs, pose, MOUNT, r_nb)
    return float(np.linalg.norm(m.pad_ned[:2] - PAD_NED))


def test_the_autopilots_tilt_error_is_measured_on_the_pad_and_taken_out_of_the_measurement(scene):
    est = CameraTiltEstimator()
    used = [est.update(pose.t, obs, r_nb, R_BC) for obs, pose, r_nb in frames(scene, np.linspace(3.5, 0.8, 24))]
    assert sum(used) >= 20, used
    # In the body frame: a roll error turns about x, a pitch error about y.
    assert abs(est.error_body[0] - ROLL_ERROR) < 0.006, est.error_body
    assert abs(est.error_body[1] - PITCH_ERROR) < 0.006, est.error_body
    assert abs(est.error_body[2]) < 0.003
    # Fresh frames, measured with the attitude as the autopilot gives it and as corrected:
    # 40 mrad of tilt is 4 cm per metre of height; corrected, within 1.5 cm from 1-3 m.
    for obs, pose, r_nb in frames(scene, (3.0, 2.0, 1.0), seed=7):
        raw, fixed = horizontal_error(obs, pose), horizontal_error(obs, pose, est.corrected(r_nb))
        assert raw > 0.03 * -pose.position_ned[2], raw
        assert fixed < 0.015, (pose.position_ned[2], raw, fixed)


def test_an_attitude_that_is_right_is_left_alone(scene):
    est = CameraTiltEstimator()
    for obs, pose, r_nb in frames(scene, np.linspace(3.0, 1.0, 12), roll_error=0.0, pitch_error=0.0):
        est.update(pose.t, obs, r_nb, R_BC)
    assert est.updates == 12 and est.error_rad < 0.006, est.error_body


def test_poses_that_cannot_tell_the_tilt_are_not_used(scene):
    est = CameraTiltEstimator()
    # From 8 m the pad's corners span too few pixels (per frame 30 mrad loose).
    for obs, pose, r_nb in frames(scene, (8.0, 9.0)):
        assert not est.update(pose.t, obs, r_nb, R_BC)
    # A pose whose tilt came from the attitude itself (a level pose, a followed print).
    (obs, pose, r_nb), = frames(scene, (2.0,))
    assert not est.update(pose.t, replace(obs, tilt_from_image=False), r_nb, R_BC)
    # Switched off (a pad that does not lie level).
    assert not CameraTiltEstimator(enabled=False).update(pose.t, obs, r_nb, R_BC)
    assert est.updates == 0 and np.array_equal(est.corrected(r_nb), r_nb)


def test_a_difference_larger_than_any_attitude_error_is_a_pad_that_is_not_level(scene):
    """0.15 rad (8.6 deg) between the pad's down and the attitude's: a ramp or a wrong pose, not
    an estimator's error."""
    est = CameraTiltEstimator()
    for obs, pose, r_nb in frames(scene, (3.0, 2.0), roll_error=0.15, pitch_error=0.0):
        assert not est.update(pose.t, obs, r_nb, R_BC)
    assert est.rejected == 2 and est.updates == 0


@pytest.mark.parametrize("from_pad", [True, False])
def test_the_pipelines_measurements_are_taken_with_the_corrected_attitude(scene, from_pad):
    """Frames through PerceptionPipeline.process, the attitude history off by the error: after a
    second of descent from 3 m the measurement at 1.5-1 m is within 1 cm with the correction,
    and off by the tilt times the height without it."""
    from companion.config import EstimationConfig
    from companion.estimation.vehicle_state import StateHistory
    from companion.pipeline import PerceptionPipeline

    renderer, detector = scene
    cam = CameraModel.from_config(load_camera(REPO / "config" / "camera_sim.yaml"))
    history = StateHistory()
    pipe = PerceptionPipeline(None, detector, history, MOUNT, EstimationConfig(camera_tilt_from_pad=from_pad,
                                                                                 pad_following_below_m=0.0), camera=cam)
    errors = []
    for k, h in enumerate(np.linspace(3.0, 1.0, 30)):
        t = 100.0 + 0.05 * k
        pos = np.array([PAD_NED[0] + 0.1, PAD_NED[1] - 0.05, -h])
        roll, pitch, yaw = 0.01 * math.sin(k / 3), -0.01 * math.cos(k / 4), 0.5
        for dt in (-0.02, 0.0, 0.02):
            history.add_position(t + dt, pos)
            history.add_attitude(t + dt, roll + ROLL_ERROR, pitch + PITCH_ERROR, yaw)
        img = renderer.render(camera_pose(pos, roll, pitch, yaw, MOUNT.offset_frd_m, MOUNT.yaw_deg))
        assert pipe.process(img, t) is not None
        m = pipe.last_measurement
        errors.append((h, float(np.linalg.norm(m.pad_ned[:2] - PAD_NED))))
    late = [e for h, e in errors if h <= 1.5]
    if from_pad:
        assert max(late) < 0.01, errors
        assert pipe.counters["camera_tilt_updates"] >= 20 and 30 <= pipe.counters["camera_tilt_mrad"] <= 50
    else:
        assert min(late) > 0.03, errors  # 40 mrad x 1-1.5 m
        assert pipe.counters["camera_tilt_updates"] == 0
