import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.config import load_mission
from companion.errors import ConfigError

from .conftest import DEMO_MISSION, REPO


def write(tmp_path: Path, text: str, name="m.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


BASE = f"""
name: t
vehicle: {REPO / 'config' / 'vehicle_quad.yaml'}
camera: {REPO / 'config' / 'camera_sim.yaml'}
pad:
  latitude_deg: 47.39
  longitude_deg: 8.54
"""


def test_demo_mission_loads_with_its_vehicle_and_camera():
    m = load_mission(DEMO_MISSION)
    assert m.mission.pad.aruco.size_m == 1.2
    assert m.camera.image_size == (1280, 720)
    assert m.vehicle.camera_mount.offset_frd_m == (0.10, 0.0, -0.05)


@pytest.mark.parametrize(
    "edit, field, value_text",
    [
        (("approach:\n  altitude_m: -5\n"), "approach.altitude_m", "-5"),
        (("approach:\n  altitud_m: 10\n"), "approach.altitud_m", "10"),
        (("fallback: crash\n"), "fallback", "'crash'"),
        (("pad:\n  latitude_deg: 95\n  longitude_deg: 8.5\n"), "pad.latitude_deg", "95"),
        (("descent:\n  pid: {kp: fast}\n"), "descent.pid.kp", "'fast'"),
    ],
)
def test_bad_values_name_file_field_and_value(tmp_path, edit, field, value_text):
    text = BASE + edit if not edit.startswith("pad:") else BASE.split("pad:")[0] + edit
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_mission(p)
    msg = str(exc.value)
    assert str(p) in msg and f"field '{field}'" in msg and value_text in msg
    assert "\n" not in msg


def test_missing_field_and_missing_file_and_bad_yaml(tmp_path):
    p = write(tmp_path, "name: t\n")
    with pytest.raises(ConfigError, match=r"field 'pad': required field is missing"):
        load_mission(p)
    with pytest.raises(ConfigError, match="file not found"):
        load_mission(tmp_path / "nope.yaml")
    p = write(tmp_path, "name: [unclosed\n")
    with pytest.raises(ConfigError, match=r"not valid YAML: line 2"):
        load_mission(p)
    p = write(tmp_path, BASE.replace(str(REPO / "config" / "camera_sim.yaml"), "no_such_camera.yaml"))
    with pytest.raises(ConfigError, match=r"field 'camera': value 'no_such_camera.yaml': no such file"):
        load_mission(p)


def test_bad_camera_file_names_the_camera_file(tmp_path):
    cam = write(tmp_path, "image_size: [640, 480]\ncamera_matrix: [[0, 0, 320], [0, 500, 240], [0, 0, 1]]\n", "cam.yaml")
    p = write(tmp_path, BASE.replace(str(REPO / "config" / "camera_sim.yaml"), str(cam)))
    with pytest.raises(ConfigError) as exc:
        load_mission(p)
    assert str(cam) in str(exc.value) and "field 'camera_matrix'" in str(exc.value)


def test_overlapping_marker_layout_is_rejected(tmp_path):
    p = write(tmp_path, BASE + "  aruco:\n    size_m: 1.0\n    markers:\n      - {id: 1, x_m: 0.45, y_m: 0, size_m: 0.3}\n")
    with pytest.raises(ConfigError, match="does not fit"):
        load_mission(p)


def _companion(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "companion", *args], capture_output=True, text=True, timeout=timeout, cwd=REPO)


@pytest.mark.sim  # the CLI in a subprocess, then a second's listening on the vehicle's socket
def test_run_with_malformed_mission_exits_2_and_sends_nothing(tmp_path):
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(0.5)
    port = listener.getsockname()[1]
    bad = write(tmp_path, BASE + "approach:\n  speed_m_s: -2\n")
    proc = _companion("run", "--mission", str(bad), "--connect", f"udpout://127.0.0.1:{port}")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert str(bad) in lines[0] and "approach.speed_m_s" in lines[0] and "-2" in lines[0]
    received = []
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        try:
            received.append(listener.recv(4096))
        except TimeoutError:
            pass
    assert received == []


def test_sim_with_incomplete_mission_exits_2(tmp_path):
    bad = write(tmp_path, "name: x\npad: {longitude_deg: 8.5}\n")
    proc = _companion("sim", "--mission", str(bad))
    assert proc.returncode == 2
    assert "pad.latitude_deg" in proc.stderr and str(bad) in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_safety_heights_must_be_ordered(tmp_path):
    p = write(tmp_path, BASE + "safety: {safe_height_m: 2.0, last_look_height_m: 3.0}\n")
    with pytest.raises(ConfigError) as exc:
        load_mission(p)
    assert "safety" in str(exc.value) and "last_look_height_m" in str(exc.value)


def test_obstacle_classes_must_be_classes_of_the_model(tmp_path):
    from companion.daemon import make_obstacle_detector

    p = write(tmp_path, BASE + "safety: {obstacles: {classes: [person, unicorn]}}\n")
    with pytest.raises(ConfigError) as exc:
        make_obstacle_detector(load_mission(p))
    assert "safety.obstacles.classes" in str(exc.value) and "unicorn" in str(exc.value)


def test_the_ground_truth_detector_is_refused_outside_the_simulator(tmp_path):
    p = write(tmp_path, BASE + "safety: {obstacles: {source: ground_truth}}\n")
    proc = subprocess.run([sys.executable, "-m", "companion", "run", "--mission", str(p), "--connect", "udpout://127.0.0.1:9"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "safety.obstacles.source" in proc.stderr and "ground_truth" in proc.stderr


def test_a_missing_obstacle_model_is_named_before_connecting(tmp_path):
    p = write(tmp_path, BASE + "safety: {obstacles: {model: nowhere.onnx}}\n")
    proc = subprocess.run([sys.executable, "-m", "companion", "run", "--mission", str(p), "--connect", "udpout://127.0.0.1:9"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "nowhere.onnx" in proc.stderr and "not found" in proc.stderr


def test_the_rtl_trigger_is_written_plainly_and_an_unquoted_on_key_is_explained(tmp_path):
    m = load_mission(write(tmp_path, BASE + "trigger:\n  when: rtl\n  within_m: 40\n"))
    assert m.mission.trigger.when == "rtl" and m.mission.trigger.within_m == 40
    with pytest.raises(ConfigError) as exc:
        load_mission(write(tmp_path, BASE + "trigger:\n  on: rtl\n", name="old.yaml"))
    assert "trigger.True" in str(exc.value) and "quote it" in str(exc.value)
