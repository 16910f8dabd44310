"""The ground observer's detector on real skies: the real frames' honest split (no source frame on
both sides), the drone-free copies, the evaluation's per-size recall, and the shipped model on
real validation frames it was never trained on (no torch needed)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from companion.config import DroneDetectorConfig
from companion.observer.node import distinct_drones
from companion.perception.onnx_models import OnnxDetector
from companion.training import drone_real as dr
from companion.training.evaluation import match_detections
from companion.training.experiment import DRONE_REAL_DATA, EXPERIMENTS

GHOST = EXPERIMENTS["drone-ghost"]


@pytest.fixture(scope="module")
def real():
    """Every real frame at 640x480 with its boxes, and the split's groups."""
    items = dr.source_items(DRONE_REAL_DATA)
    frames = [dr.read_frame(p) for p, _ in items]
    groups = dr.group_ids(np.array([dr.colour_signature(f) for f in frames]))
    return items, frames, groups


@pytest.mark.sim  # reads all 2157 real frames (the module's fixture)
def test_labels_are_read_back_at_the_cameras_aspect(real):
    items, frames, _ = real
    assert len(items) == 2157 and all(f.shape == (480, 640, 3) for f in frames[:20])
    boxes = np.concatenate([b for _, b in items])
    assert len(boxes) == 2117
    # the export's normalised boxes, now in 640x480 pixels: inside the frame, drones of 10-80 px
    assert (boxes[:, 0] > -1).all() and (boxes[:, 0] + boxes[:, 2] < 641).all()
    assert (boxes[:, 1] + boxes[:, 3] < 481).all()
    assert 15 < np.median(boxes[:, 2]) < 40


@pytest.mark.sim  # reads all 2157 real frames (the module's fixture)
def test_an_augmented_copy_of_a_moment_is_found_and_another_moment_of_the_same_video_is_not(real):
    """The export's copies (flipped, cropped, rotated) of a training frame are found, and the same
    view with the drone somewhere else (another moment of a fixed camera's video) is not a copy."""
    items, frames, _ = real
    rng = np.random.default_rng(3)
    pool = [int(k) for k in rng.choice(len(frames), 40, replace=False) if len(items[k][1])][:30]
    finder = dr.CopyFinder([frames[k] for k in pool], [items[k][1] for k in pool])
    h, w = 480, 640
    found = 0
    for n, k in enumerate(pool[:6]):
        f, boxes = frames[k], items[k][1]
        angle, crop = (12, -25, 30, -8, 20, 0)[n], (0.0, 0.1, 0.2, 0.3, 0.0, 0.15)[n]
        M = cv2.getRotationMatrix2D((w / 2, h / 2), angle, 1.0 / (1.0 - crop))  # a centred crop, then the turn
        copy = cv2.warpAffine(cv2.flip(f, 1) if n % 2 else f, M, (w, h))
        x, y, bw, bh = boxes[0]
        cx = (w - 1 - (x + bw / 2)) if n % 2 else x + bw / 2
        c = M @ np.array([cx, y + bh / 2, 1.0])
        scale = 1.0 / (1.0 - crop)
        moved = np.array([[c[0] - bw * scale / 2, c[1] - bh * scale / 2, bw * scale, bh * scale]])
        if not (0 < c[0] < w and 0 < c[1] < h):
            continue
        found += 1
        assert finder.copy_of(copy, moved) == n, (k, angle, crop)
        elsewhere = moved + np.array([[120.0, 60.0, 0, 0]])
        assert finder.copy_of(copy, elsewhere) is None, k
    assert found >= 4


@pytest.mark.sim  # reads all 2157 real frames (the module's fixture)
def test_validation_groups_hold_a_fifth_and_share_no_group_with_training(real):
    _, _, groups = real
    val = dr.choose_val_groups(groups)
    in_val = np.isin(groups, list(val))
    assert 0.2 <= in_val.mean() < 0.3
    assert not set(groups[in_val]) & set(groups[~in_val])
    assert len(set(groups)) > 100  # stretches of video, not the two sites


