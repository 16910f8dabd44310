"""The calibrated camera: intrinsics, distortion and the pixel <-> ray maths."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .config import CameraConfig

UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-6)


@dataclass
class CameraModel:
    matrix: np.ndarray  # 3x3
    distortion: np.ndarray  # OpenCV coefficient vector
    width: int
    height: int
    _undistort_maps: tuple | None = field(default=None, repr=False)

    @classmethod
    def from_config(cls, cfg: CameraConfig) -> CameraModel:
        return cls(
            matrix=np.array(cfg.camera_matrix, dtype=np.float64),
            distortion=np.array(cfg.distortion, dtype=np.float64),
            width=cfg.image_size[0],
            height=cfg.image_size[1],
        )

    @property
    def fx(self) -> float:
        return float(self.matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.matrix[1, 1])

    def undistort_points(self, pixels: np.ndarray) -> np.ndarray:
        """Distorted pixel coordinates (N, 2) -> ideal pinhole pixel coordinates (N, 2)."""
        pts = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        # The default 5 iterations leave pixel-size errors near the corners of a strong lens.
        return cv2.undistortPoints(pts, self.matrix, self.distortion, None, None, self.matrix,
                                   UNDISTORT_CRITERIA).reshape(-1, 2)

    def project(self, points: np.ndarray, rvec, tvec) -> np.ndarray:
        """Points (N, 3) in a frame at pose (rvec, tvec) -> distorted pixels (N, 2)."""
        px, _ = cv2.projectPoints(np.asarray(points, np.float64).reshape(-1, 1, 3), np.asarray(rvec, np.float64),
                                  np.asarray(tvec, np.float64), self.matrix, self.distortion)
        return px.reshape(-1, 2)

    def undistort_image(self, image: np.ndarray) -> np.ndarray:
        # Precomputed maps: remap costs a third of cv2.undistort per frame.
        if self._undistort_maps is None:
            self._undistort_maps = cv2.initUndistortRectifyMap(
                self.matrix, self.distortion, None, self.matrix, (self.width, self.height), cv2.CV_16SC2
            )
        return cv2.remap(image, *self._undistort_maps, cv2.INTER_LINEAR)
