"""COCO evaluation of a pad-detector ONNX model on a rendered test set, and its speed.

pycocotools computes the metrics (AP at IoU 0.5 and 0.75, mAP over 0.5:0.95, and by object
size); crowd labels are its ignore regions. Latency is the median time of one detection on a
640x480 frame (letterboxed into the model's input), on the threads given.
"""

from __future__ import annotations

import contextlib
import io
import json
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError, ModelFileError
from ..perception.onnx_models import OnnxDetector
from ..perception.pattern_pad import NMS_IOU as PAD_NMS_IOU
from .synthetic import CLASSES

EVAL_SCORE_THRESHOLD = 0.001  # AP needs the whole precision-recall curve
# Non-maximum suppression as the product runs each model: the pad detector's own (PAD_NMS_IOU);
# the drone figures keep the 0.6 they were published with (the observer runs OnnxDetector's 0.5,
# then merges parts of one drone, distinct_drones).
DRONE_EVAL_NMS_IOU = 0.6
LATENCY_FRAME = (640, 480)


@dataclass(frozen=True)
class EvalRow:
    name: str
    parameters: int | None
    gflops: float | None
    ap50: float
    ap75: float
    map: float
    ap_small: float
    ap_medium: float
    ap_large: float
    per_class_ap50: dict[str, float]
    latency_ms: float
    input_size: int = 320

    @property
    def fps(self) -> float:
        return 1000.0 / self.latency_ms if self.latency_ms > 0 else float("inf")


def coco_detections(model: Path, test_dir: Path, input_size: int, threads: int, progress: bool = True,
                    classes: tuple[str, ...] = CLASSES, iou_threshold: float = PAD_NMS_IOU) -> list[dict]:
    from tqdm import tqdm

    det = OnnxDetector(model, list(classes), "yolox", threads, EVAL_SCORE_THRESHOLD, iou_threshold=iou_threshold,
                       input_size=input_size)
    coco = json.loads((test_dir / "annotations.json").read_text())
    results = []
    for im in tqdm(coco["images"], desc=f"evaluating {model.name}", unit="img", disable=not progress):
        img = cv2.imread(str(test_dir / "images" / im["file_name"]), cv2.IMREAD_COLOR)
        if img is None:
            raise FileNotFoundError(f"{test_dir / 'images' / im['file_name']}: test image missing or unreadable")
        for d in det.detect(img):
            x1, y1, x2, y2 = d.box
            results.append({"image_id": im["id"], "category_id": d.class_id + 1, "bbox": [x1, y1, x2 - x1, y2 - y1],
                            "score": d.score})
    return results


def coco_metrics(test_dir: Path, results: list[dict], classes: tuple[str, ...] = CLASSES) -> tuple[np.ndarray, dict[str, float]]:
    """COCOeval's 12 summary numbers, and AP50 per class."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(test_dir / "annotations.json"))
        dt = gt.loadRes(results) if results else None
        if dt is None:
            return np.zeros(12), {c: 0.0 for c in classes}
        ev = COCOeval(gt, dt, "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    per_class = {}
    precision = ev.eval["precision"]  # [iou, recall, class, area, maxdets]
    for k, name in enumerate(classes):
        p = precision[0, :, k, 0, -1]
        p = p[p > -1]
        per_class[name] = float(p.mean()) if p.size else 0.0
    return np.asarray(ev.stats), per_class


def latency_ms(model: Path, input_size: int, threads: int, runs: int = 5, frames: int = 20,
               frame_size: tuple[int, int] = LATENCY_FRAME, classes: tuple[str, ...] = CLASSES) -> float:
    """Median over `runs` of the mean time per detection on a frame of frame_size (w, h; 640x480)."""
    det = OnnxDetector(model, list(classes), "yolox", threads, 0.3, input_size=input_size)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (frame_size[1], frame_size[0], 3), dtype=np.uint8)
    det.detect(frame)  # warm-up
    means = []
    for _ in range(runs):
        t0 = time.perf_counter()
        for _ in range(frames):
            det.detect(frame)
        means.append((time.perf_counter() - t0) / frames * 1e3)
    return statistics.median(means)


DEFAULT_INPUT = 320  # for a model without the sidecar JSON that names its training input


def model_record(path: Path) -> dict:
    """The record (.json) that `companion train` writes beside a model; {} where there is none."""
    path = Path(path)
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{path}: not a readable model record ({exc})") from None


def _trained_input(info: dict) -> int:
    return int(info.get("experiment", {}).get("input_size", DEFAULT_INPUT))


def model_input_size(model: Path) -> int:
    """The input a model was trained for, from its record."""
    return _trained_input(model_record(Path(model).with_suffix(".json")))


def evaluate(name: str, model: Path, test_dir: Path, input_size: int | None = None, threads: int = 2,
             progress: bool = True) -> EvalRow:
    """input_size: the network input the test scenes are letterboxed into; default: the model's own."""
    model = Path(model)
    info = model_record(model.with_suffix(".json"))
    size = input_size or _trained_input(info)
    stats, per_class = coco_metrics(test_dir, coco_detections(model, test_dir, size, threads, progress))
    return EvalRow(name, info.get("parameters"), info.get("gflops"), *(float(v) for v in stats[[1, 2, 0, 3, 4, 5]]),
                   per_class, latency_ms(model, size, threads), size)


