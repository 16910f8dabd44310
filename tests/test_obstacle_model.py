"""The shipped obstacle model (NanoDet-m, COCO) through onnxruntime, on real photographs that a
registry package ships (scikit-image's sample images)."""

from pathlib import Path

import cv2
import numpy as np
import pytest
import skimage

from companion.errors import ModelFileError
from companion.perception.onnx_models import (
    DEFAULT_OBSTACLE_LABELS,
    DEFAULT_OBSTACLE_MODEL,
    OnnxDetector,
    letterbox,
    load_labels,
)

PHOTOS = Path(skimage.__file__).parent / "data"


@pytest.fixture(scope="module")
def detector():
    return OnnxDetector(DEFAULT_OBSTACLE_MODEL, load_labels(DEFAULT_OBSTACLE_LABELS))


def photo(name):
    img = cv2.imread(str(PHOTOS / name), cv2.IMREAD_COLOR)
    assert img is not None, name
    return img


@pytest.fixture(scope="module")
def detector_416():
    return OnnxDetector(DEFAULT_OBSTACLE_MODEL, load_labels(DEFAULT_OBSTACLE_LABELS), input_size=416)


@pytest.mark.parametrize("size", [320, 416])
@pytest.mark.parametrize("name, label", [("astronaut.png", "person"), ("camera.png", "person"), ("chelsea.png", "cat")])
def test_finds_the_subject_of_real_photographs(detector, detector_416, size, name, label):
    det = detector if size == 320 else detector_416
    assert det.input_size == size
    dets = det.detect(photo(name))
    assert dets and dets[0].label == label, [(d.label, round(d.score, 2)) for d in dets]
    x1, y1, x2, y2 = dets[0].box
    h, w = photo(name).shape[:2]
    assert (x2 - x1) * (y2 - y1) > 0.3 * w * h  # the subject fills these photographs


def test_wanted_labels_filter_the_output():
    det = OnnxDetector(DEFAULT_OBSTACLE_MODEL, load_labels(DEFAULT_OBSTACLE_LABELS), wanted={"car"})
    assert all(d.label == "car" for d in det.detect(photo("camera.png")))


def test_letterbox_maps_boxes_back():
    img = np.zeros((300, 600, 3), np.uint8)
    canvas, lb = letterbox(img, 416)
    assert canvas.shape == (416, 416, 3) and lb.scale == pytest.approx(416 / 600)
    back = lb.to_image(np.array([[lb.pad_x, lb.pad_y, lb.pad_x + 416, lb.pad_y + 208.0]]))
    assert back[0] == pytest.approx([0, 0, 600, 300], abs=1)


def test_bad_model_files_are_clear_errors(tmp_path):
    labels = load_labels(DEFAULT_OBSTACLE_LABELS)
    with pytest.raises(ModelFileError, match="model file not found"):
        OnnxDetector(tmp_path / "none.onnx", labels)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ModelFileError, match="not a loadable ONNX model"):
        OnnxDetector(junk, labels)
    with pytest.raises(ModelFileError, match=r"expected \{.*found"):
        OnnxDetector(DEFAULT_OBSTACLE_MODEL, labels[:20])  # wrong class count for this model
    with pytest.raises(ModelFileError, match="multiple of 32"):
        OnnxDetector(DEFAULT_OBSTACLE_MODEL, labels, input_size=330)


@pytest.mark.sim  # renders and times many frames
def test_bench_command_prints_every_stage(tmp_path):
    import json
    import subprocess
    import sys

    from .conftest import REPO

    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "companion", "bench", "--frames", "4", "--repeats", "1",
                           "--json-out", str(out)], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    for stage in ("decode", "undistort", "ArUco", "obstacle detector", "target estimator", "centering"):
        assert stage in proc.stdout
    rows = json.loads(out.read_text())
    assert all(r["median_ms"] > 0 for r in rows)
