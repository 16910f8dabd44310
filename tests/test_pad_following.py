"""Pad following (companion/perception/pad_following.py): below the height where the detector
loses the pad, its pose is carried on by the print's image motion, on rendered frames of a
descent with the camera 10 cm ahead of the vehicle's centre, tilting and drifting."""

import math

import numpy as np
import pytest

from companion.camera import CameraModel
from companion.config import load_mission
from companion.daemon import make_pad_detector
from companion.estimation.target import measurement_from_observation
from companion.estimation.vehicle_state import Pose
from companion.geometry import camera_rotation_in_body, rot_ned_from_body
from companion.pads import pad_geometry_of
from companion.perception.pad_following import PadFollower
from sitl.render import SceneRenderer, camera_pose
from sitl.scenario import Ground, Sun

from .conftest import DEMO_MISSION, REPO

pytestmark = pytest.mark.sim  # renders a few dozen frames

FPS = 30.0


def descend(mission=DEMO_MISSION, below_m=1.0, max_s=2.0, spoil=lambda i, img: img, start_m=1.3, speed_m_s=0.8):
    """A descent from start_m to the ground at speed_m_s, drifting 6 cm/s and rocking 1 deg, over
    the pad (the vehicle's shadow on it): [(true height, "detected" / "followed" / None, error of
    the pad's north/east (m), error of the height (m))] per frame."""
    loaded = load_mission(mission)
    cam = CameraModel.from_config(loaded.camera)
    mount = loaded.vehicle.camera_mount
    heading = math.radians(loaded.mission.pad.heading_deg)
    renderer = SceneRenderer(cam, pad_geometry_of(loaded.mission.pad), (0.0, 0.0), heading, seed=3,
                             ground=Ground(texture="grass"), sun=Sun(vehicle_shadow=True))
    detector = make_pad_detector(loaded)
    follower = PadFollower(cam, below_m, max_s)
    r_bc = camera_rotation_in_body(mount.yaw_deg)
    rng = np.random.default_rng(1)
    out = []
    for i, t in enumerate(np.arange(0.0, 3.0, 1 / FPS)):
        h = start_m - speed_m_s * t
        if h < 0.03:
            break
        pos = np.array([0.03 + 0.05 * t, -0.02 - 0.03 * t, -h])
        roll, pitch = 0.02 * math.sin(3 * t), 0.02 * math.cos(2 * t)
        img = renderer.render(camera_pose(pos, roll, pitch, heading, mount.offset_frd_m, mount.yaw_deg), None, None, t=t,
                              vehicle=(pos, heading))
        img = np.clip(img.astype(np.int16) + rng.normal(0, 2, img.shape).astype(np.int16), 0, 255).astype(np.uint8)
        img = spoil(i, img)
        down = (rot_ned_from_body(roll, pitch, heading) @ r_bc).T @ np.array([0.0, 0.0, 1.0])
        obs, kind = detector.detect(img, t, down, None), "detected"
        if obs is not None:
            follower.detected(img, obs, down)
        else:
            obs, kind = follower.follow(img, t, down), "followed"
        if obs is None:
            out.append((h, None, None, None))
            continue
        m = measurement_from_observation(obs, Pose(t, pos, roll, pitch, heading), mount)
        out.append((h, kind, float(np.linalg.norm(m.pad_ned[:2])), m.height_above_pad_m - h))
    return out


def _followed(frames):
    return [f for f in frames if f[1] == "followed"]


def test_the_aruco_pad_is_followed_from_where_its_markers_leave_the_view_to_a_fifth_of_a_metre():
    frames = descend()
    last_detected = min(h for h, kind, _e, _dh in frames if kind == "detected")
    followed = _followed(frames)
    assert last_detected > 0.45, last_detected  # the detector's floor, where following takes over
    assert followed and min(f[0] for f in followed) < 0.25, [(round(h, 2), k) for h, k, _e, _dh in frames]
    assert max(f[2] for f in followed) < 0.01, [round(f[2], 4) for f in followed]
    assert max(abs(f[3]) for f in followed) < 0.02, [round(f[3], 4) for f in followed]


def test_the_pattern_pad_is_followed_to_a_tenth_of_a_metre():
    followed = _followed(descend(REPO / "missions" / "pattern.yaml"))
    assert followed and min(f[0] for f in followed) < 0.12, followed
    assert max(f[2] for f in followed) < 0.01, [round(f[2], 4) for f in followed]


def test_a_frame_of_something_else_ends_the_chain_until_the_next_detection():
    # A frame of other ground (the camera swapped, a glitch) at the 33rd frame (0.42 m up): no pose from it or
    # after it (the detector no longer sees the pad then), rather than a pose carried through it.
    other = np.random.default_rng(7).integers(0, 255, (720, 1280, 3), dtype=np.uint8)
    frames = descend(spoil=lambda i, img: other if i == 33 else img)
    assert frames[33][1] is None
    assert _followed(frames[:33])  # followed before it
    assert not [f for f in frames[33:] if f[1] == "followed"], [(round(h, 2), k) for h, k, _e, _dh in frames[33:]]


def test_nothing_is_followed_from_high_up_or_long_after_the_detection():
    # From a detection with the camera over below_m, nothing is followed...
    assert not _followed(descend(below_m=0.3))
    # ...nor for longer than max_s after the last one (0.1 s: three frames at 30 fps).
    followed = _followed(descend(max_s=0.1))
    assert 1 <= len(followed) <= 3, len(followed)
