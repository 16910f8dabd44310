"""Obstacles on the ground: pixel -> ground projection, Kalman tracks, confirmation, memory."""

from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from companion.camera import CameraModel
from companion.estimation.ground import GroundProjector
from companion.estimation.obstacle_tracks import GroundFootprint, GroundTracker
from sitl.render import camera_pose


@dataclass
class Pose:
    roll: float
    pitch: float
    yaw: float
    position_ned: np.ndarray


def square(centre, half=0.3):
    c = np.asarray(centre, float)
    return np.array([c + [-half, -half], c + [half, -half], c + [half, half], c + [-half, half]])


def fp(centre, half=0.3, truncated=False):
    return GroundFootprint(square(centre, half), "person", 0.9, truncated)


def test_ground_projection_inverts_the_camera(demo_mission):
    cam = CameraModel.from_config(demo_mission.camera)
    mount = demo_mission.vehicle.camera_mount
    pose = Pose(0.05, -0.08, 0.52, np.array([9.5, 9.0, -7.0]))
    cp = camera_pose(pose.position_ned, pose.roll, pose.pitch, pose.yaw, mount.offset_frd_m, mount.yaw_deg)
    ground = np.array([[10.3, 12.0, 0.0], [10.0, 10.0, 0.0], [8.0, 9.0, 0.0]])
    px, _ = cv2.projectPoints((ground - cp.position_ned) @ cp.rotation_cam_from_ned.T, np.zeros(3), np.zeros(3),
                              cam.matrix, cam.distortion)
    back = GroundProjector(cam, mount).to_ground(px.reshape(-1, 2), pose, 0.0)
    assert back == pytest.approx(ground[:, :2], abs=1e-3)


def test_a_walking_obstacle_is_confirmed_and_its_velocity_found():
    tr = GroundTracker(confirm_hits=3)
    for k in range(20):
        t = k / 15
        confirmed = tr.step(t, [fp((5.0 - 1.2 * t, 2.0))])
        if k < 2:
            assert not confirmed
    assert len(confirmed) == 1
    assert confirmed[0].velocity_ne == pytest.approx([-1.2, 0.0], abs=0.15)


def test_a_standing_obstacle_does_not_drift():
    tr = GroundTracker()
    rng = np.random.default_rng(3)
    for k in range(60):
        confirmed = tr.step(k / 15, [fp(np.array([2.0, 2.0]) + rng.normal(0, 0.08, 2))])
    assert not confirmed[0].velocity_ne.any()
    assert confirmed[0].position_ne == pytest.approx([2.0, 2.0], abs=0.1)


def test_scattered_false_alarms_never_make_a_track():
    tr = GroundTracker(confirm_hits=3)
    rng = np.random.default_rng(7)
    for k in range(600):  # 40 s at 15 Hz, a false alarm in one frame of three, anywhere in 14 x 8 m
        boxes = [fp(rng.uniform([-7, -4], [7, 4]), rng.uniform(0.1, 0.6))] if rng.random() < 0.33 else []
        assert not tr.step(k / 15, boxes)


def test_an_obstacle_out_of_view_is_remembered_and_one_in_view_unseen_is_dropped():
    tr = GroundTracker(lost_after_s=1.0, memory_s=30.0)
    for k in range(10):
        tr.step(k / 15, [fp((3.0, 0.0))])
    # Out of view for 10 s: kept, where it was.
    for k in range(150):
        kept = tr.step(1.0 + k / 15, [], in_view=lambda ne: False)
    assert len(kept) == 1 and kept[0].position_ne == pytest.approx([3.0, 0.0], abs=0.1)
    # Its place comes into view and it is not there: gone after lost_after_s.
    for k in range(20):
        kept = tr.step(11.0 + k / 15, [], in_view=lambda ne: True)
    assert not kept


def test_a_far_detection_does_not_capture_a_remembered_track():
    tr = GroundTracker()
    for k in range(10):
        tr.step(k / 15, [fp((3.0, 0.0))])
    for k in range(30):
        tr.step(1.0 + k / 15, [], in_view=lambda ne: False)
    tr.step(3.1, [fp((-4.0, 0.0))], in_view=lambda ne: False)
    assert [t.position_ne.round(1).tolist() for t in tr.confirmed()] == [[3.0, 0.0]]


def test_a_box_cut_by_the_image_border_keeps_its_outline_but_barely_moves_the_track():
    tr = GroundTracker(confirm_hits=1)
    tr.step(0.0, [fp((4.0, 0.0), 0.5)])
    tr.step(0.1, [fp((3.8, 0.0), 0.3, truncated=True)])  # the far part has left the view
    (track,) = tr.confirmed()
    assert track.footprint()[:, 0].min() == pytest.approx(3.5)  # the near edge, as seen
    assert track.position_ne[0] > 3.9  # a cut box says little about where the centre is


def test_a_border_cut_detection_joins_a_track_only_of_its_class_and_touching_its_outline():
    # A car at the image border, tracked from its cut boxes; then detections cut by the border too
    # (car_parked, flown: false alarms 0.5-1.2 m off the car became its outline, in the pad's margin).
    tr = GroundTracker(confirm_hits=1)
    for k in range(6):
        tr.step(k / 15, [GroundFootprint(square((3.0, 0.0), 1.0), "car", 0.9, truncated=True)])

    def car_outline_edge():
        (track,) = [t for t in tr.confirmed() if t.label == "car"]
        return track.footprint()[:, 0].min(), track.outline_t

    tr.step(6 / 15, [GroundFootprint(square((2.0 - 0.05, 0.0), 0.05), "person", 0.5, truncated=True)])  # touching, not a car
    tr.step(7 / 15, [GroundFootprint(square((2.0 - 1.2 - 0.05, 0.0), 0.05), "car", 0.5, truncated=True)])  # a car's, 1.2 m off
    assert car_outline_edge() == (pytest.approx(2.0), pytest.approx(5 / 15))
    tr.step(8 / 15, [GroundFootprint(square((2.3, 0.0), 0.3), "car", 0.9, truncated=True)])  # a part of the car
    assert car_outline_edge() == (pytest.approx(2.0), pytest.approx(8 / 15))
