"""ArUco pad detector (the safety-aware landing paper's §III.C, extended to a full pose).

Every visible corner of every pad marker goes into one planar PnP (IPPE), so the pose holds
with anything from one marker to all of them. The pad box is the min/max of all corners, the
paper's equations. With a single marker, planar PnP has two mirror solutions; gravity (from the
vehicle's attitude) picks the one whose pad lies flat below the camera.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..camera import CameraModel
from ..pads import ArucoPadGeometry
from .pad import PadObservation, solve_planar_pose

EXPECTED_MARGIN_PX = 4.0


class ArucoPadDetector:
    def __init__(self, pad: ArucoPadGeometry, camera: CameraModel):
        self.pad = pad
        self.camera = camera
        params = cv2.aruco.DetectorParameters()
        # Sub-pixel corners cost almost nothing and steady the pose (see notes).
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(pad.dictionary, params)
        self._marker_centres = np.array([[m.x_m, m.y_m, 0.0] for m in pad.markers])
        self._marker_half = np.array([m.size_m / 2 for m in pad.markers])

    def detect_markers(self, image: np.ndarray) -> dict[int, np.ndarray]:
        """Pad markers in the image: id -> (4, 2) corner pixels, ArUco order."""
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners, ids, _rejected = self._detector.detectMarkers(gray)
        found: dict[int, np.ndarray] = {}
        if ids is None:
            return found
        wanted = self.pad.ids
        for c, i in zip(corners, ids.ravel()):
            i = int(i)
            if i in wanted and i not in found:
                found[i] = c.reshape(4, 2).astype(np.float64)
        return found

    def detect(self, image: np.ndarray, timestamp: float, gravity_cam: np.ndarray | None = None,
               height_m: float | None = None) -> PadObservation | None:
        markers = self.detect_markers(image)
        if not markers:
            return None
        ids = sorted(markers)
        obj = np.concatenate([self.pad.corner_points(i) for i in ids])
        img = np.concatenate([markers[i] for i in ids])
        pose = solve_planar_pose(obj, img, self.camera, gravity_cam)
        if pose is None:
            return None
        rvec, tvec, err = pose
        rot, _ = cv2.Rodrigues(rvec)
        n_corners = len(ids) * 4
        quality = min(1.0, n_corners / 8.0) * float(np.exp(-err / 1.5))
        return PadObservation(
            timestamp=timestamp,
            rotation_cam_from_pad=rot,
            translation_cam_m=tvec.reshape(3),
            box_px=(float(img[:, 0].min()), float(img[:, 1].min()), float(img[:, 0].max()), float(img[:, 1].max())),
            features_seen=tuple(ids),
            features_expected=self._expected(rvec, tvec),
            reprojection_error_px=err,
            quality=quality,
            image_points=img,
            object_points=obj,
            feature_boxes_px=tuple((float(c[:, 0].min()), float(c[:, 1].min()), float(c[:, 0].max()), float(c[:, 1].max()))
                                   for c in (markers[i] for i in ids)),
            tilt_from_image=True,
        )

    def _expected(self, rvec, tvec) -> tuple[int, ...]:
        """Markers whose whole outline would project inside the image, given this pose."""
        k, d = self.camera.matrix, self.camera.distortion
        pts = []
        for c, h in zip(self._marker_centres, self._marker_half):
            pts.extend([c + [h, h, 0], c + [h, -h, 0], c + [-h, h, 0], c + [-h, -h, 0]])
        proj, _ = cv2.projectPoints(np.array(pts), rvec, tvec, k, d)
        proj = proj.reshape(-1, 4, 2)
        w, h = self.camera.width, self.camera.height
        m = EXPECTED_MARGIN_PX
        inside = np.all((proj[..., 0] > m) & (proj[..., 0] < w - m) & (proj[..., 1] > m) & (proj[..., 1] < h - m), axis=1)
        return tuple(int(mk.id) for mk, ok in zip(self.pad.markers, inside) if ok)