def format_table(rows: list[EvalRow]) -> str:
    """The layout of the A-YOLOX paper's Tables 4 and 5: model, size and cost, AP figures (%), speed."""
    head = (f"{'model':<16} {'input':>5} {'params':>8} {'GFLOPs':>7} {'AP50':>6} {'AP75':>6} {'mAP':>6} {'APs':>6} {'APm':>6} {'APl':>6}"
            f" {'AP50 pad':>8} {'AP50 mk':>8} {'ms/frame':>8} {'FPS':>6}")
    lines = [head, "-" * len(head)]

    def pct(v):
        return f"{100 * v:6.1f}" if v >= 0 else f"{'-':>6}"

    for r in rows:
        params = f"{r.parameters / 1e6:.2f}M" if r.parameters else "?"
        gflops = f"{r.gflops:.2f}" if r.gflops else "?"
        lines.append(f"{r.name:<16} {r.input_size:>5} {params:>8} {gflops:>7} {pct(r.ap50)} {pct(r.ap75)} {pct(r.map)} {pct(r.ap_small)} "
                     f"{pct(r.ap_medium)} {pct(r.ap_large)} {100 * r.per_class_ap50['pad']:8.1f} "
                     f"{100 * r.per_class_ap50['marker']:8.1f} {r.latency_ms:8.1f} {r.fps:6.0f}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- the drone detector (the Ghost-YOLOv11n paper's Table 3)

OPERATING_SCORE = 0.3  # P, R and F1 are counted at this score, matching at IoU 0.5
MATCH_IOU = 0.5


@dataclass(frozen=True)
class DroneRow:
    name: str
    parameters: int | None
    gflops: float | None
    gflops_input: int | None
    precision: float
    recall: float
    f1: float
    map50: float
    map: float
    latency_ms: float
    size_kb: float

    @property
    def fps(self) -> float:
        return 1000.0 / self.latency_ms if self.latency_ms > 0 else float("inf")


def _iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of xywh boxes, [len(a), len(b)]; and, for b the crowd boxes, a's share inside b."""
    ax1, ay1, bx1, by1 = a[:, None, 0], a[:, None, 1], b[None, :, 0], b[None, :, 1]
    iw = np.clip(np.minimum(ax1 + a[:, None, 2], bx1 + b[None, :, 2]) - np.maximum(ax1, bx1), 0, None)
    ih = np.clip(np.minimum(ay1 + a[:, None, 3], by1 + b[None, :, 3]) - np.maximum(ay1, by1), 0, None)
    inter = iw * ih
    return inter / (a[:, None, 2] * a[:, None, 3] + b[None, :, 2] * b[None, :, 3] - inter + 1e-9)


def match_detections(test_dir: Path, results: list[dict], score: float = OPERATING_SCORE,
                     iou: float = MATCH_IOU) -> tuple[int, int, list[tuple[float, bool]]]:
    """Greedy matching by score, at IoU >= iou, of the detections scoring at least `score` to the
    labelled boxes; a detection on a crowd (ignore) region counts neither way. Returns the true and
    false positives, and each labelled box's size (its longer side, px) with whether it was found."""
    coco = json.loads((Path(test_dir) / "annotations.json").read_text())
    gt: dict[int, list] = {im["id"]: [] for im in coco["images"]}
    for a in coco["annotations"]:
        gt[a["image_id"]].append((a["bbox"], a["iscrowd"]))
    dets: dict[int, list] = {i: [] for i in gt}
    for r in results:
        if r["score"] >= score:
            dets[r["image_id"]].append(r)
    tp = fp = 0
    labelled: list[tuple[float, bool]] = []
    for image_id, labels in gt.items():
        boxes = np.array([b for b, c in labels if not c], float).reshape(-1, 4)
        crowd = np.array([b for b, c in labels if c], float).reshape(-1, 4)
        found = sorted(dets[image_id], key=lambda r: -r["score"])
        taken = np.zeros(len(boxes), bool)
        for r in found:
            d = np.array([r["bbox"]], float)
            if len(boxes):
                ious = _iou_matrix(d, boxes)[0]
                ious[taken] = -1
                j = int(np.argmax(ious))
                if ious[j] >= iou:
                    taken[j] = True
                    tp += 1
                    continue
            if len(crowd):
                x1 = np.maximum(d[0, 0], crowd[:, 0])
                y1 = np.maximum(d[0, 1], crowd[:, 1])
                x2 = np.minimum(d[0, 0] + d[0, 2], crowd[:, 0] + crowd[:, 2])
                y2 = np.minimum(d[0, 1] + d[0, 3], crowd[:, 1] + crowd[:, 3])
                inside = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None) / max(d[0, 2] * d[0, 3], 1e-9)
                if inside.max() >= iou:
                    continue
            fp += 1
        labelled.extend((float(max(b[2], b[3])), bool(t)) for b, t in zip(boxes, taken))
    return tp, fp, labelled


