"""ONNX models on onnxruntime: loading with clear errors, letterboxing, and one decoder per
export format (NanoDet, ultralytics YOLOv8 / YOLO11, YOLOv5, YOLOX). Every learned detector of
the product (obstacles now; pads and drones later) goes through here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np
import onnxruntime as ort

from .. import assets
from ..errors import ModelFileError
from ..files import MAX_LABEL_BYTES, MAX_MODEL_BYTES, checked_file, read_text

LETTERBOX_FILL = 0
# The shipped NanoDet-m has a free input size; 320 keeps it within the per-frame budget.
DEFAULT_INPUT_SIZE = 320


@dataclass(frozen=True)
class Detection:
    box: tuple[float, float, float, float]  # x1, y1, x2, y2 in the original image's pixels
    score: float
    class_id: int
    label: str


@dataclass(frozen=True)
class Letterbox:
    scale: float
    pad_x: float
    pad_y: float

    def to_image(self, boxes: np.ndarray) -> np.ndarray:
        out = boxes.copy()
        out[:, [0, 2]] = (out[:, [0, 2]] - self.pad_x) / self.scale
        out[:, [1, 3]] = (out[:, [1, 3]] - self.pad_y) / self.scale
        return out


def letterbox(image: np.ndarray, size: int, fill: int = LETTERBOX_FILL) -> tuple[np.ndarray, Letterbox]:
    """Resize keeping the aspect ratio into a size x size canvas, centred."""
    h, w = image.shape[:2]
    scale = min(size / w, size / h)
    nw, nh = int(round(w * scale)), int(round(h * scale))
    canvas = np.full((size, size, 3), fill, image.dtype)
    px, py = (size - nw) // 2, (size - nh) // 2
    canvas[py:py + nh, px:px + nw] = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR)
    return canvas, Letterbox(scale, px, py)


def planar_float(image_hwc: np.ndarray, reverse_channels: bool = False) -> np.ndarray:
    """An HxWx3 uint8 image as a contiguous 1x3xHxW float32 tensor (channels reversed: BGR -> RGB).

    The bytes are transposed before the cast: the same values as casting first, but casting first
    and then copying the strided float array cost 3.3 ms at 416 px where this costs 0.2 ms (measured
    on the 2-core AMD EPYC), a fifth of the pad detector's whole budget.
    """
    planes = image_hwc[..., ::-1] if reverse_channels else image_hwc
    return np.ascontiguousarray(planes.transpose(2, 0, 1))[None].astype(np.float32)


def open_session(path: Path, threads: int = 2) -> ort.InferenceSession:
    checked_file(path, MAX_MODEL_BYTES, lambda problem: ModelFileError(
        f"{path}: {'model file not found' if problem == 'file not found' else problem}"))
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    # Spinning threads steal the cores the rest of the pipeline needs (see shared notes).
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises several types for a bad file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelFileError(f"{path}: not a loadable ONNX model ({first})") from None


def nms(boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray, score_thr: float, iou_thr: float) -> np.ndarray:
    """Per-class non-maximum suppression (OpenCV); returns kept indices."""
    if len(boxes) == 0:
        return np.zeros(0, int)
    xywh = np.column_stack([boxes[:, 0], boxes[:, 1], boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]])
    keep = cv2.dnn.NMSBoxesBatched(xywh.tolist(), scores.tolist(), class_ids.tolist(), score_thr, iou_thr)
    return np.asarray(keep, int).ravel()


class NanoDetDecoder:
    """NanoDet-m (GFL head): per stride S, sigmoid class scores [N, C] and box logits [N, 4*11]
    (left, top, right, bottom distances as distributions over 0..10 bins, times S)."""

    name = "nanodet"
    fill = LETTERBOX_FILL
    BINS = 11
    STRIDES = (8, 16, 32)
    MEAN_BGR = np.array([103.53, 116.28, 123.675], np.float32)
    STD_BGR = np.array([57.375, 57.12, 58.395], np.float32)

    def __init__(self, input_size: int, classes: int = 80):
        self.size = input_size
        self.classes = classes
        self.centres = {}
        for s in self.STRIDES:
            n = input_size // s
            rows, cols = np.divmod(np.arange(n * n), n)
            self.centres[s] = np.column_stack([(cols + 0.5) * s, (rows + 0.5) * s]).astype(np.float32)

    def preprocess(self, bgr_letterboxed: np.ndarray) -> np.ndarray:
        x = planar_float(bgr_letterboxed)
        x -= self.MEAN_BGR.reshape(1, 3, 1, 1)
        x /= self.STD_BGR.reshape(1, 3, 1, 1)
        return x

    def expected_outputs(self, classes: int) -> dict[str, tuple]:
        """Output name -> shape, as the model must declare them (checked on load)."""
        out = {}
        for s in self.STRIDES:
            n = (self.size // s) ** 2
            out[f"cls_pred_stride_{s}"] = (1, n, classes)
            out[f"dis_pred_stride_{s}"] = (1, n, 4 * self.BINS)
        return out

    def decode(self, outputs: dict[str, np.ndarray], score_thr: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        boxes, scores, ids = [], [], []
        bins = np.arange(self.BINS, dtype=np.float32)
        for s in self.STRIDES:
            cls = outputs[f"cls_pred_stride_{s}"][0]
            best = cls.max(axis=1)
            keep = best > score_thr
            if not keep.any():
                continue
            logits = outputs[f"dis_pred_stride_{s}"][0][keep].reshape(-1, 4, self.BINS)
            e = np.exp(logits - logits.max(axis=2, keepdims=True))
            dist = (e / e.sum(axis=2, keepdims=True)) @ bins * s
            c = self.centres[s][keep]
            boxes.append(np.column_stack([c[:, 0] - dist[:, 0], c[:, 1] - dist[:, 1], c[:, 0] + dist[:, 2], c[:, 1] + dist[:, 3]]))
            scores.append(best[keep])
            ids.append(cls[keep].argmax(axis=1))
        if not boxes:
            return np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, int)
        return np.concatenate(boxes), np.concatenate(scores), np.concatenate(ids)


def _single_output(outputs: dict[str, np.ndarray]) -> np.ndarray:
    (out,) = outputs.values()
    return out[0]


class UltralyticsDecoder:
    """Ultralytics YOLOv8 / YOLO11 export: one output [1, 4 + C, N]; per anchor (cx, cy, w, h)
    in input pixels and C class scores (sigmoid applied). RGB, 0..1, letterbox filled with 114."""

    name = "yolov8"
    fill = 114

    def __init__(self, input_size: int, classes: int):
        self.size = input_size
        self.classes = classes

    def preprocess(self, bgr_letterboxed: np.ndarray) -> np.ndarray:
        x = planar_float(bgr_letterboxed, reverse_channels=True)
        x /= 255.0
        return x

    def expected_outputs(self, classes: int) -> dict[str, tuple]:
        return {"*": (1, 4 + classes, "N")}

    def decode(self, outputs, score_thr):
        out = _single_output(outputs).T  # [N, 4 + C]
        return _xywh_scores(out[:, :4], out[:, 4:], score_thr)


class Yolov5Decoder:
    """YOLOv5 export: one output [1, N, 5 + C]; (cx, cy, w, h) in input pixels, objectness,
    C class probabilities (sigmoid applied); score = objectness x class. RGB, 0..1, fill 114."""

    name = "yolov5"
    fill = 114

    def __init__(self, input_size: int, classes: int):
        self.size = input_size
        self.classes = classes

    preprocess = UltralyticsDecoder.preprocess

    def expected_outputs(self, classes: int) -> dict[str, tuple]:
        return {"*": (1, "N", 5 + classes)}

    def decode(self, outputs, score_thr):
        out = _single_output(outputs)
        return _xywh_scores(out[:, :4], out[:, 5:] * out[:, 4:5], score_thr)


class YoloxDecoder:
    """YOLOX export (default, decode_in_inference off): one output [1, N, 5 + C] over the grids of
    strides 8/16/32, row-major; raw box (x, y offsets in cells, log w, log h), objectness and
    class scores (sigmoid applied); score = objectness x class. BGR, 0..255, fill 114."""

    name = "yolox"
    fill = 114
    STRIDES = (8, 16, 32)

    def __init__(self, input_size: int, classes: int):
        self.size = input_size
        self.classes = classes
        grids, strides = [], []
        for s in self.STRIDES:
            n = input_size // s
            rows, cols = np.divmod(np.arange(n * n), n)
            grids.append(np.column_stack([cols, rows]))
            strides.append(np.full(n * n, s))
        self.grid = np.concatenate(grids).astype(np.float32)
        self.stride = np.concatenate(strides).astype(np.float32)[:, None]

    def preprocess(self, bgr_letterboxed: np.ndarray) -> np.ndarray:
        return planar_float(bgr_letterboxed)

    def expected_outputs(self, classes: int) -> dict[str, tuple]:
        return {"*": (1, len(self.grid), 5 + classes)}

    def decode(self, outputs, score_thr):
        out = _single_output(outputs)
        scores = out[:, 5:] * out[:, 4:5]
        keep = scores.max(axis=1) > score_thr  # boxes only for the cells that may be kept
        out, grid, stride = out[keep], self.grid[keep], self.stride[keep]
        xy = (out[:, :2] + grid) * stride
        wh = np.exp(np.clip(out[:, 2:4], -10, 10)) * stride
        return _xywh_scores(np.column_stack([xy, wh]), scores[keep], score_thr)


def _xywh_scores(xywh: np.ndarray, scores: np.ndarray, score_thr: float):
    best = scores.max(axis=1)
    keep = best > score_thr
    c = xywh[keep]
    boxes = np.column_stack([c[:, 0] - c[:, 2] / 2, c[:, 1] - c[:, 3] / 2, c[:, 0] + c[:, 2] / 2, c[:, 1] + c[:, 3] / 2])
    return boxes.astype(np.float32), best[keep].astype(np.float32), scores[keep].argmax(axis=1)


DECODERS = {d.name: d for d in (NanoDetDecoder, UltralyticsDecoder, Yolov5Decoder, YoloxDecoder)}
# Ultralytics YOLO11 exports have the same layout as YOLOv8's.
DECODERS["yolo11"] = UltralyticsDecoder


@runtime_checkable
class ObstacleDetector(Protocol):
    """Anything that finds labelled boxes in a frame: OnnxDetector, TiledDetector, the
    simulator's ground truth."""

    def detect(self, image_bgr: np.ndarray, timestamp: float | None = None) -> list[Detection]: ...


