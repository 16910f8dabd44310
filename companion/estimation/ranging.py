"""Height above the pad from three sources, and the choice between them.

- similar triangles (the Ghost-YOLOv11n paper's Eqs. 11-14): distance = focal length x known size / pixel size,
  here over the longest known segment between two seen pad features (undistorted pixels), which
  keeps the ratio precise when the pad is small in the image;
- PnP: the pose's own translation;
- the autopilot's downward rangefinder (DISTANCE_SENSOR), when fresh, in range and level enough.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import CameraModel

RANGEFINDER_MAX_AGE_S = 0.3
RANGEFINDER_MAX_TILT_RAD = math.radians(15)
# A rangefinder reading this far from the vision height is seeing something else (grass, a box).
RANGEFINDER_AGREEMENT = 0.15
PNP_MIN_FEATURES = 2


def similar_triangles_distance(focal_px: float, size_m: float, size_px: float) -> float:
    """The Ghost-YOLOv11n paper's Eq. 14: D = F * W / w."""
    if size_px <= 0:
        raise ValueError("pixel size must be > 0")
    return focal_px * size_m / size_px


def longest_known_segment(object_points: np.ndarray, image_points: np.ndarray) -> tuple[int, int]:
    """Indices of the two features furthest apart on the pad (the most precise ratio)."""
    d = np.linalg.norm(object_points[:, None, :2] - object_points[None, :, :2], axis=-1)
    i, j = np.unravel_index(int(np.argmax(d)), d.shape)
    return int(i), int(j)


def camera_height_similar_triangles(camera: CameraModel, object_points: np.ndarray, image_points: np.ndarray,
                                    down_in_camera: np.ndarray) -> float | None:
    """Height of the camera above the pad plane by similar triangles, or None with < 2 features."""
    if len(object_points) < 2:
        return None
    ideal = camera.undistort_points(image_points)
    i, j = longest_known_segment(object_points, ideal)
    size_m = float(np.linalg.norm(object_points[i, :2] - object_points[j, :2]))
    size_px = float(np.linalg.norm(ideal[i] - ideal[j]))
    if size_px < 1.0:
        return None
    depth = similar_triangles_distance(camera.fx, size_m, size_px)
    # The segment's midpoint lies at that depth along its ray; its height is the ray's down part.
    mid = (ideal[i] + ideal[j]) / 2
    ray = np.array([(mid[0] - camera.matrix[0, 2]) / camera.fx, (mid[1] - camera.matrix[1, 2]) / camera.fy, 1.0])
    return float(depth * ray @ down_in_camera)


@dataclass(frozen=True)
class HeightChoice:
    height_m: float
    source: str  # "rangefinder", "pnp" or "similar_triangles"


def rangefinder_level_m(rangefinder_m: float | None, tilt_rad: float) -> float | None:
    """The rangefinder's reading as a height (level distance), or None if there is none or the
    vehicle is tilted too far for it to point at the pad."""
    if rangefinder_m is None or not math.isfinite(rangefinder_m) or tilt_rad >= RANGEFINDER_MAX_TILT_RAD:
        return None
    return rangefinder_m * math.cos(tilt_rad)


def choose_height(pnp_m: float, similar_m: float | None, features: int, rangefinder_m: float | None,
                  tilt_rad: float, forced: str = "auto") -> HeightChoice:
    """The height to use for one measurement, and where it came from."""
    vision = pnp_m if (features >= PNP_MIN_FEATURES or similar_m is None) else similar_m
    vision_source = "pnp" if vision is pnp_m else "similar_triangles"
    if forced == "pnp":
        return HeightChoice(pnp_m, "pnp")
    if forced == "similar_triangles" and similar_m is not None:
        return HeightChoice(similar_m, "similar_triangles")
    level = rangefinder_level_m(rangefinder_m, tilt_rad)
    if level is not None:
        if forced == "rangefinder" or abs(level - vision) <= RANGEFINDER_AGREEMENT * max(vision, 1.0):
            return HeightChoice(level, "rangefinder")
    return HeightChoice(vision, vision_source)