def precision_recall(test_dir: Path, results: list[dict], score: float = OPERATING_SCORE,
                     iou: float = MATCH_IOU) -> tuple[float, float, float]:
    """P, R and F1 of the detections scoring at least `score` (match_detections)."""
    tp, fp, labelled = match_detections(test_dir, results, score, iou)
    fn = sum(1 for _, found in labelled if not found)
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / (tp + fn) if tp + fn else 0.0
    return p, r, (2 * p * r / (p + r) if p + r else 0.0)


def evaluate_drone(name: str, model: Path, test_dir: Path, input_size: int, frame_size: tuple[int, int],
                   classes: tuple[str, ...], threads: int = 2, progress: bool = True,
                   meta: Path | None = None, score: float = OPERATING_SCORE) -> DroneRow:
    """One row of the Table 3 layout: size and cost (from the model's .json record, or meta's),
    P / R / F1 at `score`, pycocotools mAP50 and mAP50:95, latency per frame."""
    model = Path(model)
    results = coco_detections(model, test_dir, input_size, threads, progress, classes, DRONE_EVAL_NMS_IOU)
    stats, _ = coco_metrics(test_dir, results, classes)
    p, r, f1 = precision_recall(test_dir, results, score)
    info = model_record(Path(meta) if meta else model.with_suffix(".json"))
    return DroneRow(name, info.get("parameters"), info.get("gflops"), info.get("gflops_input"), p, r, f1,
                    float(stats[1]), float(stats[0]),
                    latency_ms(model, input_size, threads, runs=5, frames=5, frame_size=frame_size, classes=classes),
                    model.stat().st_size / 1024)


def format_drone_table(rows: list[DroneRow], frame_size: tuple[int, int], input_size: int, threads: int,
                       score: float = OPERATING_SCORE) -> str:
    """The layout of the Ghost-YOLOv11n paper's Table 3: model, Para (M), GFLOPs, P, R, F1, mAP50, mAP50:95 (%), then
    this CPU's latency per frame and FPS (the paper's FPS is its RK3588S NPU's)."""
    head = (f"{'model':<22} {'Para (M)':>8} {'GFLOPs':>9} {'P (%)':>6} {'R (%)':>6} {'F1 (%)':>6} {'mAP50':>6}"
            f" {'mAP50:95':>8} {'ms/frame':>8} {'FPS':>5} {'size':>7}")
    lines = [head, "-" * len(head)]
    for r in rows:
        params = f"{r.parameters / 1e6:.3f}" if r.parameters else "?"
        gflops = f"{r.gflops:.2f}@{r.gflops_input}" if r.gflops else "?"
        lines.append(f"{r.name:<22} {params:>8} {gflops:>9} {100 * r.precision:6.1f} {100 * r.recall:6.1f} {100 * r.f1:6.2f}"
                     f" {100 * r.map50:6.1f} {100 * r.map:8.1f} {r.latency_ms:8.1f} {r.fps:5.1f} {r.size_kb:5.0f}kB")
    lines.append(f"GFLOPs at the square input after the @ (the float network; the INT8 model runs the same graph "
                 f"in 8 bits); P, R, F1 at score >= {score}, IoU {MATCH_IOU}; mAP from pycocotools; latency: "
                 f"median per {frame_size[0]}x{frame_size[1]} frame letterboxed to {input_size}, onnxruntime CPU, "
                 f"{threads} threads, this machine")
    return "\n".join(lines)