class OnnxDetector:
    """A detector model with its decoder: an image in, detections of the wanted labels out.

    A model with a fixed input size runs at that size; one with a free size (symbolic height
    and width, as the shipped NanoDet-m) runs at input_size."""

    def __init__(self, path: Path, labels: list[str], decoder_name: str = "nanodet", threads: int = 2,
                 score_threshold: float = 0.35, iou_threshold: float = 0.5, wanted: set[str] | None = None,
                 input_size: int = DEFAULT_INPUT_SIZE):
        self.path = Path(path)
        self.labels = labels
        self.score_threshold = score_threshold
        self.iou_threshold = iou_threshold
        self.wanted = wanted
        self.session = open_session(self.path, threads)
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        shape = list(inp.shape)
        if len(shape) != 4 or shape[1] != 3:
            raise ModelFileError(f"{self.path}: expected an input of shape [1, 3, S, S], found {shape}")
        fixed = [d for d in shape[2:] if isinstance(d, int)]
        if len(fixed) == 2 and fixed[0] != fixed[1]:
            raise ModelFileError(f"{self.path}: expected a square input [1, 3, S, S], found {shape}")
        size = fixed[0] if fixed else input_size
        if not fixed and size % 32:
            raise ModelFileError(f"{self.path}: input size {size} must be a multiple of 32 for this model")
        if decoder_name not in DECODERS:
            raise ModelFileError(f"{self.path}: unknown format {decoder_name!r} (known: {', '.join(sorted(DECODERS))})")
        self.decoder = DECODERS[decoder_name](size, len(labels))
        self.input_size = size
        found = {o.name: tuple(o.shape) for o in self.session.get_outputs()}
        expected = self.decoder.expected_outputs(len(labels))
        if "*" in expected and len(found) == 1:
            expected = {next(iter(found)): expected["*"]}
        if not _shapes_match(found, expected):
            raise ModelFileError(f"{self.path}: outputs do not match the {decoder_name} decoder with {len(labels)} "
                                 f"labels: expected {expected}, found {found}")
        if any(not isinstance(d, int) for shape in found.values() for d in shape):
            # Symbolic sizes pass any declared check (another role's model, the pad detector given as
            # the obstacle model): one pass on a blank input shows the sizes it really gives.
            blank = np.zeros((1, 3, size, size), np.float32)
            try:
                raw = self.session.run(None, {self.input_name: blank})
            except Exception as exc:  # onnxruntime raises several types
                raise ModelFileError(f"{self.path}: does not run at input {size} ({str(exc).splitlines()[0]})") from None
            actual = {o.name: tuple(r.shape) for o, r in zip(self.session.get_outputs(), raw)}
            if not _shapes_match(actual, expected):
                raise ModelFileError(f"{self.path}: outputs do not fit the {decoder_name} decoder with {len(labels)} "
                                     f"labels (is it a model for another role?): expected {expected}, it gives {actual}")

    def detect(self, image_bgr: np.ndarray, timestamp: float | None = None) -> list[Detection]:
        if image_bgr.ndim != 3 or image_bgr.shape[2] != 3 or image_bgr.dtype != np.uint8:
            raise ValueError(f"expected an HxWx3 uint8 BGR frame, got {image_bgr.shape} {image_bgr.dtype}")
        canvas, lb = letterbox(image_bgr, self.decoder.size, self.decoder.fill)
        raw = self.session.run(None, {self.input_name: self.decoder.preprocess(canvas)})
        outputs = {o.name: r for o, r in zip(self.session.get_outputs(), raw)}
        boxes, scores, ids = self.decoder.decode(outputs, self.score_threshold)
        keep = nms(boxes, scores, ids, self.score_threshold, self.iou_threshold)
        boxes = lb.to_image(boxes[keep]) if len(keep) else boxes[:0]
        out = []
        for b, s, c in zip(boxes, scores[keep], ids[keep]):
            label = self.labels[int(c)]
            if self.wanted is None or label in self.wanted:
                out.append(Detection(tuple(float(v) for v in b), float(s), int(c), label))
        return sorted(out, key=lambda d: -d.score)


def _shapes_match(found: dict[str, tuple], expected: dict[str, tuple]) -> bool:
    """Same names, and the same sizes wherever the model's own dimension is fixed."""
    if set(found) != set(expected):
        return False
    for name, shape in found.items():
        want = expected[name]
        if len(shape) != len(want) or any(isinstance(a, int) and isinstance(b, int) and a != b for a, b in zip(shape, want)):
            return False
    return True


MODEL_DIR = assets.models() / "obstacle"
DEFAULT_OBSTACLE_MODEL = MODEL_DIR / "nanodet-m.onnx"
DEFAULT_OBSTACLE_LABELS = MODEL_DIR / "coco_labels.txt"


def load_labels(path: Path) -> list[str]:
    text = read_text(path, MAX_LABEL_BYTES, lambda problem: ModelFileError(
        f"{path}: {'label file not found' if problem == 'file not found' else problem}"))
    labels = [line.strip() for line in text.splitlines() if line.strip()]
    if not labels:
        raise ModelFileError(f"{path}: label file has no class names")
    return labels
