"""A corpus of malformed inputs, one case per kind, each through the command line: every one exits 2
with one line on stderr that names the file (or option) and the field, no traceback, within 5 s,
and `companion run` sends nothing to the vehicle (a UDP socket listens where it would connect)."""

import os
import socket
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from companion.cli import main

from .conftest import REPO

CASE_LIMIT_S = 5.0  # the figure: bad input is answered at once, never after a flight
NOT_UTF8_LABELS = b"person\xffcar\n"
PATTERN_MODEL = REPO / "models" / "pad" / "pattern-ayolox.onnx"


def mission_text(extra: str = "", name: str = "corpus", pad: str = "") -> str:
    return (f"name: {name}\nvehicle: {REPO / 'config' / 'vehicle_quad.yaml'}\ncamera: {REPO / 'config' / 'camera_sim.yaml'}\n"
            f"pad:\n  latitude_deg: 47.39\n  longitude_deg: 8.54\n{pad}{extra}")


def camera_text(matrix="[[900, 0, 640], [0, 900, 360], [0, 0, 1]]", distortion="[0, 0, 0, 0, 0]") -> str:
    return f"image_size: [1280, 720]\ncamera_matrix: {matrix}\ndistortion: {distortion}\n"


def with_camera(tmp: Path, camera: str) -> Path:
    (tmp / "cam.yaml").write_text(camera)
    return write(tmp, "m.yaml", mission_text().replace(str(REPO / "config" / "camera_sim.yaml"), str(tmp / "cam.yaml")))


def with_vehicle(tmp: Path, vehicle: str) -> Path:
    (tmp / "veh.yaml").write_text(vehicle)
    return write(tmp, "m.yaml", mission_text().replace(str(REPO / "config" / "vehicle_quad.yaml"), str(tmp / "veh.yaml")))


def write(tmp: Path, name: str, text: str | bytes) -> Path:
    p = tmp / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


def fifo(tmp: Path) -> Path:
    p = tmp / "mission.yaml"
    os.mkfifo(p)
    return p


def scenario(tmp: Path, text: str) -> Path:
    return write(tmp, "sc.yaml", f"name: corpus-scenario\n{text}")


def campaign_spec(tmp: Path, condition: str, faults: str = "[]") -> Path:
    return write(tmp, "c.yaml", f"name: c\nlandings: 2\nmissions: [{{mission: {REPO / 'missions' / 'demo.yaml'}}}]\n"
                                f"conditions: {{{condition}}}\nfaults: {faults}\n")


def bad_log(tmp: Path) -> Path:
    folder = tmp / "record"
    folder.mkdir()
    (folder / "log.jsonl").write_text('{"kind": "event", "t": 1.0, "event": "transition"}\n{"kind": "control", "t": 2.0}\n')
    return folder


def bad_test_set(tmp: Path) -> Path:
    folder = tmp / "testset"
    folder.mkdir()
    (folder / "annotations.json").write_text('{"images": [{"id": 1, "file_name": "a.png"}], "categories": [], '
                                             '"annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [0, 0], '
                                             '"area": 1, "iscrowd": 0}]}')
    return folder


def observer(tmp: Path, extra: str = "", source: str = "0") -> Path:
    base = (REPO / "config" / "observer_sim.yaml").read_text().replace("camera: camera_ground.yaml",
                                                                     f"camera: {REPO / 'config' / 'camera_ground.yaml'}")
    base = base.replace("model: ../models/drone/drone-ghost.onnx", f"model: {REPO / 'models' / 'drone' / 'drone-ghost.onnx'}")
    return write(tmp, "obs.yaml", base.replace('source: "0"', f'source: "{source}"') + extra)


def video(tmp: Path) -> Path:
    """A few frames of video: a camera that opens and reads."""
    import cv2
    import numpy as np

    p = tmp / "camera.avi"
    out = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for _ in range(3):
        out.write(np.full((48, 64, 3), 128, np.uint8))
    out.release()
    return p


VIDEO = "--camera"  # a run case's camera; the default device 0 does not exist on a test machine either