# --------------------------------------------------------------------------- the drone detector on real frames

REAL_SCORE_SWEEP = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7)  # the operating scores shown for the shipped model
# Sizes of a drone's box (its longer side, in the frame's pixels) that recall is counted over.
SIZE_BINS_PX = ((0.0, 16.0), (16.0, 32.0), (32.0, 64.0), (64.0, float("inf")))


@dataclass(frozen=True)
class DroneRealRow:
    """The detector at its operating point, as the observer runs it (OnnxDetector's NMS, then
    distinct_drones), on real frames: AP over the whole curve, P and R at the operating score,
    recall per box size, false alarms per drone-free frame, latency."""

    name: str
    input_size: int
    score: float
    ap50: float
    map: float
    precision: float
    recall: float
    recall_by_size: dict[str, float | None]
    boxes_by_size: dict[str, int]
    frames: int
    empty_frames: int
    false_alarms_per_frame: float
    frames_with_false_alarm: int
    latency_ms: float

    @property
    def fps(self) -> float:
        return 1000.0 / self.latency_ms if self.latency_ms > 0 else float("inf")


def size_label(lo: float, hi: float) -> str:
    return f"<{hi:.0f}" if lo == 0 else (f">={lo:.0f}" if hi == float("inf") else f"{lo:.0f}-{hi:.0f}")


def observer_detections(model: Path, test_dir: Path, input_size: int, threads: int, score: float,
                        classes: tuple[str, ...] = ("drone",), progress: bool = True) -> list[dict]:
    """The detections the observer acts on: OnnxDetector at the operating score and its own NMS,
    then one box per drone (observer.node.distinct_drones)."""
    from tqdm import tqdm

    from ..observer.node import distinct_drones

    det = OnnxDetector(model, list(classes), "yolox", threads, score, input_size=input_size)
    coco = json.loads((Path(test_dir) / "annotations.json").read_text())
    results = []
    for im in tqdm(coco["images"], desc=f"{model.name} on {Path(test_dir).name}", unit="img", disable=not progress):
        img = cv2.imread(str(Path(test_dir) / "images" / im["file_name"]), cv2.IMREAD_COLOR)
        if img is None:
            raise FileNotFoundError(f"{test_dir}/images/{im['file_name']}: test image missing or unreadable")
        for d in distinct_drones(det.detect(img)):
            x1, y1, x2, y2 = d.box
            results.append({"image_id": im["id"], "bbox": [x1, y1, x2 - x1, y2 - y1], "score": d.score})
    return results


