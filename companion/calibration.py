"""Camera calibration (Zhang's method, the Ghost-YOLOv11n paper's §3.3) from ChArUco or checkerboard views.

OpenCV 5: CharucoDetector.detectBoard -> CharucoBoard.matchImagePoints -> calibrateCamera.
A calibration is refused (nothing written) when too few views show the board or when its RMS
reprojection error is too large; the camera file it writes is the one missions point at.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import yaml

from .errors import CompanionError

MIN_VIEWS = 8
MIN_CHARUCO_CORNERS = 8
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
# simple: k1, k2 only (the Ghost-YOLOv11n paper's §3.3); standard: k1, k2, p1, p2, k3; full: the rational model.
DISTORTION_FLAGS = {
    "simple": cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3,
    "standard": 0,
    "full": cv2.CALIB_RATIONAL_MODEL,
}


class CalibrationError(CompanionError):
    exit_code = 2


@dataclass(frozen=True)
class BoardSpec:
    kind: Literal["charuco", "checkerboard"]
    squares_x: int  # squares across (checkerboard: squares, so inner corners = squares - 1)
    squares_y: int
    square_m: float
    marker_m: float = 0.0  # ChArUco only
    dictionary: str = "DICT_4X4_50"

    def charuco(self):
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, d)

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def draw(self, px_per_m: float) -> np.ndarray:
        w, h = (int(round(v * px_per_m)) for v in self.size_m)
        if self.kind == "charuco":
            return self.charuco().generateImage((w, h), marginSize=0, borderBits=1)
        img = np.full((h, w), 255, np.uint8)
        s = self.square_m * px_per_m
        for j in range(self.squares_y):
            for i in range(self.squares_x):
                if (i + j) % 2 == 0:
                    img[int(round(j * s)):int(round((j + 1) * s)), int(round(i * s)):int(round((i + 1) * s))] = 0
        return img


@dataclass
class Calibration:
    camera_matrix: np.ndarray
    distortion: np.ndarray
    rms_px: float
    image_size: tuple[int, int]
    views_used: int
    views_total: int
    coverage_hull: np.ndarray  # convex hull of every board point used, pixels

    @property
    def coverage_fraction(self) -> float:
        """Share of the image that the board covered in at least one view (the model is trusted there)."""
        return float(cv2.contourArea(self.coverage_hull.astype(np.float32)) / (self.image_size[0] * self.image_size[1]))

    def to_yaml(self) -> str:
        data = {
            "model": "pinhole",
            "image_size": [int(self.image_size[0]), int(self.image_size[1])],
            "camera_matrix": [[float(v) for v in row] for row in self.camera_matrix],
            "distortion": [float(v) for v in self.distortion.ravel()],
            "rms_reprojection_error_px": round(float(self.rms_px), 4),
        }
        head = f"# Written by `companion calibrate` from {self.views_used} of {self.views_total} views.\n"
        return head + yaml.safe_dump(data, sort_keys=False)


class BoardFinder:
    """Finds the board in one image: (object points, image points) or None."""

    def __init__(self, board: BoardSpec):
        self.board = board
        if board.kind == "charuco":
            self._charuco = board.charuco()
            self._detector = cv2.aruco.CharucoDetector(self._charuco)
        else:
            nx, ny = board.squares_x - 1, board.squares_y - 1
            grid = np.zeros((nx * ny, 3), np.float32)
            grid[:, :2] = np.mgrid[0:nx, 0:ny].T.reshape(-1, 2) * board.square_m
            self._grid = grid
            self._pattern = (nx, ny)

    def find(self, gray: np.ndarray):
        if self.board.kind == "charuco":
            corners, ids, _mc, _mi = self._detector.detectBoard(gray)
            if ids is None or len(ids) < MIN_CHARUCO_CORNERS:
                return None
            obj, img = self._charuco.matchImagePoints(corners, ids)
            return obj.astype(np.float32), img.astype(np.float32)
        ok, corners = cv2.findChessboardCornersSB(gray, self._pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok:
            return None
        return self._grid.copy(), corners.astype(np.float32)


def calibrate_views(images: list[np.ndarray], board: BoardSpec, model: str = "standard", names: list[str] | None = None) -> Calibration:
    finder = BoardFinder(board)
    objs, imgs, size = [], [], None
    for i, image in enumerate(images):
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        this_size = (gray.shape[1], gray.shape[0])
        if size is None:
            size = this_size
        elif this_size != size:
            name = names[i] if names else f"view {i}"
            raise CalibrationError(f"{name}: image size {this_size[0]}x{this_size[1]} differs from the first view's {size[0]}x{size[1]}")
        found = finder.find(gray)
        if found is not None:
            objs.append(found[0])
            imgs.append(found[1])
    if not objs:
        raise CalibrationError(f"no {board.kind} board ({board.squares_x}x{board.squares_y} squares) found in any of the {len(images)} images")
    if len(objs) < MIN_VIEWS:
        raise CalibrationError(f"the board was found in only {len(objs)} of {len(images)} images; at least {MIN_VIEWS} views are needed")
    rms, k, d, _r, _t = cv2.calibrateCamera(objs, imgs, size, None, None, flags=DISTORTION_FLAGS[model])
    hull = cv2.convexHull(np.concatenate([i.reshape(-1, 2) for i in imgs])).reshape(-1, 2)
    return Calibration(k, d.ravel(), float(rms), size, len(objs), len(images), hull)


def load_images(folder: Path) -> tuple[list[np.ndarray], list[str]]:
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: not a folder of images")
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise CalibrationError(f"{folder}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    images, names = [], []
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise CalibrationError(f"{p}: not a readable image")
        images.append(img)
        names.append(str(p))
    return images, names


def check_and_write(cal: Calibration, out: Path, max_rms_px: float) -> None:
    if cal.rms_px > max_rms_px:
        raise CalibrationError(f"calibration refused: RMS reprojection error {cal.rms_px:.3f} px exceeds {max_rms_px} px "
                               "(blurred views, a board that is not flat, or wrong board dimensions?)")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(cal.to_yaml())
