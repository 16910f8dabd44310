"""`companion calibrate` on rendered views of a known simulated camera."""

import subprocess
import sys

import cv2
import numpy as np
import pytest

from companion.calibration import BoardSpec, CalibrationError, calibrate_views
from companion.camera import CameraModel
from companion.config import CameraConfig, load_camera
from sitl.render import LensDistortion, render_planar_target

from .conftest import REPO

TRUE = CameraConfig(image_size=(960, 720), camera_matrix=((820.0, 0, 486.0), (0, 818.0, 355.0), (0, 0, 1)),
                    distortion=(-0.21, 0.06, 0.0, 0.0, 0.0))
PX_PER_M = 4000.0


def views(board: BoardSpec, n: int, seed: int = 0):
    cam = CameraModel.from_config(TRUE)
    lens = LensDistortion(cam)
    tex = board.draw(PX_PER_M)
    tex = cv2.copyMakeBorder(tex, 80, 80, 80, 80, cv2.BORDER_CONSTANT, value=255)  # white margin, as printed
    w, h = board.size_m
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        dist = rng.uniform(0.35, 0.6)
        angles = rng.uniform(-0.5, 0.5, 3) * np.array([1, 1, 0.6])
        r, _ = cv2.Rodrigues(angles)
        centre = np.array([(w + 160 / PX_PER_M) / 2, (h + 160 / PX_PER_M) / 2, 0.0])
        shift = rng.uniform(-0.16, 0.16, 2) * dist / 0.5
        t = np.array([shift[0], shift[1], dist]) - r @ centre
        img = render_planar_target(cam, lens, tex, PX_PER_M, angles, t)
        noise = rng.normal(0, 1.5, img.shape)
        out.append(np.clip(img + noise, 0, 255).astype(np.uint8))
    return out


def distortion_difference_px(cal) -> float:
    """RMS, over the part of the image the views covered, of the difference between the pixel
    displacement that the true lens distortion causes and the one the recovered model predicts
    (each through its own focal length; a principal-point or focal error is not counted here)."""
    cam = CameraModel.from_config(TRUE)
    u, v = np.meshgrid(np.linspace(0, 960, 49), np.linspace(0, 720, 37))
    grid = np.stack([u.ravel(), v.ravel()], 1)
    hull = cal.coverage_hull.astype(np.float32).reshape(-1, 1, 2)
    inside = grid[[cv2.pointPolygonTest(hull, (float(x), float(y)), False) > 0 for x, y in grid]]
    rays = cv2.undistortPoints(inside.reshape(-1, 1, 2), cam.matrix, cam.distortion).reshape(-1, 2)
    pts = np.column_stack([rays, np.ones(len(rays))])
    unit = np.eye(3)

    def displacement(d, f):
        distorted, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), unit, np.asarray(d, float))
        return (distorted.reshape(-1, 2) - rays) * f

    true_d = displacement(cam.distortion, np.array([cam.fx, cam.fy]))
    got_d = displacement(cal.distortion, np.array([cal.camera_matrix[0, 0], cal.camera_matrix[1, 1]]))
    return float(np.sqrt(np.mean(np.sum((true_d - got_d) ** 2, axis=-1))))


@pytest.mark.parametrize("board", [BoardSpec("charuco", 9, 6, 0.04, 0.03), BoardSpec("checkerboard", 10, 7, 0.035)])
def test_recovers_a_known_camera(board):
    cal = calibrate_views(views(board, 20), board)
    k = cal.camera_matrix
    assert cal.views_used >= 10 and cal.coverage_fraction > 0.6
    assert abs(k[0, 0] / 820.0 - 1) < 0.01 and abs(k[1, 1] / 818.0 - 1) < 0.01
    assert cal.rms_px < 0.6
    # The recovered lens model agrees with the true one to within the reprojection error.
    assert distortion_difference_px(cal) <= cal.rms_px


def test_simple_model_has_only_k1_k2():
    board = BoardSpec("charuco", 7, 5, 0.03, 0.022)
    cal = calibrate_views(views(board, 12, seed=2), board, model="simple")
    assert np.allclose(cal.distortion[2:5], 0.0)
    assert abs(cal.distortion[0] + 0.21) < 0.03


def test_too_few_views_and_no_board_are_clear_errors():
    board = BoardSpec("charuco", 7, 5, 0.03, 0.022)
    with pytest.raises(CalibrationError, match=r"found in only 3 of 3 images; at least 8"):
        calibrate_views(views(board, 3), board)
    blank = [np.full((720, 960), 128, np.uint8)] * 10
    with pytest.raises(CalibrationError, match="no charuco board"):
        calibrate_views(blank, board)


def test_calibrate_command_writes_a_camera_file_missions_can_use(tmp_path):
    board = BoardSpec("charuco", 7, 5, 0.03, 0.022)
    folder = tmp_path / "views"
    folder.mkdir()
    for i, img in enumerate(views(board, 12, seed=5)):
        cv2.imwrite(str(folder / f"v{i:02d}.png"), img)
    out = tmp_path / "camera.yaml"
    args = [sys.executable, "-m", "companion", "calibrate", "--images", str(folder), "--board", "charuco",
            "--squares", "7x5", "--square-mm", "30", "--marker-mm", "22", "--out", str(out)]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    cam = load_camera(out)
    assert abs(cam.camera_matrix[0][0] / 820 - 1) < 0.01 and cam.rms_reprojection_error_px < 0.6
    # A too strict limit refuses the calibration and writes nothing.
    out2 = tmp_path / "refused.yaml"
    proc = subprocess.run(args[:-1] + [str(out2), "--max-rms", "0.001"], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 2 and "calibration refused" in proc.stderr and not out2.exists()
    # An empty folder is a one-line error.
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = subprocess.run(args[:5] + [str(empty)] + args[6:], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2 and "no images" in proc.stderr
