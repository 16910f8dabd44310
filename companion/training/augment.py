"""The training scenes' geometric and colour augmentation, boxes with their images (no torch).

Labels are rows (class, x1, y1, x2, y2, ignore) in OpenCV's pixel-centre coordinates: pixel i
covers [i - 0.5, i + 0.5], the convention of the renderer's projection and of warpAffine. A
transform that moves pixel i to s - 1 - i moves every x to s - 1 - x; using s - x instead puts
each box 1 px off its pattern, a bias and a blur the model learns (it did, until f631ac9).
"""

from __future__ import annotations

import cv2
import numpy as np

FILL = 114  # grey of the borders, as the detector's letterbox


def mirror(img: np.ndarray, lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left-right mirror of a square scene and its labels."""
    s = img.shape[1]
    img = cv2.flip(img, 1)  # img[:, ::-1], copied faster
    lab = lab.copy()
    lab[:, [1, 3]] = (s - 1) - lab[:, [3, 1]]
    return img, lab


def turn(img: np.ndarray, lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A quarter turn (np.rot90: anticlockwise on screen) of a square scene and its labels."""
    s = img.shape[0]
    img = cv2.rotate(img, cv2.ROTATE_90_COUNTERCLOCKWISE)  # np.rot90(img), copied faster
    lab = lab.copy()
    lab[:, 1:5] = np.column_stack([lab[:, 2], (s - 1) - lab[:, 3], lab[:, 4], (s - 1) - lab[:, 1]])
    return img, lab


def affine_window(img: np.ndarray, lab: np.ndarray, m: np.ndarray, out_size: int, ignore_min_px: float,
                  label_min_px: float, label_min_visible: float) -> tuple[np.ndarray, np.ndarray]:
    """An out_size window of img through the 2x3 scale-and-shift m, and the labels that survive it:
    boxes cut to the window; dropped when under a quarter inside or under ignore_min_px across,
    made ignore regions when less than label_min_visible inside or under label_min_px across."""
    img = cv2.warpAffine(img, m, (out_size, out_size), flags=cv2.INTER_LINEAR, borderValue=(FILL, FILL, FILL))
    return img, _affine_labels(lab, m, out_size, ignore_min_px, label_min_px, label_min_visible)


def _affine_labels(lab: np.ndarray, m: np.ndarray, s: int, ignore_min_px: float, label_min_px: float,
                   label_min_visible: float) -> np.ndarray:
    if not len(lab):
        return lab
    out = lab.copy()
    out[:, [1, 3]] = lab[:, [1, 3]] * m[0, 0] + m[0, 2]
    out[:, [2, 4]] = lab[:, [2, 4]] * m[1, 1] + m[1, 2]
    full = (out[:, 3] - out[:, 1]) * (out[:, 4] - out[:, 2])
    diameter = np.maximum(out[:, 3] - out[:, 1], out[:, 4] - out[:, 2])
    out[:, 1:5] = np.clip(out[:, 1:5], 0, s)
    kept = (out[:, 3] - out[:, 1]) * (out[:, 4] - out[:, 2]) / np.maximum(full, 1e-6)
    keep = (kept > 0.25) & (diameter >= ignore_min_px) & (out[:, 3] - out[:, 1] > 1) & (out[:, 4] - out[:, 2] > 1)
    out[:, 5] = np.maximum(out[:, 5], ((kept < label_min_visible) | (diameter < label_min_px)).astype(np.float32))
    return out[keep]


def hsv_jitter(img: np.ndarray, rng: np.random.Generator, gains) -> np.ndarray:
    """YOLOX's colour augmentation: hue, saturation and value scaled by 1 +- gains."""
    r = rng.uniform(-1, 1, 3) * gains + 1
    hue, sat, val = cv2.split(cv2.cvtColor(img, cv2.COLOR_BGR2HSV))
    x = np.arange(256, dtype=np.float32)
    lut_h = ((x * r[0]) % 180).astype(np.uint8)
    lut_s = np.clip(x * r[1], 0, 255).astype(np.uint8)
    lut_v = np.clip(x * r[2], 0, 255).astype(np.uint8)
    hsv = cv2.merge((cv2.LUT(hue, lut_h), cv2.LUT(sat, lut_s), cv2.LUT(val, lut_v)))
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