# id -> (arguments given the case's folder, strings the one line must hold: the file or option, the field)
CASES = {
    # --- the mission file itself
    "empty mission": (lambda t: ["sim", "--mission", write(t, "m.yaml", "")], ["m.yaml", "mapping"]),
    "non-YAML mission": (lambda t: ["sim", "--mission", write(t, "m.yaml", "name: [x\n")], ["m.yaml", "not valid YAML"]),
    "misspelt field": (lambda t: ["sim", "--mission", write(t, "m.yaml", mission_text("approch: {}\n"))], ["m.yaml", "approch"]),
    "missing file": (lambda t: ["sim", "--mission", t / "none.yaml"], ["none.yaml", "not found"]),
    "duplicate pad block": (lambda t: ["sim", "--mission", write(t, "m.yaml", mission_text("pad:\n  latitude_deg: 47.4\n  longitude_deg: 8.55\n"))],
                            ["m.yaml", "'pad'", "twice"]),
    "YAML alias": (lambda t: ["sim", "--mission", write(t, "m.yaml", mission_text("approach: &a {altitude_m: 10}\nretry: *a\n"))],
                   ["m.yaml", "aliases"]),
    "YAML alias bomb": (lambda t: ["sim", "--mission", write(t, "m.yaml", "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [{', '.join(['*' + p] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi")))], ["m.yaml", "aliases"]),
    "5000 nested lists": (lambda t: ["sim", "--mission", write(t, "m.yaml", "name: " + "[" * 5000 + "]" * 5000 + "\n")],
                          ["m.yaml", "nested deeper"]),
    "non-UTF-8 bytes": (lambda t: ["sim", "--mission", write(t, "m.yaml", mission_text().encode() + b"# caf\xe9\n")],
                        ["m.yaml", "not UTF-8"]),
    "UTF-16 mission": (lambda t: ["sim", "--mission", write(t, "m.yaml", mission_text().encode("utf-16"))], ["m.yaml", "not UTF-8"]),
    "FIFO as mission": (lambda t: ["sim", "--mission", fifo(t)], ["mission.yaml", "not a regular file"]),
    "/dev/zero as mission": (lambda t: ["sim", "--mission", "/dev/zero"], ["/dev/zero", "not a regular file"]),
    "oversized mission": (lambda t: ["sim", "--mission", write(t, "m.yaml", mission_text() + "#" * (2 << 20) + "\n")],
                          ["m.yaml", "bytes"]),
    ".inf descent speed": (lambda t: ["sim", "--mission", write(t, "m.yaml", mission_text("touchdown: {speed_m_s: .inf}\n"))],
                           ["m.yaml", "touchdown.speed_m_s", "finite"]),
    "commit height above the approach": (lambda t: ["sim", "--mission", write(t, "m.yaml", mission_text("touchdown: {commit_height_m: 50}\n"))],
                                         ["m.yaml", "touchdown.commit_height_m", "50"]),
    "min descent speed above max": (lambda t: ["sim", "--mission", write(t, "m.yaml", mission_text("descent: {min_speed_m_s: 2.0, max_speed_m_s: 1.0}\n"))],
                                    ["m.yaml", "descent.min_speed_m_s", "2.0"]),
    "marker id outside the dictionary": (lambda t: ["sim", "--mission", write(t, "m.yaml", mission_text(
        pad="  aruco:\n    markers: [{id: 77, x_m: 0, y_m: 0, size_m: 0.3}]\n"))], ["m.yaml", "pad.aruco.markers.0.id", "77"]),
    "name that climbs out of --record-dir": (lambda t: ["sim", "--mission", write(t, "m.yaml", mission_text(name="../../.."))],
                                             ["m.yaml", "'name'", "../../.."]),
    "name too long for the file system": (lambda t: ["sim", "--mission", write(t, "m.yaml", mission_text(name="n" * 300))],
                                          ["m.yaml", "'name'"]),
    # --- the files it names
    "NaN in the camera matrix": (lambda t: ["sim", "--mission", with_camera(t, camera_text("[[.nan, 0, 640], [0, 900, 360], [0, 0, 1]]"))],
                                 ["cam.yaml", "camera_matrix.0.0", "finite"]),
    "inf in the distortion": (lambda t: ["sim", "--mission", with_camera(t, camera_text(distortion="[0, .inf, 0, 0, 0]"))],
                              ["cam.yaml", "distortion.1", "finite"]),
    "principal point outside the image": (lambda t: ["sim", "--mission", with_camera(t, camera_text("[[900, 0, 2000], [0, 900, 360], [0, 0, 1]]"))],
                                          ["cam.yaml", "camera_matrix", "inside"]),
    "NaN in the camera mount": (lambda t: ["sim", "--mission", with_vehicle(t, "camera_mount: {offset_frd_m: [0, .nan, 0]}\n")],
                                ["veh.yaml", "camera_mount.offset_frd_m.1", "finite"]),
    "camera file that is a FIFO": (lambda t: ["sim", "--mission", write(t, "m.yaml", mission_text().replace(
        str(REPO / "config" / "camera_sim.yaml"), str(fifo(t))))], ["m.yaml", "'camera'", "not a regular file"]),
    # --- --set
    "--set value that is not YAML": (lambda t: ["sim", "--set", "descent.pid.kp=[1,"], ["--set", "descent.pid.kp"]),
    "--set NaN": (lambda t: ["sim", "--set", "descent.pid.kp=.nan"], ["--set", "descent.pid.kp", "finite"]),
    # --- scenarios
    "scenario with NaN": (lambda t: ["sim", "--scenario", scenario(t, "wind: {speed_m_s: .nan}\n")], ["sc.yaml", "wind.speed_m_s"]),
    "scenario with inf": (lambda t: ["sim", "--scenario", scenario(t, "time_limit_s: .inf\n")], ["sc.yaml", "time_limit_s"]),
    "scenario with a negative seed": (lambda t: ["sim", "--scenario", scenario(t, "seed: -1\n")], ["sc.yaml", "seed"]),
    "scenario pilot.while_mode misspelt": (lambda t: ["sim", "--scenario", scenario(t, "pilot: [{while_mode: OFFBORD}]\n")],
                                           ["sc.yaml", "pilot.0.while_mode", "OFFBORD"]),
    "scenario's true camera file missing": (lambda t: ["sim", "--scenario", scenario(t, "camera: {config: nowhere.yaml}\n")],
                                            ["nowhere.yaml", "not found"]),
    "scenario's bad override": (lambda t: ["sim", "--scenario", scenario(t, "mission_overrides: [approach.altitude_m=-3]\n")],
                                ["sc.yaml", "approach.altitude_m", "-3"]),
    # --- companion run: models, URLs, the camera (nothing may reach the vehicle)
    "run: missing video file": (lambda t: ["run", "--mission", REPO / "missions" / "demo.yaml", VIDEO, t / "none.mp4"],
                                ["--camera", "none.mp4"]),
    "run: bad device index": (lambda t: ["run", "--mission", REPO / "missions" / "demo.yaml", VIDEO, "97"], ["--camera", "97"]),
    "run: missing pattern model": (lambda t: ["run", "--mission", write(t, "m.yaml", mission_text(
        pad=f"  type: pattern\n  pattern: {{model: {t / 'none.onnx'}}}\n")), VIDEO, "97"], ["m.yaml", "pad.pattern.model", "none.onnx", "not found"]),
    "run: pad model as the obstacle model": (lambda t: ["run", "--mission", write(t, "m.yaml", mission_text(
        f"safety: {{obstacles: {{model: {PATTERN_MODEL}, format: yolox}}}}\n")), VIDEO, "97"], ["m.yaml", "safety.obstacles.model", "pattern-ayolox.onnx", "another role"]),
    "run: non-UTF-8 label file": (lambda t: ["run", "--mission", write(t, "m.yaml", mission_text(
        f"safety: {{obstacles: {{labels: {write(t, 'labels.txt', NOT_UTF8_LABELS)}}}}}\n")), VIDEO, "97"], ["m.yaml", "safety.obstacles.labels", "labels.txt", "UTF-8"]),
    "run: traffic without a URL": (lambda t: ["run", "--mission", write(t, "m.yaml", mission_text("safety: {traffic: {enabled: true}}\n")),
                                              "--connect", "udpin://127.0.0.1:{port}", VIDEO, "97"], ["m.yaml", "safety.traffic.url"]),
    "run: command trigger without a URL": (lambda t: ["run", "--mission", write(t, "m.yaml", mission_text("trigger: {when: command}\n")),
                                                      "--connect", "udpin://127.0.0.1:{port}", VIDEO, "97"], ["m.yaml", "trigger.command_url"]),
    "run: malformed traffic URL": (lambda t: ["run", "--mission", write(t, "m.yaml", mission_text(
        "safety: {traffic: {enabled: true, url: 'udpin:0.0.0.0:99999'}}\n")), VIDEO, "97"], ["m.yaml", "safety.traffic.url", "99999"]),
    "run: malformed --connect": (lambda t: ["run", "--mission", REPO / "missions" / "demo.yaml", "--connect", "udp:/x"], ["--connect", "udp:/x"]),
    "run: not a video": (lambda t: ["run", "--mission", REPO / "missions" / "demo.yaml", VIDEO, write(t, "v.mp4", "not a video")],
                         ["--camera", "v.mp4"]),
    "run: --record-dir that cannot be created": (lambda t: ["run", "--mission", REPO / "missions" / "demo.yaml", VIDEO, video(t),
                                                            "--record-dir", write(t, "f", "") / "runs"], ["f/runs"]),
    "sim: --record-dir that cannot be created": (lambda t: ["sim", "--record-dir", write(t, "f", "") / "runs"], ["f/runs"]),
    # --- the other verbs' arguments
    "observe: negative --duration": (lambda t: ["observe", "--duration", "-1"], ["--duration", "-1"]),
    "observe: bad output URL": (lambda t: ["observe", "--config", write(t, "obs.yaml", observer(t).read_text().replace(
        'urls: ["udpout:127.0.0.1:14550"]', "urls: ['udpout:nowhere']"))],
                                ["obs.yaml", "output.urls.0"]),
    "observe: camera that does not open": (lambda t: ["observe", "--config", observer(t, source="97")], ["obs.yaml", "'source'", "97"]),
    "bench --frames 0": (lambda t: ["bench", "--frames", "0"], ["--frames", "0"]),
    "bench negative --threads": (lambda t: ["bench", "--threads", "-2"], ["--threads", "-2"]),
    "safety-study negative --runs": (lambda t: ["safety-study", "--runs", "-1"], ["--runs", "-1"]),
    "campaign: a condition that names no field": (lambda t: ["campaign", "--spec", campaign_spec(t, "wind.sped_m_s: {value: 3}")],
                                                  ["c.yaml", "conditions.wind.sped_m_s", "no field"]),
    "campaign: a draw outside its field's range": (lambda t: ["campaign", "--spec", campaign_spec(t, "wind.speed_m_s: {uniform: [-3, -1]}")],
                                                   ["c.yaml", "wind.speed_m_s"]),
    "campaign: two distributions at once": (lambda t: ["campaign", "--spec", campaign_spec(t, "wind.speed_m_s: {value: 3, uniform: [1, 2]}")],
                                            ["c.yaml", "conditions.wind.speed_m_s", "exactly one"]),
    "campaign: a fault's unknown parameter": (lambda t: ["campaign", "--spec", campaign_spec(t, "", faults="[{kind: link_drop, probability: 1, params: {length_s: {value: 2}}}]")],
                                              ["c.yaml", "faults.0", "length_s"]),
    "campaign: a mission that is not there": (lambda t: ["campaign", "--spec", write(t, "c.yaml", "name: c\nlandings: 2\nmissions: [{mission: none.yaml}]\n")],
                                              ["c.yaml", "missions.0.mission", "none.yaml"]),
    "campaign --workers 0": (lambda t: ["campaign", "--spec", campaign_spec(t, ""), "--workers", "0"], ["--workers", "0"]),
    "eval --threads 0": (lambda t: ["eval", "--threads", "0"], ["--threads", "0"]),
    "eval broken annotations": (lambda t: ["eval", "--test-dir", bad_test_set(t), "--model", PATTERN_MODEL],
                                ["annotations.json", "annotations.0.bbox"]),
    "report on log lines with missing keys": (lambda t: ["report", bad_log(t)], ["log.jsonl", "line 2.pos"]),
    "make-board bad --squares": (lambda t: ["make-board", "--squares", "7by5", "--out", t / "b"], ["--squares", "7by5"]),
    "make-board huge --squares": (lambda t: ["make-board", "--squares", "3000x3000", "--out", t / "b"], ["--squares", "3000x3000"]),
    "make-board unknown --dictionary": (lambda t: ["make-board", "--dictionary", "DICT_9X9", "--out", t / "b"], ["--dictionary", "DICT_9X9"]),
    "make-board negative --square-mm": (lambda t: ["make-board", "--square-mm", "-5", "--out", t / "b"], ["--square-mm", "-5"]),
    "make-pad 100 m pad": (lambda t: ["make-pad", "--mission", write(t, "m.yaml", mission_text(pad="  aruco: {size_m: 100}\n")),
                                      "--out", t / "p"], ["--dpi", "100 m"]),
    "bench --json-out that cannot be written": (lambda t: ["bench", "--json-out", write(t, "f", "") / "b.json"], ["--json-out", "f/b.json"]),
    "calibrate --camera that does not open": (lambda t: ["calibrate", "--camera", "97", "--out", t / "cam.yaml"], ["--camera", "97"]),
    "reference --out that cannot be created": (lambda t: ["reference", "--out", write(t, "f", "") / "ref.md"], ["f"]),
}


