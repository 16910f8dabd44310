"""The ground observer's drone detector (issue #5, part 4): the look of a multirotor and of the
sky (companion/training/sky.py), the synthetic labels, the three network variants of the Ghost-YOLOv11n paper
Table 3, and the shipped ONNX models (float and INT8) on frames whose truth is known."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from companion.perception.onnx_models import OnnxDetector
from companion.training import drone_synthetic as ds, sky
from companion.training.evaluation import precision_recall
from companion.training.experiment import DRONE_INPUT, EXPERIMENTS

GHOST = EXPERIMENTS["drone-ghost"]


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


MAVIC = sky.MultirotorLook()  # the defaults: a DJI Mavic 3E's 0.56 m


def _frame_with_drone(range_m: float, u: float = 700.0, v: float = 420.0, seed: int = 5,
                      look: sky.MultirotorLook = MAVIC):
    """A 1280x960 upward frame of clear sky with one drone; its silhouette box."""
    rng = np.random.default_rng(seed)
    img = sky.sky_background(rng, ds.FRAME[1], ds.FRAME[0], sky.SkyConditions(
        cloud_probability=0.5, glare_probability=0.0, building_probability=0.0, tree_probability=0.0,
        overcast_probability=0.0, dusk_probability=0.0))
    parts = ds.place(look, ds.camera_matrix(), u, v, range_m, ds.attitude(0.4, math.radians(8), 1.0))
    sky.draw_parts(img, parts)
    return img, sky.silhouette_box(parts), parts


# --------------------------------------------------------------------------- the look


@pytest.mark.parametrize("arms", [4, 6])
def test_rotor_envelope_is_width(arms):
    look = sky.MultirotorLook(arms=arms, width_m=0.9)
    parts = sky.multirotor_parts(look)
    pts = np.concatenate([p for p, _, _ in parts])
    assert np.allclose(pts[:, 2], 0, atol=0.05)  # flat planform
    radius = np.linalg.norm(pts[:, :2], axis=1).max()
    assert radius * 2 == pytest.approx(0.9, abs=1e-9)
    # rotor discs first (translucent), body last (painter's order seen from below)
    assert parts[0][2] == pytest.approx(look.rotor_alpha)
    assert np.linalg.norm(parts[-1][0][:, :2], axis=1).max() < 0.3 * 0.9


def test_projected_width_and_label_match_silhouette():
    plain = np.full((960, 1280, 3), 200, np.uint8)
    look = sky.MultirotorLook()
    # straight overhead, level: the rotor envelope spans f * width / range pixels
    parts = ds.place(look, ds.camera_matrix(), 640, 480, 20.0, ds.attitude(0.0, 0.0, 0.0))
    x0, y0, x1, y1 = sky.silhouette_box(parts)
    pts = np.concatenate([p for p, _, _ in parts])
    span = 2 * np.linalg.norm(pts - [640, 480], axis=1).max()
    assert span == pytest.approx(ds.FOCAL_PX * look.width_m / 20.0, rel=0.01)
    sky.draw_parts(plain, parts)
    ys, xs = np.nonzero(np.abs(plain.astype(int) - 200).sum(axis=2) > 6)
    assert xs.min() == pytest.approx(x0, abs=1.5) and xs.max() + 1 == pytest.approx(x1, abs=1.5)
    assert ys.min() == pytest.approx(y0, abs=1.5) and ys.max() + 1 == pytest.approx(y1, abs=1.5)


def test_sky_background_and_scene_labels():
    rng = np.random.default_rng(1)
    for conditions in (sky.TRAIN, sky.HARD):
        img = sky.sky_background(rng, 960, 1280, conditions)
        assert img.shape == (960, 1280, 3) and img.dtype == np.uint8 and img.std() > 0
    boxes = 0
    for _ in range(30):
        img, labels = ds.render_scene(rng)
        assert img.shape == (ds.CROP, ds.CROP, 3)
        for lab in labels:
            x, y, w, h = lab.box
            assert 0 <= x and 0 <= y and x + w <= ds.CROP + 1e-6 and y + h <= ds.CROP + 1e-6
            assert lab.ignore or max(w, h) >= ds.LABEL_MIN_PX
            boxes += 1
    assert boxes > 10


def test_precision_recall_counts(tmp_path):
    coco = {"images": [{"id": 1, "file_name": "a.jpg", "width": 100, "height": 100}],
            "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [10, 10, 20, 20], "area": 400, "iscrowd": 0},
                            {"id": 2, "image_id": 1, "category_id": 1, "bbox": [60, 60, 10, 10], "area": 100, "iscrowd": 0},
                            {"id": 3, "image_id": 1, "category_id": 1, "bbox": [0, 80, 10, 10], "area": 100, "iscrowd": 1}],
            "categories": [{"id": 1, "name": "drone"}]}
    (tmp_path / "annotations.json").write_text(json.dumps(coco))
    dets = [{"image_id": 1, "category_id": 1, "bbox": [11, 11, 20, 20], "score": 0.9},   # TP
            {"image_id": 1, "category_id": 1, "bbox": [40, 10, 10, 10], "score": 0.8},   # FP
            {"image_id": 1, "category_id": 1, "bbox": [1, 81, 8, 8], "score": 0.7},      # on the crowd: neither
            {"image_id": 1, "category_id": 1, "bbox": [60, 60, 10, 10], "score": 0.1}]   # below the operating score
    p, r, f1 = precision_recall(tmp_path, dets)
    assert (p, r) == (0.5, 0.5) and f1 == pytest.approx(0.5)


# --------------------------------------------------------------------------- the variants


def test_the_shipped_variants_are_the_papers_three_networks():
    """From the shipped ONNX graphs (no torch needed): SiLU and ReLU differ only in the activation,
    GhostConv has fewer parameters and a cheap depthwise half in every convolution."""
    import onnx

    graphs, params = {}, {}
    for v in ("silu", "relu", "ghost"):
        path = EXPERIMENTS[f"drone-{v}"].output
        graphs[v] = onnx.load(str(path)).graph
        params[v] = json.loads(path.with_suffix(".json").read_text())["parameters"]
    ops = {v: [n.op_type for n in g.node] for v, g in graphs.items()}

    def depthwise(g):
        return sum(1 for n in g.node if n.op_type == "Conv" and any(a.name == "group" and a.i > 1 for a in n.attribute))

    assert params["silu"] == params["relu"] and params["ghost"] < 0.85 * params["silu"]
    assert "Relu" in ops["relu"] and "Relu" not in ops["silu"]
    assert ops["silu"].count("Sigmoid") > 30 and ops["relu"].count("Sigmoid") < 10  # SiLU = x * sigmoid(x)
    assert depthwise(graphs["ghost"]) > depthwise(graphs["silu"]) + 30


# --------------------------------------------------------------------------- the shipped models


def _detector(path):
    assert path.is_file(), f"{path}: shipped drone model missing (companion train --exp drone-ghost; companion quantize)"
    return OnnxDetector(path, ["drone"], "yolox", threads=2, score_threshold=0.3, iou_threshold=0.5, input_size=DRONE_INPUT)


@pytest.fixture(scope="module")
def frames():
    return {r: _frame_with_drone(r) for r in (20.0, 50.0)}


@pytest.mark.parametrize("model", [GHOST.output, GHOST.quantized], ids=["float", "int8"])
def test_shipped_model_finds_drone_at_20_and_50_m_and_nothing_in_empty_sky(model, frames):
    det = _detector(model)
    for range_m, (img, box, _) in frames.items():
        found = det.detect(img)
        assert found, f"no drone found at {range_m} m"
        assert _iou(found[0].box, box) > 0.5, (range_m, found[0], box)
    rng = np.random.default_rng(9)
    empty = sky.sky_background(rng, 960, 1280, sky.TRAIN)
    assert det.detect(empty) == []


def test_quantized_model_agrees_with_float(frames):
    img, _, _ = frames[20.0]
    a = _detector(GHOST.output).detect(img)[0]
    b = _detector(GHOST.quantized).detect(img)[0]
    assert _iou(a.box, b.box) > 0.8  # within about 1.5 px an edge on this 30 px drone
    assert abs(a.score - b.score) < 0.15