def evaluate_drone_real(name: str, model: Path, val_dir: Path, empty_dir: Path, input_size: int,
                        scores: tuple[float, ...], threads: int = 2, progress: bool = True) -> list[DroneRealRow]:
    """One row per operating score. The observer's detections are found once at the lowest score:
    its NMS and distinct_drones only ever drop a box for a stronger one, so the boxes kept at a
    higher score are those of the lower score's pass that reach it."""
    model = Path(model)
    stats, _ = coco_metrics(val_dir, coco_detections(model, val_dir, input_size, threads, progress, ("drone",),
                                                     DRONE_EVAL_NMS_IOU), ("drone",))
    low = min(scores)
    found_val = observer_detections(model, val_dir, input_size, threads, low, progress=progress)
    found_empty = observer_detections(model, empty_dir, input_size, threads, low, progress=progress)
    frames = len(json.loads((Path(val_dir) / "annotations.json").read_text())["images"])
    empty_frames = len(json.loads((Path(empty_dir) / "annotations.json").read_text())["images"])
    frame = cv2.imread(str(next((Path(val_dir) / "images").glob("*.jpg"))))
    latency = latency_ms(model, input_size, threads, runs=7, frames=10, frame_size=(frame.shape[1], frame.shape[0]),
                         classes=("drone",))
    rows = []
    for score in sorted(scores):
        tp, fp, labelled = match_detections(val_dir, found_val, score)
        by_size, counts = {}, {}
        for lo, hi in SIZE_BINS_PX:
            inside = [f for size, f in labelled if lo <= size < hi]
            counts[size_label(lo, hi)] = len(inside)
            by_size[size_label(lo, hi)] = sum(inside) / len(inside) if inside else None
        alarms = [r for r in found_empty if r["score"] >= score]
        rows.append(DroneRealRow(name, input_size, score, float(stats[1]), float(stats[0]),
                                 tp / (tp + fp) if tp + fp else 0.0,
                                 sum(f for _, f in labelled) / len(labelled) if labelled else 0.0, by_size, counts,
                                 frames, empty_frames, len(alarms) / max(empty_frames, 1),
                                 len({r["image_id"] for r in alarms}), latency))
    return rows


def format_drone_real_table(rows: list[DroneRealRow]) -> str:
    sizes = [size_label(lo, hi) for lo, hi in SIZE_BINS_PX]
    head = (f"{'model':<22} {'input':>5} {'score':>5} {'AP50':>6} {'mAP':>6} {'P (%)':>6} {'R (%)':>6} "
            + " ".join(f"{'R ' + s:>8}" for s in sizes) + f" {'FA/frame':>8} {'ms/frame':>8} {'FPS':>5}")
    lines = [head, "-" * len(head)]
    for r in rows:
        rs = " ".join(f"{100 * r.recall_by_size[s]:8.1f}" if r.recall_by_size[s] is not None else f"{'-':>8}" for s in sizes)
        lines.append(f"{r.name:<22} {r.input_size:>5} {r.score:5.2f} {100 * r.ap50:6.1f} {100 * r.map:6.1f} "
                     f"{100 * r.precision:6.1f} {100 * r.recall:6.1f} {rs} {r.false_alarms_per_frame:8.3f} "
                     f"{r.latency_ms:8.1f} {r.fps:5.1f}")
    if rows:
        r = rows[0]
        lines.append(f"{r.frames} real validation frames (of whole groups of the real set, with no copy in training); boxes per size "
                     f"(longer side, px): " + ", ".join(f"{s} {r.boxes_by_size[s]}" for s in sizes)
                     + f"; FA/frame: detections on the same {r.empty_frames} frames with the drones painted out. "
                     "AP from pycocotools; P, R and FA as the observer runs the detector (its NMS, then one box per drone), "
                     f"IoU {MATCH_IOU}; latency: median per frame, onnxruntime CPU, this machine")
    return "\n".join(lines)


# --------------------------------------------------------------------------- `companion eval`
# The runs behind the verb: the test set (rendered when it is the default one and missing), the
# models (the ones given, else the task's built ones), the figures and their tables. `say`
# writes a line of the report, `note` a remark beside it (the verb: stdout and stderr).


def evaluate_pad_models(models, test_dir, threads: int, input_size: int | None, say: Callable[[str], None],
                        note: Callable[[str], None]) -> list[EvalRow]:
    """`companion eval --task pattern`: the pad detectors' COCO figures (the A-YOLOX paper's Tables 4-5)."""
    from ..files import check_coco_annotations
    from .experiment import EXPERIMENTS, STAGES, TEST_DIR, TEST_IMAGES, TEST_SEED
    from .synthetic import HARD_CONDITIONS, write_dataset

    test = Path(test_dir) if test_dir else TEST_DIR
    if not (test / "annotations.json").is_file():
        if test_dir:
            raise InputError(f"{test / 'annotations.json'}: no COCO test set there")
        write_dataset(test, TEST_IMAGES, TEST_SEED, HARD_CONDITIONS)
    check_coco_annotations(test / "annotations.json")
    if models:
        named = [(Path(m).stem, Path(m)) for m in models]
        _require_files([p for _, p in named])
    else:
        pattern = [e for e in EXPERIMENTS.values() if e.task == "pattern" and e.name not in STAGES]
        named = [(e.name, e.output) for e in pattern if e.output.is_file()]
        for e in pattern:
            if not e.output.is_file():
                note(f"note: {e.output} not built yet (companion train --exp {e.name}); left out")
        if not named:
            raise InputError("no pad model built")
    rows = [evaluate(n, p, test, input_size=input_size, threads=threads) for n, p in named]
    say(f"test set: {test} (held-out seed, harder conditions; 320 px scenes letterboxed into each model's "
        f"input); detections with NMS at IoU {PAD_NMS_IOU}, as the product's pad detector runs it; GFLOPs at "
        f"that input; latency: median per 640x480 frame, {threads} threads")
    say(format_table(rows))
    return rows