@pytest.fixture
def vehicle_port():
    """A UDP socket where the vehicle would be: whatever reaches it was sent to the vehicle."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    yield sock
    sock.close()


def received(sock) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65535))
        except BlockingIOError:
            return out


@pytest.mark.parametrize("case", list(CASES))
def test_a_malformed_input_is_refused_in_one_line(tmp_path, vehicle_port, case):
    make_args, wanted = CASES[case]
    port = vehicle_port.getsockname()[1]
    args = [str(a).replace("{port}", str(port)) for a in make_args(tmp_path)]
    if args[0] == "run" and "--connect" not in args:
        args += ["--connect", f"udpout://127.0.0.1:{port}"]
    if args[0] == "sim" and "--mission" not in args:
        args += ["--mission", str(REPO / "missions" / "demo.yaml")]
    t0 = time.monotonic()
    result = CliRunner().invoke(main, args)
    took = time.monotonic() - t0
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2, (args, result.stdout, result.stderr, result.exception)
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output and "Traceback" not in result.stderr
    for text in wanted:
        assert text in lines[0], (text, lines[0])
    assert took < CASE_LIMIT_S, f"{case}: {took:.1f} s"
    if args[0] == "run":
        time.sleep(0.2)  # anything sent would have arrived by now
        assert received(vehicle_port) == []
