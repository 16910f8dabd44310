"""`companion replay` on an image folder rendered with a known pad and a box dropped on it."""

import csv
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from companion.camera import CameraModel
from companion.pads import ArucoPadGeometry
from sitl.render import SceneRenderer, camera_pose
from sitl.scenario import ObstacleWaypoint, SimObstacle

from .conftest import DEMO_MISSION, REPO


@pytest.mark.sim  # renders and replays a descent
def test_replay_of_an_image_folder_finds_the_pad_and_raises_the_occlusion_alert(tmp_path, demo_mission):
    cam = CameraModel.from_config(demo_mission.camera)
    pad = ArucoPadGeometry.from_config(demo_mission.mission.pad.aruco)
    box = SimObstacle(kind="box", path=(ObstacleWaypoint(north_m=0.1, east_m=-0.2),))
    renderer = SceneRenderer(cam, pad, (0.0, 0.0), math.radians(30), seed=4, obstacles=(box,))
    frames = tmp_path / "frames"
    frames.mkdir()
    rng = np.random.default_rng(0)
    for i in range(30):
        h = 6.0 - 0.05 * i
        pose = camera_pose([0.2, -0.1, -h], 0.02, -0.01, math.radians(30), demo_mission.vehicle.camera_mount.offset_frd_m, 0.0)
        state = np.array([[1.0 if i >= 10 else 0.0, 0.1, -0.2, 0.3]])  # the box lands at frame 10
        img = np.clip(renderer.render(pose, None, state) + rng.normal(0, 2, (cam.height, cam.width, 3)), 0, 255)
        cv2.imwrite(str(frames / f"{i:04d}.png"), img.astype(np.uint8))
    proc = subprocess.run([sys.executable, "-m", "companion", "replay", str(frames), "--mission", str(DEMO_MISSION),
                           "--no-obstacles", "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = list(csv.DictReader(open(tmp_path / "out" / "frames.csv")))
    assert len(rows) == 30 and all(r["pad_found"] == "True" for r in rows)
    assert abs(float(rows[0]["z_m"]) - 6.0) < 0.3  # the camera is 6 m above the pad (less its mount offset)
    assert abs(float(rows[0]["heading_deg"])) < 3.0  # the vehicle faces the pad's heading
    assert not any(r["alert"] for r in rows[:10])
    # 1/30 s per frame without a times file: the alert follows 0.3 s after the box landed.
    alerted = [int(r["frame"]) for r in rows if r["alert"].startswith("HOLD: pad occluded")]
    assert alerted and 18 <= alerted[0] <= 21 and alerted[-1] == 29
    assert (tmp_path / "out" / "annotated.mp4").stat().st_size > 10_000


def test_replay_refuses_frames_of_another_size_by_name(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "0000.png"), np.zeros((480, 640, 3), np.uint8))
    proc = subprocess.run([sys.executable, "-m", "companion", "replay", str(frames), "--mission", str(DEMO_MISSION),
                           "--no-obstacles"], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 2 and "640x480" in proc.stderr and "1280x720" in proc.stderr


def test_replay_runs_the_shipped_model_and_alerts_on_a_person_over_the_pad(tmp_path, demo_mission):
    from companion.daemon import make_obstacle_detector
    from companion.replay import replay

    cam = CameraModel.from_config(demo_mission.camera)
    pad = ArucoPadGeometry.from_config(demo_mission.mission.pad.aruco)
    # The photograph lying flat on the ground (the simulator's look before its people stood up): a
    # COCO model sees people from the side, not a standing person's head and shoulders from 4 m up.
    person = SimObstacle(kind="person", posture="flat", size_m=(1.5, 1.5), path=(ObstacleWaypoint(north_m=0.5, east_m=0.9),))
    renderer = SceneRenderer(cam, pad, (0.0, 0.0), math.radians(30), seed=5, obstacles=(person,))
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(8):
        pose = camera_pose([0.0, 0.0, -4.0 + 0.02 * i], 0.0, 0.0, math.radians(30),
                           demo_mission.vehicle.camera_mount.offset_frd_m, 0.0)
        cv2.imwrite(str(frames / f"{i:04d}.png"), renderer.render(pose, None, np.array([[1.0, 0.5, 0.9, 0.5]])))
    summary = replay(frames, demo_mission, tmp_path / "out", make_obstacle_detector(demo_mission))
    rows = list(csv.DictReader(open(tmp_path / "out" / "frames.csv")))
    print(summary, [r["obstacles"] for r in rows])
    assert sum("person" in r["obstacles"] for r in rows) >= 6
    assert rows[-1]["alert"] == "HOLD: person over the pad"
    assert not rows[0]["alert"]  # one detection is not yet an obstacle
