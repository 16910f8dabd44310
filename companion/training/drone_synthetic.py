"""Synthetic scenes of multirotors against the sky, seen by the ground observer's camera.

A virtual upward-looking pinhole camera with the product's pixel scale (1280x960, 60 deg
horizontal field of view: f = 1108.5 px) sees 0-3 multirotors (`sky.random_look`: quads and
hexes, 0.35-1.2 m) at 3-60 m, with random yaw and up to 20 deg of tilt, against a `sky`
background with birds, contrails, power lines and kites as distractors. The label is the box of
the projected silhouette. Training scenes are 320x320 windows of that frame (the principal point
shifted: same pixel scale, so the fully convolutional model runs on whole frames); the held-out
test scenes are whole 1280x960 frames under `sky.HARD`. A drone smaller than LABEL_MIN_PX or
mostly outside the window is a crowd (ignore) region, as in the pattern pipeline.
"""

from __future__ import annotations

import math
from dataclasses import asdict, replace
from pathlib import Path

import cv2
import numpy as np

from . import sky
from .synthetic import Label, write_coco

CLASSES = ("drone",)
FRAME = (1280, 960)  # the ground camera's frame, width x height
HFOV_DEG = 60.0
FOCAL_PX = FRAME[0] / 2 / math.tan(math.radians(HFOV_DEG / 2))  # 1108.5
CROP = 320
RANGE_M = (3.0, 60.0)
MAX_TILT_DEG = 20.0
MAX_CAMERA_TILT_DEG = 25.0  # the camera need not point at the zenith
LABEL_MIN_PX = 4.0
IGNORE_MIN_PX = 2.0
LABEL_MIN_VISIBLE = 0.6
IGNORE_MIN_VISIBLE = 0.25
MAX_DRONES = 3
EMPTY_PROBABILITY = 0.15

BODY_TO_CAMERA_UP = np.diag([1.0, -1.0, -1.0])  # level body (z down) seen by a camera looking straight up


def camera_matrix(x0: float = 0.0, y0: float = 0.0) -> np.ndarray:
    """K of the window whose top-left corner is (x0, y0) in the full frame."""
    return np.array([[FOCAL_PX, 0, FRAME[0] / 2 - x0], [0, FOCAL_PX, FRAME[1] / 2 - y0], [0, 0, 1.0]])


def _rotation(axis, angle: float) -> np.ndarray:
    r, _ = cv2.Rodrigues(np.asarray(axis, float) * angle)
    return r


def attitude(yaw: float, tilt: float, tilt_azimuth: float, camera_tilt: np.ndarray | None = None) -> np.ndarray:
    """Camera-from-body rotation of a drone with that yaw and tilt seen from an upward camera."""
    body_tilt = _rotation([math.cos(tilt_azimuth), math.sin(tilt_azimuth), 0.0], tilt)
    r = BODY_TO_CAMERA_UP @ body_tilt @ _rotation([0, 0, 1.0], yaw)
    return r if camera_tilt is None else camera_tilt @ r


def place(look: sky.MultirotorLook, k: np.ndarray, u: float, v: float, range_m: float, rotation: np.ndarray):
    """The look's parts in pixels with its centre on pixel (u, v) at range_m (None: behind)."""
    ray = np.linalg.inv(k) @ np.array([u, v, 1.0])
    return sky.project_parts(sky.multirotor_parts(look), rotation, ray / np.linalg.norm(ray) * range_m, k)


def _sample_range(rng: np.random.Generator) -> float:
    lo, hi = RANGE_M
    if rng.random() < 0.6:  # most drones far (small: the hard part)
        return float(rng.uniform(lo, hi))
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _hazed(look: sky.MultirotorLook, sky_bgr: np.ndarray, range_m: float, rng: np.random.Generator,
           conditions: sky.SkyConditions) -> sky.MultirotorLook:
    """Contrast lost to the air between camera and drone: colours drawn towards the sky's."""
    h = rng.uniform(*conditions.haze_range) * range_m / RANGE_M[1]

    def mix(c):
        return tuple(round((1 - h) * a + h * b) for a, b in zip(c, sky_bgr))

    return replace(look, body_bgr=mix(look.body_bgr), arm_bgr=mix(look.arm_bgr), rotor_bgr=mix(look.rotor_bgr))


