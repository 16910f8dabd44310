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
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..perception.onnx_models import OnnxDetector
from .synthetic import CLASSES

EVAL_SCORE_THRESHOLD = 0.001  # AP needs the whole precision-recall curve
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

    @property
    def fps(self) -> float:
        return 1000.0 / self.latency_ms if self.latency_ms > 0 else float("inf")


def coco_detections(model: Path, test_dir: Path, input_size: int, threads: int, progress: bool = True) -> list[dict]:
    from tqdm import tqdm

    det = OnnxDetector(model, list(CLASSES), "yolox", threads, EVAL_SCORE_THRESHOLD, iou_threshold=0.6, input_size=input_size)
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


def coco_metrics(test_dir: Path, results: list[dict]) -> tuple[np.ndarray, dict[str, float]]:
    """COCOeval's 12 summary numbers, and AP50 per class."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(test_dir / "annotations.json"))
        dt = gt.loadRes(results) if results else None
        if dt is None:
            return np.zeros(12), {c: 0.0 for c in CLASSES}
        ev = COCOeval(gt, dt, "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    per_class = {}
    precision = ev.eval["precision"]  # [iou, recall, class, area, maxdets]
    for k, name in enumerate(CLASSES):
        p = precision[0, :, k, 0, -1]
        p = p[p > -1]
        per_class[name] = float(p.mean()) if p.size else 0.0
    return np.asarray(ev.stats), per_class


def latency_ms(model: Path, input_size: int, threads: int, runs: int = 5, frames: int = 20) -> float:
    """Median over `runs` of the mean time per detection on a 640x480 frame."""
    det = OnnxDetector(model, list(CLASSES), "yolox", threads, 0.3, input_size=input_size)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (LATENCY_FRAME[1], LATENCY_FRAME[0], 3), dtype=np.uint8)
    det.detect(frame)  # warm-up
    means = []
    for _ in range(runs):
        t0 = time.perf_counter()
        for _ in range(frames):
            det.detect(frame)
        means.append((time.perf_counter() - t0) / frames * 1e3)
    return statistics.median(means)


def evaluate(name: str, model: Path, test_dir: Path, input_size: int = 320, threads: int = 2, progress: bool = True) -> EvalRow:
    model = Path(model)
    stats, per_class = coco_metrics(test_dir, coco_detections(model, test_dir, input_size, threads, progress))
    meta = model.with_suffix(".json")
    info = json.loads(meta.read_text()) if meta.is_file() else {}
    return EvalRow(name, info.get("parameters"), info.get("gflops"), *(float(v) for v in stats[[1, 2, 0, 3, 4, 5]]),
                   per_class, latency_ms(model, input_size, threads))


def format_table(rows: list[EvalRow]) -> str:
    """The layout of seed 000's Tables 4 and 5: model, size and cost, AP figures (%), speed."""
    head = (f"{'model':<16} {'params':>8} {'GFLOPs':>7} {'AP50':>6} {'AP75':>6} {'mAP':>6} {'APs':>6} {'APm':>6} {'APl':>6}"
            f" {'AP50 pad':>8} {'AP50 mk':>8} {'ms/frame':>8} {'FPS':>6}")
    lines = [head, "-" * len(head)]

    def pct(v):
        return f"{100 * v:6.1f}" if v >= 0 else f"{'-':>6}"

    for r in rows:
        params = f"{r.parameters / 1e6:.2f}M" if r.parameters else "?"
        gflops = f"{r.gflops:.2f}" if r.gflops else "?"
        lines.append(f"{r.name:<16} {params:>8} {gflops:>7} {pct(r.ap50)} {pct(r.ap75)} {pct(r.map)} {pct(r.ap_small)} "
                     f"{pct(r.ap_medium)} {pct(r.ap_large)} {100 * r.per_class_ap50['pad']:8.1f} "
                     f"{100 * r.per_class_ap50['marker']:8.1f} {r.latency_ms:8.1f} {r.fps:6.0f}")
    return "\n".join(lines)
