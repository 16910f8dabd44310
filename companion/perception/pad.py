"""What every pad detector reports: the pad's pose in the camera frame and how it was seen."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class PadObservation:
    timestamp: float  # capture time of the frame (monotonic s)
    rotation_cam_from_pad: np.ndarray  # 3x3: pad-frame vectors into the camera frame
    translation_cam_m: np.ndarray  # pad origin in the camera frame, metres
    box_px: tuple[float, float, float, float]  # x1, y1, x2, y2 over all seen features (seed 001)
    features_seen: tuple[int, ...]  # e.g. ArUco marker ids
    features_expected: tuple[int, ...]  # features whose projection lies inside the image
    reprojection_error_px: float
    quality: float  # 0..1, how much to trust this pose
    image_points: np.ndarray  # (N, 2) pixels of the seen features (as detected, distorted)
    object_points: np.ndarray  # (N, 3) the same features in the pad frame, metres

    @property
    def range_m(self) -> float:
        return float(np.linalg.norm(self.translation_cam_m))


class PadDetector(Protocol):
    """One interface for every pad sensor: a frame in, at most one pad pose out."""

    def detect(self, image: np.ndarray, timestamp: float, gravity_cam: np.ndarray | None = None) -> PadObservation | None:
        """gravity_cam: the down direction in the camera frame, if known, to resolve pose ambiguity."""
        ...
