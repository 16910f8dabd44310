"""What every pad detector reports: the pad's pose in the camera frame and how it was seen."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

# A second PnP solution this much worse in reprojection error is simply wrong.
AMBIGUITY_RATIO = 1.5
# Keep a pose only if it reprojects within this many pixels (after the fit).
MAX_REPROJECTION_ERROR_PX = 3.0


@dataclass(frozen=True)
class PadObservation:
    timestamp: float  # capture time of the frame (monotonic s)
    rotation_cam_from_pad: np.ndarray  # 3x3: pad-frame vectors into the camera frame
    translation_cam_m: np.ndarray  # pad origin in the camera frame, metres
    box_px: tuple[float, float, float, float]  # x1, y1, x2, y2 over all seen features (the safety-aware landing paper)
    features_seen: tuple[int, ...]  # e.g. ArUco marker ids
    features_expected: tuple[int, ...]  # features whose projection lies inside the image
    reprojection_error_px: float
    quality: float  # 0..1, how much to trust this pose
    image_points: np.ndarray  # (N, 2) pixels of the seen features (as detected, distorted)
    object_points: np.ndarray  # (N, 3) the same features in the pad frame, metres
    heading_known: bool = True  # False: the pad's yaw is not seen (the pattern pad from high up)
    # Image boxes (x1, y1, x2, y2) of the printed features found (ArUco markers, small patterns):
    # the print that an obstacle detector may take for an object.
    feature_boxes_px: tuple[tuple[float, float, float, float], ...] = ()
    # The rotation's tilt was measured from the image (a full PnP), not taken from the attitude
    # given (a level pose): only then does it tell how the camera is really tilted.
    tilt_from_image: bool = False

    @property
    def range_m(self) -> float:
        return float(np.linalg.norm(self.translation_cam_m))


class PadDetector(Protocol):
    """One interface for every pad sensor: a frame in, at most one pad pose out."""

    def detect(self, image: np.ndarray, timestamp: float, gravity_cam: np.ndarray | None = None,
               height_m: float | None = None) -> PadObservation | None:
        """gravity_cam: the down direction in the camera frame, if known, to resolve pose ambiguity.
        height_m: the camera's height above the pad's plane from another sensor (the rangefinder),
        if known, to tell a whole feature from part of one."""
        ...


def solve_planar_pose(obj: np.ndarray, img: np.ndarray, camera, gravity_cam: np.ndarray | None,
                      max_error_px: float = MAX_REPROJECTION_ERROR_PX):
    """Pose of a flat target from pad-frame points (z = 0) and their distorted pixels:
    (rvec, tvec, reprojection error px), or None. IPPE from 4 points, SQPnP from 3. Planar PnP
    has two mirror solutions when the target is small or seen square on; gravity (the vehicle's
    attitude) picks the one whose pad lies flat below the camera."""
    k, d = camera.matrix, camera.distortion
    flags = cv2.SOLVEPNP_IPPE if len(obj) >= 4 else cv2.SOLVEPNP_SQPNP
    try:
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(np.asarray(obj, np.float64), np.asarray(img, np.float64), k, d, flags=flags)
    except cv2.error:
        return None
    if n == 0:
        return None
    errs = np.asarray(errs).ravel()
    candidates = [(rvecs[i], tvecs[i], float(errs[i])) for i in range(n) if float(np.ravel(tvecs[i])[2]) > 0]
    if len(obj) < 4 and gravity_cam is not None:
        # Three points: add the mirror of the solution about the line of sight (SQPnP returns one).
        candidates += [m for m in (_mirror(c, obj, img, camera) for c in candidates) if m is not None]
    if not candidates:
        return None
    candidates.sort(key=lambda c: c[2])
    best = candidates[0]
    if len(candidates) > 1 and gravity_cam is not None and candidates[1][2] < AMBIGUITY_RATIO * max(best[2], 0.05):
        def flatness(c):
            r, _ = cv2.Rodrigues(c[0])
            return float(r[:, 2] @ gravity_cam)
        best = max(candidates[:2], key=flatness)
    if best[2] > max_error_px:
        return None
    return best


def _mirror(candidate, obj, img, camera):
    """The other planar solution: refine from the pose tilted the other way about the line of sight."""
    rvec, tvec, _ = candidate
    r, _ = cv2.Rodrigues(rvec)
    axis = np.ravel(tvec) / np.linalg.norm(tvec)
    n = r[:, 2]
    # Reflect the pad's normal about the line of sight and rotate the pad to it.
    n2 = 2 * (n @ axis) * axis - n
    rot_axis = np.cross(n, n2)
    s = np.linalg.norm(rot_axis)
    if s < 1e-6:
        return None
    turn, _ = cv2.Rodrigues(rot_axis / s * np.arctan2(s, float(n @ n2)))
    r2 = turn @ r
    rv2, _ = cv2.Rodrigues(r2)
    ok, rv2, tv2 = cv2.solvePnP(np.asarray(obj, np.float64), np.asarray(img, np.float64), camera.matrix, camera.distortion,
                                rv2, np.asarray(tvec, np.float64).copy(), useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok or float(np.ravel(tv2)[2]) <= 0:
        return None
    proj = camera.project(obj, rv2, tv2)
    err = float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=1))))
    return rv2, tv2, err


def solve_level_pose(obj_xy: np.ndarray, img: np.ndarray, camera, gravity_cam: np.ndarray):
    """Pose of a level flat target from its points (pad frame x, y) and their distorted pixels,
    with the down direction known in the camera frame (the vehicle's attitude): only the yaw,
    the offsets and the height are left, a 2-D similarity in the levelled view (closed form,
    Umeyama). Small targets seen from afar leave PnP's tilt nearly free (degrees of error from
    a pixel of noise); the autopilot's attitude is good to a degree. (rvec, tvec, error px) or None."""
    from ..geometry import level_rays, levelling_rotation

    obj_xy = np.asarray(obj_xy, float)[:, :2]
    if len(obj_xy) < 2:
        return None
    lv = level_rays(camera.undistort_points(np.asarray(img, float)), camera.matrix, gravity_cam)
    turn = levelling_rotation(gravity_cam)
    if np.any(lv[:, 2] <= 0):
        return None
    q = lv[:, :2] / lv[:, 2:3]  # = (R p + t_xy) / height, in the level frame
    mp, mq = obj_xy.mean(axis=0), q.mean(axis=0)
    p0, q0 = obj_xy - mp, q - mq
    a = float(np.sum(p0 * q0))
    b = float(np.sum(p0[:, 0] * q0[:, 1] - p0[:, 1] * q0[:, 0]))
    spread = float(np.sum(p0 ** 2))
    if spread <= 0:
        return None
    yaw = np.arctan2(b, a)
    scale = np.hypot(a, b) / spread
    c, s = np.cos(yaw), np.sin(yaw)
    rot, tvec = pose_from_level_similarity(yaw, scale, mq - scale * np.array([[c, -s], [s, c]]) @ mp, turn)
    rvec, _ = cv2.Rodrigues(rot)
    obj = np.column_stack([obj_xy, np.zeros(len(obj_xy))])
    err = float(np.sqrt(np.mean(np.sum((camera.project(obj, rvec, tvec) - img) ** 2, axis=1))))
    return rvec, tvec.reshape(3, 1), err


def pose_from_level_similarity(yaw: float, scale: float, shift: np.ndarray, turn: np.ndarray):
    """The pose of a level flat target whose points p (pad frame x, y) a level camera sees at
    q = scale R(yaw) p + shift (normalised coordinates): (rotation, translation) in the camera
    frame; turn: the camera -> level rotation (geometry.levelling_rotation)."""
    height = 1.0 / scale
    c, s = np.cos(yaw), np.sin(yaw)
    r_level = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t_level = np.array([*(np.asarray(shift, float) * height), height])
    return turn.T @ r_level, turn.T @ t_level
