"""Pad following: the pad's pose carried on by the image motion of its print where no detector
can see it whole (the last half metre: the camera, ahead of the vehicle's centre, loses the
centre marker there).

Seen by a level camera, a level plane moves between two frames by a similarity: a scale (the
height's change), a turn (the yaw's) and a shift (the travel). The autopilot's attitude at each
frame's capture time turns the view level, so only those four numbers are left to fit, which a
few corners of the print fix (the last decimetres show only a few: the print is flat black and
white). From the last detection on, each frame's corners are tracked into the next (Lucas-Kanade,
checked forward and backward), the similarity is fitted (RANSAC), and the pad's pose in the level
view is carried through it. The height comes out of it too, as the print grows in the image: no
rangefinder, and not the autopilot's height (PX4 SIH: 0.3-0.6 m off).

Without it the landing flies the last half metre on the autopilot's position alone, which
wanders from the truth by its velocity error (PX4 SIH: 0.1-0.3 m/s, 5-15 cm in the blind).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..camera import CameraModel
from ..geometry import level_rays, levelling_rotation
from .pad import PadObservation, pose_from_level_similarity

WORKING_WIDTH_PX = 640  # frames are tracked at this width (full resolution buys no accuracy here)
MAX_CORNERS = 250
CORNER_QUALITY = 0.001  # of the strongest corner: the print's edges outshine the ground's texture
CORNER_SPACING_PX = 8  # working scale
LK_WINDOW_PX = 21
LK_LEVELS = 3
FORWARD_BACKWARD_MAX_PX = 1.0  # working scale: a corner that does not track back here is lost
RANSAC_THRESHOLD_PX = 2.0  # full-resolution pixels
MIN_INLIERS = 8  # a similarity needs two points; eight agreeing is no accident
MIN_INLIER_SHARE = 0.5  # the vehicle's shadow moves with it, not with the print
MIN_CAMERA_HEIGHT_M = 0.05  # closer than this the pose is not believed (the camera is on the ground)
MAX_HEIGHT_RATIO_PER_FRAME = 1.35  # between two frames the height changes by less than this factor
MAX_SHIFT_PER_FRAME_M = 0.15  # and the pad moves in the level view by less than this
# A followed pose drifts as errors add up frame by frame: its quality falls with the frames
# since the last detection (the measurement's sigma is divided by it), from the detection's own
# or this, whichever is lower.
QUALITY_FIRST = 0.6
QUALITY_LOSS_PER_FRAME = 0.02
QUALITY_MIN = 0.2


@dataclass
class _Reference:
    grey: np.ndarray  # working scale
    down_cam: np.ndarray  # gravity in the camera frame at its capture time
    obs: PadObservation  # the last pose (detected or followed)
    detected_t: float  # capture time of the last detection
    frames: int  # frames followed since it
    quality: float  # the followed poses' at the start of the chain (no better than the detection's)
    # (N, 1, 2) float32, working scale; found only when the next frame is to be followed (most
    # detected frames are followed by another detection, and corners cost a few ms a frame)
    corners: np.ndarray | None = None


class PadFollower:
    """Carries the last detection's pose on through the frames with no detection."""

    def __init__(self, camera: CameraModel, below_m: float, max_s: float):
        """below_m: follow only from a detection with the camera this low over the pad (m); max_s:
        for at most this long after it (s)."""
        self.camera = camera
        self.below_m = below_m
        self.max_s = max_s
        self.scale = min(1.0, WORKING_WIDTH_PX / camera.width)
        self.size = (int(round(camera.width * self.scale)), int(round(camera.height * self.scale)))
        self._ref: _Reference | None = None
        self.followed = 0
        self.lost = 0

    def detected(self, image: np.ndarray, obs: PadObservation, down_cam: np.ndarray | None) -> None:
        """A detection: the start of a new chain (if low enough to be followed)."""
        low = obs.translation_cam_m[2] <= self.below_m
        quality = min(QUALITY_FIRST, obs.quality)
        self._ref = self._reference(self._grey(image), down_cam, obs, obs.timestamp, 0, quality) if low else None

    def follow(self, image: np.ndarray, stamp: float, down_cam: np.ndarray | None) -> PadObservation | None:
        """A frame with no detection: the pad's pose in it, carried from the last one, or None."""
        ref = self._ref
        if ref is None or down_cam is None or stamp - ref.detected_t > self.max_s or stamp <= ref.obs.timestamp:
            return None
        if ref.corners is None:
            ref.corners = cv2.goodFeaturesToTrack(ref.grey, MAX_CORNERS, CORNER_QUALITY, CORNER_SPACING_PX, blockSize=7)
            if ref.corners is None or len(ref.corners) < MIN_INLIERS:
                self._ref = None  # too little texture to follow from
                return None
            ref.corners = ref.corners.astype(np.float32)
        grey = self._grey(image)
        pose = self._carry(ref, grey, down_cam)
        if pose is None:
            self._ref = None  # the chain is broken: nothing is followed until the next detection
            self.lost += 1
            return None
        frames = ref.frames + 1
        quality = max(QUALITY_MIN, ref.quality - QUALITY_LOSS_PER_FRAME * frames)
        obs = replace(ref.obs, timestamp=stamp, rotation_cam_from_pad=pose[0], translation_cam_m=pose[1],
                      features_seen=(), reprojection_error_px=0.0, quality=quality, feature_boxes_px=(),
                      tilt_from_image=False)
        self._ref = self._reference(grey, down_cam, obs, ref.detected_t, frames, ref.quality)
        self.followed += 1
        return obs

    # ------------------------------------------------------------------ the chain

    def _grey(self, image: np.ndarray) -> np.ndarray:
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        return cv2.resize(grey, self.size, interpolation=cv2.INTER_AREA) if self.scale < 1.0 else grey

    def _reference(self, grey, down_cam, obs: PadObservation, detected_t: float, frames: int,
                   quality: float) -> _Reference | None:
        """The frame as the next one's reference."""
        if down_cam is None:
            return None
        return _Reference(grey, np.asarray(down_cam, float), obs, detected_t, frames, quality)

    def _level(self, working_px: np.ndarray, down_cam: np.ndarray) -> np.ndarray:
        """Working-scale pixels -> where a level camera at the same place sees them: (x, y) / z."""
        rays = level_rays(self.camera.undistort_points(working_px.reshape(-1, 2) / self.scale), self.camera.matrix, down_cam)
        return rays[:, :2] / rays[:, 2:3]

    def _carry(self, ref: _Reference, grey: np.ndarray, down_cam: np.ndarray):
        """(rotation, translation) of the pad in the new frame's camera, or None."""
        lk = {"winSize": (LK_WINDOW_PX, LK_WINDOW_PX), "maxLevel": LK_LEVELS}
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(ref.grey, grey, ref.corners, None, **lk)
        back, st_back, _ = cv2.calcOpticalFlowPyrLK(grey, ref.grey, nxt, None, **lk)
        fb = np.linalg.norm((back - ref.corners).reshape(-1, 2), axis=1)
        ok = (st.ravel() == 1) & (st_back.ravel() == 1) & (fb < FORWARD_BACKWARD_MAX_PX)
        if ok.sum() < MIN_INLIERS:
            return None
        a = self._level(ref.corners.reshape(-1, 2)[ok], ref.down_cam)
        b = self._level(nxt.reshape(-1, 2)[ok], down_cam)
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            return None
        # Level view to level view: b = s R a + t, the plane's motion (scale, turn, shift).
        m, inliers = cv2.estimateAffinePartial2D(a, b, method=cv2.RANSAC, ransacReprojThreshold=RANSAC_THRESHOLD_PX / self.camera.fx)
        if m is None or inliers.sum() < max(MIN_INLIERS, MIN_INLIER_SHARE * ok.sum()):
            return None
        # The pad in the reference's level view: q = (R_pad p + t_xy) / height, a similarity too.
        turn_ref = levelling_rotation(ref.down_cam)
        r_level = turn_ref @ np.asarray(ref.obs.rotation_cam_from_pad, float)
        t_level = turn_ref @ np.asarray(ref.obs.translation_cam_m, float).ravel()
        if t_level[2] <= 0:
            return None
        pad = np.zeros((2, 3))
        pad[:, :2] = r_level[:2, :2] / t_level[2]
        pad[:, 2] = t_level[:2] / t_level[2]
        carried = m[:, :2] @ pad
        carried[:, 2] += m[:, 2]
        scale = max(float(np.sqrt(abs(np.linalg.det(carried[:, :2])))), 1e-9)
        height = 1.0 / scale
        yaw = float(np.arctan2(carried[1, 0] - carried[0, 1], carried[0, 0] + carried[1, 1]))
        ratio = height / t_level[2]
        if (height < MIN_CAMERA_HEIGHT_M or not 1 / MAX_HEIGHT_RATIO_PER_FRAME < ratio < MAX_HEIGHT_RATIO_PER_FRAME
                or np.linalg.norm(carried[:, 2] * height - t_level[:2]) > MAX_SHIFT_PER_FRAME_M):
            return None
        return pose_from_level_similarity(yaw, scale, carried[:, 2], levelling_rotation(down_cam))