def render_scene(rng: np.random.Generator, conditions: sky.SkyConditions = sky.TRAIN, width: int = CROP,
                 height: int = CROP, full_frame: bool = False) -> tuple[np.ndarray, list[Label]]:
    """One labelled scene: a width x height window of the ground camera's frame (the whole
    1280x960 frame with full_frame)."""
    if full_frame:
        width, height = FRAME
        x0 = y0 = 0.0
    else:
        x0, y0 = float(rng.integers(0, FRAME[0] - width + 1)), float(rng.integers(0, FRAME[1] - height + 1))
    k = camera_matrix(x0, y0)
    # A window is cut from a whole frame's sky, so that clouds, the sun and the silhouettes of
    # buildings and trees have the sizes the camera really sees (drawn at the window's own
    # scale they were small, and the model took large dark edges for drones).
    xi, yi = int(x0), int(y0)
    img = np.ascontiguousarray(sky.sky_background(rng, FRAME[1], FRAME[0], conditions)[yi:yi + height, xi:xi + width])
    az = rng.uniform(0, 2 * math.pi)
    cam_tilt = _rotation([math.cos(az), math.sin(az), 0.0], math.radians(rng.uniform(0, MAX_CAMERA_TILT_DEG)))
    if rng.random() < conditions.distractor_probability:
        sky.draw_distractors(img, rng)
    labels = []
    n = 0 if rng.random() < EMPTY_PROBABILITY else int(rng.integers(1, MAX_DRONES + 1))
    drawn = []
    for _ in range(n):
        look = sky.random_look(rng)
        for _attempt in range(10):
            r = _sample_range(rng)
            u, v = rng.uniform(-0.1, 1.1) * width, rng.uniform(-0.1, 1.1) * height
            rot = attitude(rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(0, MAX_TILT_DEG)),
                           rng.uniform(0, 2 * math.pi), cam_tilt)
            parts = place(look, k, u, v, r, rot)
            if parts is None:
                continue
            bx0, by0, bx1, by1 = sky.silhouette_box(parts)
            if not full_frame and max(bx1 - bx0, by1 - by0) > 0.9 * min(width, height):
                continue  # bigger than the training window: try further away
            break
        else:
            continue
        drawn.append((r, look, parts, (u, v), (bx0, by0, bx1, by1)))
    for r, look, parts, (u, v), box in sorted(drawn, key=lambda d: -d[0]):  # far ones first
        sky_bgr = img[int(np.clip(v, 0, height - 1)), int(np.clip(u, 0, width - 1))].astype(float)
        hazed = _hazed(look, sky_bgr, r, rng, conditions)
        parts = [(p, c, a) for (p, _, a), (_, c, _) in zip(parts, sky.multirotor_parts(hazed))]
        sky.draw_parts(img, parts)
        lab = _label(box, width, height)
        if lab is not None:
            labels.append(lab)
    img = sky.degrade(img, rng, conditions)
    return img, labels


def _label(box: tuple[float, float, float, float], width: int, height: int) -> Label | None:
    x0, y0, x1, y1 = box
    full = max(x1 - x0, 1e-6) * max(y1 - y0, 1e-6)
    cx0, cy0, cx1, cy1 = max(x0, 0.0), max(y0, 0.0), min(x1, float(width)), min(y1, float(height))
    if cx1 <= cx0 or cy1 <= cy0:
        return None
    visible = (cx1 - cx0) * (cy1 - cy0) / full
    size = max(x1 - x0, y1 - y0)
    if visible < IGNORE_MIN_VISIBLE or size < IGNORE_MIN_PX:
        return None
    return Label(0, (cx0, cy0, cx1 - cx0, cy1 - cy0), ignore=visible < LABEL_MIN_VISIBLE or size < LABEL_MIN_PX)


def write_dataset(out_dir: Path, images: int, seed: int, conditions: sky.SkyConditions = sky.TRAIN,
                  full_frame: bool = False, progress: bool = True) -> Path:
    """Training windows (CROP x CROP) or, with full_frame, whole 1280x960 frames, as COCO."""
    info = {"description": "companion drone-against-sky synthetic scenes", "seed": seed,
            "frame": list(FRAME), "focal_px": FOCAL_PX, "full_frame": full_frame,
            "conditions": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(conditions).items()}}
    return write_coco(out_dir, images, seed, lambda rng: render_scene(rng, conditions, full_frame=full_frame), CLASSES,
                      info, progress)
