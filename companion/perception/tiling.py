"""Full-resolution obstacle detection: the frame cut into overlapping tiles at the network's scale.

A person 23-46 px wide in a 1280x720 frame seen from 10-20 m is 6-11 px at a 320 px network
input, where a detector finds nothing. Cut into tiles of the network's input size, the frame
reaches the network at its native scale. Each tile is detected on its own; boxes are moved back
into the frame and merged: two boxes of one class where the smaller lies mostly inside the other
(an object cut by a tile's edge, seen whole in the neighbouring tile) become their union, with
the better score. Optionally the whole frame is detected once more, letterboxed, for objects
larger than a tile.
"""

from __future__ import annotations

import math

import numpy as np

from .onnx_models import Detection, OnnxDetector

MERGE_IOS = 0.6  # intersection over the smaller box's area above which two boxes are one object


def tile_origins(length: int, tile: int, overlap: int) -> list[int]:
    """Start offsets along one axis: evenly spread, the first at 0, the last at length - tile,
    neighbours overlapping by at least `overlap` pixels."""
    if length <= tile:
        return [0]
    n = math.ceil((length - overlap) / (tile - overlap))
    return [round(k * (length - tile) / (n - 1)) for k in range(n)] if n > 1 else [0]


class TiledDetector:
    """An OnnxDetector run over tiles of its own input size, then over the whole frame if asked."""

    def __init__(self, detector: OnnxDetector, overlap_px: int, whole_frame: bool = True):
        if not 0 <= overlap_px < detector.input_size // 2:
            raise ValueError(f"must be 0 or more and under half the tile, the model's {detector.input_size} px input")
        self.detector = detector
        self.overlap_px = overlap_px
        self.whole_frame = whole_frame
        self.labels = detector.labels

    @property
    def input_size(self) -> int:
        return self.detector.input_size

    def tiles(self, width: int, height: int) -> list[tuple[int, int, int, int]]:
        """(x0, y0, x1, y1) of each tile of a width x height frame."""
        s = self.input_size
        return [(x, y, min(x + s, width), min(y + s, height))
                for y in tile_origins(height, s, self.overlap_px) for x in tile_origins(width, s, self.overlap_px)]

    def detect(self, image_bgr: np.ndarray, timestamp: float | None = None) -> list[Detection]:
        h, w = image_bgr.shape[:2]
        found: list[Detection] = []
        for x0, y0, x1, y1 in self.tiles(w, h):
            for d in self.detector.detect(image_bgr[y0:y1, x0:x1]):
                bx1, by1, bx2, by2 = d.box
                found.append(Detection((bx1 + x0, by1 + y0, bx2 + x0, by2 + y0), d.score, d.class_id, d.label))
        if self.whole_frame and (w > self.input_size or h > self.input_size):
            found.extend(self.detector.detect(image_bgr))
        return merge_detections(found)


def merge_detections(found: list[Detection], ios: float = MERGE_IOS) -> list[Detection]:
    """Greedy, best score first: a box of the same class that lies mostly (`ios`) inside a kept
    box, or holds it mostly, is the same object: the kept box grows to their union."""
    kept: list[list] = []  # [x1, y1, x2, y2, score, class_id, label]
    for d in sorted(found, key=lambda d: -d.score):
        b = d.box
        for k in kept:
            if k[5] != d.class_id:
                continue
            iw = min(k[2], b[2]) - max(k[0], b[0])
            ih = min(k[3], b[3]) - max(k[1], b[1])
            if iw <= 0 or ih <= 0:
                continue
            smaller = min((k[2] - k[0]) * (k[3] - k[1]), (b[2] - b[0]) * (b[3] - b[1]))
            if smaller > 0 and iw * ih / smaller >= ios:
                k[0], k[1], k[2], k[3] = min(k[0], b[0]), min(k[1], b[1]), max(k[2], b[2]), max(k[3], b[3])
                break
        else:
            kept.append([*b, d.score, d.class_id, d.label])
    return [Detection((k[0], k[1], k[2], k[3]), k[4], k[5], k[6]) for k in kept]