@pytest.mark.sim  # reads all 2157 real frames (the module's fixture)
def test_painted_out_frame_keeps_its_background_and_loses_the_drone(real):
    items, frames, _ = real
    k = next(i for i, (_, b) in enumerate(items) if len(b) and b[0, 2] > 40)
    (x, y, w, h), = items[k][1][:1]
    painted = dr.paint_out(frames[k], items[k][1])
    inside = (slice(int(y), int(y + h)), slice(int(x), int(x + w)))
    assert np.abs(painted[inside].astype(int) - frames[k][inside]).mean() > 10  # the drone is gone
    far = np.ones(frames[k].shape[:2], bool)
    far[max(int(y - 2 * h), 0):int(y + 3 * h), max(int(x - 2 * w), 0):int(x + 3 * w)] = False
    assert (painted[far] == frames[k][far]).all()


def test_recall_is_counted_per_box_size(tmp_path):
    coco = {"images": [{"id": 1, "file_name": "a.jpg", "width": 640, "height": 480}],
            "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [10, 10, 12, 8], "iscrowd": 0},
                            {"id": 2, "image_id": 1, "category_id": 1, "bbox": [200, 100, 50, 30], "iscrowd": 0}],
            "categories": [{"id": 1, "name": "drone"}]}
    (tmp_path / "annotations.json").write_text(json.dumps(coco))
    dets = [{"image_id": 1, "bbox": [201, 101, 50, 30], "score": 0.9}, {"image_id": 1, "bbox": [400, 10, 9, 9], "score": 0.8}]
    tp, fp, labelled = match_detections(tmp_path, dets, 0.5)
    assert (tp, fp) == (1, 1)
    assert labelled == [(12.0, False), (50.0, True)]


@pytest.mark.sim  # reads all 2157 real frames (the module's fixture)
def test_shipped_model_finds_real_drones_it_never_trained_on_and_nothing_once_they_are_painted_out(real):
    """Frames of the validation groups that have no copy in training (as the split leaves them), at
    the observer's operating point (its input, score, NMS and one box per drone)."""
    items, frames, groups = real
    val = dr.choose_val_groups(groups)
    train = [k for k in range(len(items)) if groups[k] not in val]
    finder = dr.CopyFinder([frames[k] for k in train], [items[k][1] for k in train])
    candidates = [k for k in range(len(items)) if groups[k] in val and len(items[k][1])][::3]
    picked = [k for k in candidates if finder.copy_of(frames[k], items[k][1]) is None][:60]
    assert len(picked) >= 40
    op = DroneDetectorConfig()
    det = OnnxDetector(GHOST.output, ["drone"], "yolox", 2, op.score_threshold, input_size=op.input_size)
    found, alarms = [], 0
    for k in picked:
        dets = distinct_drones(det.detect(frames[k]))
        found.extend({"image_id": len(found) + 1, "bbox": [d.box[0], d.box[1], d.box[2] - d.box[0], d.box[3] - d.box[1]],
                      "score": d.score, "frame": k} for d in dets)
        alarms += len(distinct_drones(det.detect(dr.paint_out(frames[k], items[k][1]))))
    # score each frame against its own labels
    tp = fp = fn = 0
    for k in picked:
        (x, y, w, h), = items[k][1][:1]
        mine = [f for f in found if f["frame"] == k]
        hit = [f for f in mine if _iou(f["bbox"], (x, y, w, h)) >= 0.5]
        tp += bool(hit)
        fn += not hit
        fp += len(mine) - bool(hit)
    assert tp / (tp + fn) >= 0.85, (tp, fn)
    assert tp / (tp + fp) >= 0.9, (tp, fp)
    assert alarms <= 3, alarms


def _iou(a, b) -> float:
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)