def _require_files(paths) -> None:
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise InputError(f"model file not found: {', '.join(missing)}")


def evaluate_drone_models(models, test_dir, threads: int, score: float, input_size: int | None,
                          say: Callable[[str], None], note: Callable[[str], None]) -> list:
    """`companion eval --task drone`: the layout of the Ghost-YOLOv11n paper's Table 3, float variants and
    INT8 models; on the default test set, the real frames too (evaluate_drone_real_split)."""
    from ..files import check_coco_annotations
    from . import experiment as E, sky
    from .drone_synthetic import CLASSES as DRONE_CLASSES, FRAME, write_dataset

    test = Path(test_dir) if test_dir else E.DRONE_TEST_DIR
    if not (test / "annotations.json").is_file():
        if test_dir:
            raise InputError(f"{test / 'annotations.json'}: no COCO test set there")
        write_dataset(test, E.DRONE_TEST_IMAGES, E.DRONE_TEST_SEED, sky.HARD, full_frame=True)
    check_coco_annotations(test / "annotations.json")
    if models:
        named = [(Path(m).stem, Path(m)) for m in models]
        _require_files([p for _, p in named])
    else:
        named = []
        for e in (E.EXPERIMENTS[n] for n in E.DRONE_EXPERIMENTS):
            if not e.output.is_file():
                note(f"note: {e.output} not built yet (companion train --exp {e.name}); left out")
                continue
            named.append((e.name, e.output))
            if e.quantized and e.quantized.is_file():
                named.append((f"{e.name}-int8", e.quantized))
        if not named:
            raise InputError("no drone model built (companion train --exp drone-ghost)")
    synthetic_input = input_size or E.DRONE_INPUT
    rows = [evaluate_drone(n, p, test, synthetic_input, FRAME, DRONE_CLASSES, threads, score=score) for n, p in named]
    say(f"test set: {test} ({len(json.loads((test / 'annotations.json').read_text())['images'])} held-out "
        f"{FRAME[0]}x{FRAME[1]} frames, seed {E.DRONE_TEST_SEED}, harder sky: sky.HARD)")
    say(format_drone_table(rows, FRAME, synthetic_input, threads, score))
    if test_dir:
        return rows
    real = evaluate_drone_real_split(named, input_size, threads, say)
    return [*rows, *real]


def evaluate_drone_real_split(named, input_size: int | None, threads: int, say: Callable[[str], None]) -> list:
    """The real validation split and its drone-free copy: each model at the observer's operating
    score, the shipped one (else the first) also at the scores around it."""
    from ..config import DroneDetectorConfig
    from . import experiment as E
    from .drone_real import ensure_split

    split = ensure_split(E.DRONE_REAL_DATA, E.DRONE_TEST_DIR.parent)
    operating = DroneDetectorConfig()
    size = input_size or operating.input_size
    rows = []
    swept = next((n for n, _ in named if n == E.DRONE_SHIPPED), named[0][0])  # the shipped model, else the first
    for n, p in named:
        scores = REAL_SCORE_SWEEP if n == swept else (operating.score_threshold,)
        rows += evaluate_drone_real(n, p, split.val, split.empty, size, tuple({*scores, operating.score_threshold}), threads)
    say(f"\nreal frames: {split.val} ({split.val_groups} of {split.groups} groups of "
        f"{E.DRONE_REAL_DATA.relative_to(E.REPO)}); the observer's operating point: input {operating.input_size}, "
        f"score {operating.score_threshold}")
    say(format_drone_real_table(rows))
    return rows
