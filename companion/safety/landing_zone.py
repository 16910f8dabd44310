"""The class-agnostic landing-zone check: what stands above the ground or moves on it, near the pad.

No model and no classes: the geometry of the descent is known. Between the newest frame and an
older one, every point of the flat ground moves by one homography, the ground plane's; a point
that stands above the ground moves differently, by a parallax that grows with its height and with
the camera's travel; a point that moves moves off both. Heights are judged against the frame of
the last second with the most camera travel, motion against the frame 0.1 s before (over which a
walker moves a few pixels). For each pair:

1. corners of the newest frame are tracked (pyramidal Lucas-Kanade, forward and back) into the
   older one, first warped onto it by the ground mapping that the two poses predict;
2. the ground plane's homography is fitted to them (RANSAC): most of the view is ground, and the
   fit absorbs the pose's own error, which the pose-predicted mapping alone would turn into
   false parallax;
3. each corner's residual off that homography is explained by a height along the parallax curve
   that the two camera poses give it (a static point at h metres), or, where no height explains
   it, as motion;
4. corners that stand at least `min_height_m` (and several sigma of the tracking noise) above the
   ground, or move, are grouped on the ground into footprints: "object 1.7 m tall", "something
   moving".

Flat things give no parallax: grass, gravel, the printed pad, shadows. Lighting changes and soft
cloud shadows are removed by tracking on a high-passed, contrast-normalised image. The vehicle's
own shadow moves, but as only a shadow of the vehicle can: it keeps its size and lies at the point
under the vehicle plus a fixed multiple of the vehicle's height (the sun is at infinity), so a
group that moves so is set aside. The footprints go to the safety monitor's tracks and its
overlap test, like the class detector's boxes.

Literature: plane + parallax (Irani and Anandan; Sawhney), and ground-plane obstacle detection
by homography residuals for landing-site selection.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import CameraModel
from ..config import CameraMount, LandingZoneConfig
from ..estimation.ground import GroundProjector
from ..estimation.obstacle_tracks import GroundFootprint

HIGHPASS_BOX_PX = 21  # at the working scale: removes light that varies over more than ~20 px
HIGHPASS_GAIN = 3.0  # contrast-normalised texture -> 8-bit grey around 128
CORNER_QUALITY = 0.01  # of the strongest corner's (OpenCV's goodFeaturesToTrack)
CORNER_MIN_DISTANCE_PX = 6  # working scale
LK_WINDOW_PX = (11, 11)
# Pyramid levels, for either pair: fine texture (gravel, brick) high-passed has a narrow basin; at
# full scale an offset of a pixel or two (the pose's error) already locks onto a neighbouring stone.
LK_LEVELS = 3
# The older frame is pre-warped by the pose; what is left to track is height, the pose's error and
# motion. Lucas-Kanade on this pyramid follows about this far (working pixels).
LK_REACH_PX = 45.0
MAP_GRID = (33, 19)  # points of the pose-predicted ground mapping, interpolated between
LK_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 10, 0.03)
FORWARD_BACKWARD_MAX_PX = 0.7  # working scale
RANSAC_THRESHOLD_PX = 2.5  # full-resolution ideal pixels
MIN_RANSAC_INLIERS = 25
MIN_INLIER_SHARE = 0.5
# The fitted ground homography may differ from the pose's prediction by the pose's error; more
# than this (full-resolution pixels, median over the view) means the pose or the fit is wrong.
MAX_POSE_DISAGREEMENT_PX = 40.0
TRACKING_SIGMA_PX = 0.8  # full-resolution ideal pixels: LK noise plus the ground fit's residual, at best
GROUND_SCATTER_TO_SIGMA = 1.5  # the median distance of the ground's corners off the fit -> a sigma
FB_MISS_TO_SIGMA = 2.0  # a corner's forward-backward miss -> its own sigma
HEIGHT_SIGMAS = 3.0  # standing: its parallax is this many of its sigmas
MOTION_SIGMAS = 5.0  # moving: its residual is this many of its sigmas off every static height
MIN_MOTION_PX = 4.0  # full-resolution pixels
MIN_MOTION_M = 0.08  # on the ground, between the two frames: less is tracking noise near the ground
MIN_PARALLAX_M = 0.025  # a standing corner's shift off the ground, on the ground (wind-blown grass shifts less)
MIN_HEIGHT_SENSITIVITY_PX_M = 1.0  # less parallax than this per metre of height: no height from it
HEIGHT_GRID_STEP_M = 0.1
MAX_STATIC_HEIGHT_M = 4.0  # a static point is at most this high (people, cars, vans, stacked boxes)
MOVING_HEIGHT_M = 2.0  # a moving corner is taken to be anywhere from the ground up to this (a person)
MIN_DEPTH_LEFT_M = 0.5  # heights this close to the camera are not searched
GROUP_RADIUS_M = 0.5  # corners chained this close (on the ground) are one thing
FOOTPRINT_PAD_M = 0.15  # a group's outline, grown by this: its corners are inside the object
OWN_SHADOW_TOLERANCE_PX = 4.0  # how far (full-resolution pixels) a shadow's place may stray from the prediction
OWN_SHADOW_POSE_TOLERANCE_M = 0.03  # and by the error of the vehicle's own travel between the frames
OWN_SHADOW_MAX_SIZE_M = 2.0
OWN_SHADOW_MAX_Q = 3.7  # the shadow's offset per metre of height, for a sun 15 deg up
OWN_SHADOW_RADIUS_M = 0.6  # a piece of the vehicle's shadow lies this close to its centre
OWN_SHADOW_MIN_CLIMB_M = 0.05  # less height change than this: the shadow moves with the vehicle alone
OWN_SHADOW_HISTORY_S = (0.3, 0.7)  # what was off the ground this long ago is compared with
OWN_SHADOW_PAIR_TOLERANCE_M = 0.01  # within one pair (0.1 s), the vehicle's travel is known this well
MIN_BASELINE_M = 0.05  # camera travel below which two frames say nothing about height


@dataclass(frozen=True)
class ZoneFinding:
    """Something in the landing zone: its footprint (north/east), what it is and how tall."""

    footprint: GroundFootprint
    kind: str  # "standing" or "moving"
    height_m: float | None
    corners: int


@dataclass(frozen=True)
class ZoneLook:
    """One frame's landing-zone check."""

    t: float
    judged: bool  # False: no usable pair of frames (no older frame, a bad fit, no zone in view)
    findings: tuple[ZoneFinding, ...] = ()
    heights_judged: bool = False  # enough camera travel to tell standing structure from ground
    corners: int = 0
    baseline_m: float = 0.0
    why: str = ""


@dataclass
class _Keyframe:
    t: float
    grey: np.ndarray  # high-passed, working scale
    r_nc: np.ndarray  # camera -> NED
    centre: np.ndarray  # camera centre, NED
    vehicle_ne: np.ndarray
    ground_down_m: float


class LandingZoneCheck:
    def __init__(self, camera: CameraModel, mount: CameraMount, cfg: LandingZoneConfig):
        self.camera = camera
        self.cfg = cfg
        self.projector = GroundProjector(camera, mount)
        self.scale = min(1.0, cfg.working_width_px / camera.width)
        self.size = (int(round(camera.width * self.scale)), int(round(camera.height * self.scale)))
        self._k = camera.matrix
        self._k_inv = np.linalg.inv(camera.matrix)
        self.frames: deque[_Keyframe] = deque()
        # The ground mapping's grid, in ideal full-resolution pixels (the same for every pair).
        gx, gy = np.meshgrid(np.linspace(0, self.size[0] - 1, MAP_GRID[0]), np.linspace(0, self.size[1] - 1, MAP_GRID[1]))
        self._grid_ideal = camera.undistort_points(np.column_stack([gx.ravel(), gy.ravel()]) / self.scale)
        self._off_ground: deque = deque()  # (t, centre, vehicle north/east, height) of recent findings

    # ------------------------------------------------------------------ one frame

    def look(self, image: np.ndarray, t: float, pose, ground_down_m: float, zone_ne: np.ndarray,
             pad_ne: np.ndarray | None = None, pad_velocity_ne=None) -> ZoneLook:
        """image: the frame (BGR or grey); pose: the vehicle's pose at its capture time; ground_down_m:
        the ground's local down coordinate; zone_ne: the polygon (N, 2) to judge (the pad, its margin
        and the ring watched around it); pad_ne: the pad's own outline where it moves (its print is
        then not ground), else None; pad_velocity_ne: how fast it moves (m/s): what it covered in
        the older frame of a pair is not ground either."""
        r_nc, centre = self.projector.camera_in_ned(pose)
        kf = _Keyframe(t, self._highpass(image), r_nc, centre, np.asarray(pose.position_ned[:2], float), ground_down_m)
        far, near = self._partner(kf), self._previous(kf)
        self.frames.append(kf)
        while self.frames and t - self.frames[0].t > self.cfg.max_pair_age_s + 0.2:
            self.frames.popleft()
        if far is None and near is None:
            return ZoneLook(t, False, why="no older frame yet")
        # Heights from the pair with the most camera travel; motion from the newest pair, over which a
        # walking person moves a few pixels (further, Lucas-Kanade follows the ground around a small
        # figure instead of the figure).
        pairs = [(far or near, True, far is None or far is near)]
        if far is not None and near is not None and near is not far:
            pairs.append((near, False, True))
        baseline = float(np.linalg.norm(kf.centre - pairs[0][0].centre))
        zone_px = self._zone_in_image(zone_ne, kf)
        if zone_px is None:
            return ZoneLook(t, False, baseline_m=baseline, why="zone not in view")
        pts = self._corners(kf.grey)
        if len(pts) < MIN_RANSAC_INLIERS:
            return ZoneLook(t, False, baseline_m=baseline, why="too little texture")
        a_ideal = self.camera.undistort_points(pts / self.scale)
        ground_a = self._ray_points(a_ideal, kf, np.zeros(len(pts)))
        in_zone_now = self.inside(ground_a[:, :2], zone_ne)
        findings, why, heights_judged, corners = [], "", False, 0
        for old, heights, motion in pairs:
            # A moving pad's print is no ground: left out of the ground's fit too (seen large from
            # low down, its corners can outnumber the ground's and the fit follow the print).
            ground = ~self._swept_by_pad(ground_a[:, :2], pad_ne, pad_velocity_ne, t - old.t)
            in_zone = in_zone_now & ground
            # Over the newest pair only the zone's corners are tracked (motion matters only there).
            use = ground if heights or len(pairs) == 1 else in_zone
            if use.sum() < MIN_RANSAC_INLIERS:
                use = ground
            if use.sum() < MIN_RANSAC_INLIERS:
                why = why or "too little ground texture beside the moving pad"
                continue
            pair = self._residuals(kf, old, pts[use], a_ideal[use], ground_a[use])
            if isinstance(pair, str):
                why = why or pair
                continue
            ok, predicted_b, residual, b_ideal, sigma = pair
            corners = max(corners, int(ok.sum()))
            travel = float(np.linalg.norm(kf.centre - old.centre))
            heights = heights and travel >= self.cfg.min_baseline_m
            heights_judged |= heights
            z = in_zone[use][ok]
            findings += self._findings(kf, old, travel, a_ideal[use][ok][z], predicted_b[z], residual[z], b_ideal[z],
                                       sigma[z], heights, motion)
        if not corners:
            return ZoneLook(t, False, baseline_m=baseline, why=why)
        return ZoneLook(t, True, tuple(findings), heights_judged, corners, baseline)

    def _swept_by_pad(self, points_ne: np.ndarray, pad_ne, pad_velocity_ne, age_s: float) -> np.ndarray:
        """Which points a moving pad covers now or covered age_s ago (none where it does not move)."""
        if pad_ne is None:
            return np.zeros(len(points_ne), bool)
        outline = np.asarray(pad_ne, float)
        if pad_velocity_ne is not None and np.all(np.isfinite(pad_velocity_ne)):
            then = outline - np.asarray(pad_velocity_ne, float)[:2] * age_s
            outline = cv2.convexHull(np.vstack([outline, then]).astype(np.float32)).reshape(-1, 2).astype(float)
        return self.inside(points_ne, outline)

    def _residuals(self, kf: _Keyframe, old: _Keyframe, pts, a_ideal, ground_a):
        """Track the corners into the older frame and fit the ground: (tracked, the pose's ground
        prediction, the residual off the fitted ground, where seen) in ideal pixels; or why not."""
        b, ok, fb = self._track(kf, old, pts)
        if ok.sum() < MIN_RANSAC_INLIERS:
            return "tracking lost"
        b_ideal = self.camera.undistort_points(b[ok] / self.scale)
        predicted_b = self._ideal_in(ground_a[ok], old)
        h_fit, inliers = cv2.findHomography(a_ideal[ok], b_ideal, cv2.RANSAC, RANSAC_THRESHOLD_PX)
        if h_fit is None or inliers.sum() < max(MIN_RANSAC_INLIERS, MIN_INLIER_SHARE * ok.sum()):
            return "no ground plane fit"
        fitted_b = cv2.perspectiveTransform(a_ideal[ok].reshape(-1, 1, 2), h_fit).reshape(-1, 2)
        if float(np.median(np.linalg.norm(fitted_b - predicted_b, axis=1))) > MAX_POSE_DISAGREEMENT_PX:
            return "pose and ground fit disagree"
        # The pose's error moves the whole ground; the fit has it. What is left is height or motion,
        # measured against each corner's noise: the ground's own scatter off the fit in this pair
        # (blurred texture close up tracks worse), or the corner's forward-backward miss.
        residual = b_ideal - fitted_b
        scatter = float(np.median(np.linalg.norm(residual[inliers.ravel() > 0], axis=1)))
        sigma = np.maximum(np.maximum(TRACKING_SIGMA_PX, GROUND_SCATTER_TO_SIGMA * scatter), FB_MISS_TO_SIGMA * fb[ok])
        return ok, predicted_b, residual, b_ideal, sigma

    # ------------------------------------------------------------------ heights and motion

    def _findings(self, kf: _Keyframe, old: _Keyframe, baseline: float, a_ideal, predicted_b, residual, b_ideal, sigma,
                  heights_judged: bool, motion_judged: bool) -> list[ZoneFinding]:
        if len(a_ideal) == 0:
            return []
        depth = kf.ground_down_m - kf.centre[2]
        # The grid always reaches the ground: a camera (by its estimate) under MIN_DEPTH_LEFT_M over
        # the ground has no height left to search, but motion is still judged against the ground.
        top = max(0.0, min(MAX_STATIC_HEIGHT_M, depth - MIN_DEPTH_LEFT_M))
        heights = np.arange(-self.cfg.min_height_m, top + 1e-9, HEIGHT_GRID_STEP_M)
        # Where each corner would appear in the older frame if it stood at each height, less where
        # it would as ground: each corner's parallax curve (n, H, 2). Along a ray from the newer
        # camera, the older camera sees a + lambda * b, lambda growing linearly as the height drops.
        rays = (np.column_stack([a_ideal, np.ones(len(a_ideal))]) @ self._k_inv.T) @ kf.r_nc.T
        lam = (kf.ground_down_m - heights[None, :] - kf.centre[2]) / np.maximum(rays[:, 2:3], 1e-3)
        # In the older camera's pixels, x = K (a + lambda b), one (n, H) plane per coordinate: the
        # projection is linear in lambda, so K is applied to a and b once, not at every height.
        a = ((kf.centre - old.centre) @ old.r_nc) @ self._k.T
        b = (rays @ old.r_nc) @ self._k.T
        cam_z = a[2] + lam * b[:, 2:3]
        with np.errstate(invalid="ignore", divide="ignore"):
            curve_x = (a[0] + lam * b[:, 0:1]) / cam_z - predicted_b[:, 0:1]
            curve_y = (a[1] + lam * b[:, 1:2]) / cam_z - predicted_b[:, 1:2]
        behind = cam_z <= 0.05
        curve_x[behind] = np.nan
        curve_y[behind] = np.nan
        dx, dy = curve_x - residual[:, 0:1], curve_y - residual[:, 1:2]
        miss = np.sqrt(dx * dx + dy * dy)
        miss[~np.isfinite(miss)] = np.inf
        # A static point stands between the ground and what can stand on a landing site; a residual
        # that no such height explains is motion (along the curve too: nothing static lies below the
        # ground, or 20 m up in a 5 m view).
        best = np.argmin(miss, axis=1)
        idx = np.arange(len(a_ideal))
        height = heights[best]
        off_curve = miss[idx, best]
        zero = int(np.argmin(np.abs(heights)))
        one_up = min(zero + int(round(1.0 / HEIGHT_GRID_STEP_M)), len(heights) - 1)
        sensitivity = np.hypot(curve_x[:, one_up] - curve_x[:, zero], curve_y[:, one_up] - curve_y[:, zero]) / max(heights[one_up], 1e-6)
        metres_per_px = depth / self.camera.fx
        moving = (off_curve > np.maximum(MIN_MOTION_PX, MOTION_SIGMAS * sigma)) & (off_curve * metres_per_px > MIN_MOTION_M)
        # Grass swaying in the wind shifts its texture by millimetres between the frames; low over
        # the ground that is many pixels, and a parallax of some height. A thing standing there
        # shifts its image by at least MIN_PARALLAX_M on the ground.
        shift_m = np.linalg.norm(residual, axis=1) * metres_per_px
        standing = ~moving & heights_judged & (sensitivity >= MIN_HEIGHT_SENSITIVITY_PX_M) & (height >= self.cfg.min_height_m) \
            & (height * sensitivity >= HEIGHT_SIGMAS * sigma) & (shift_m >= MIN_PARALLAX_M)
        out = []
        if standing.any():
            feet = self._ray_points(a_ideal[standing], kf, height[standing])[:, :2]
            flat_now = self._ground_of(a_ideal[standing], kf)
            flat_then = self._ground_of(b_ideal[standing], old)
            for group in _groups(feet, GROUP_RADIUS_M, self.cfg.min_corners):
                # The vehicle's shadow slides over the ground as it descends, which can look like height.
                if self._own_shadow(flat_now[group], flat_then[group], kf, old):
                    continue
                h = float(np.percentile(height[standing][group], 80))
                # Standing is the hypothesis of a static point: its velocity is zero, measured so
                # (a track's footprint otherwise wanders as other corners of it are found, and
                # the wander looks like a walk towards the pad).
                out.append(ZoneFinding(_footprint(feet[group], "object", min(1.0, len(group) / 10), h, np.zeros(2)),
                                       "standing", h, len(group)))
        if motion_judged and moving.any():
            ground_now = self._ray_points(a_ideal[moving], kf, np.zeros(moving.sum()))[:, :2]
            ground_then = self._ground_of(b_ideal[moving], old)
            # How high a moving corner is, two frames cannot tell: it stands somewhere on its ray,
            # between the ground and a person's height, so the footprint covers that stretch (nearer
            # the point under the camera than the ground alone would put it).
            up = min(MOVING_HEIGHT_M, depth - MIN_DEPTH_LEFT_M)
            raised = self._ray_points(a_ideal[moving], kf, np.full(moving.sum(), max(up, 0.0)))[:, :2]
            for group in _groups(ground_now, GROUP_RADIUS_M, self.cfg.min_corners):
                if self._own_shadow(ground_now[group], ground_then[group], kf, old):
                    continue
                outline = np.vstack([ground_now[group], raised[group]])
                moved = ground_now[group] - ground_then[group]
                moved = moved[np.all(np.isfinite(moved), axis=1)]
                velocity = np.median(moved, axis=0) / max(kf.t - old.t, 1e-3) if len(moved) else None
                out.append(ZoneFinding(_footprint(outline, "something moving", min(1.0, len(group) / 10), velocity_ne=velocity),
                                       "moving", None, len(group)))
        return out

    def _own_shadow(self, now_ne: np.ndarray, then_ne: np.ndarray, kf: _Keyframe, old: _Keyframe) -> bool:
        """Moves as the vehicle's shadow would. The sun is at infinity: the shadow keeps its size and
        shape and lies at (the point under the vehicle) + q * (the vehicle's height), q fixed by the
        sun. So between two looks it moves by the vehicle's own travel plus q times the change of
        height, with q no longer than a low sun allows, and lies within the vehicle's size of
        where q puts it. Judged against what was off the ground half a second before, where a
        walker and a shadow have parted ways, or else within the pair."""
        size = float(np.max(np.ptp(now_ne, axis=0)))
        h_now = kf.ground_down_m - kf.centre[2]
        if size > OWN_SHADOW_MAX_SIZE_M or h_now <= 0.1:
            return False
        centre = now_ne.mean(axis=0)
        earlier = [(t0, c0, v0, h0) for t0, c0, v0, h0 in self._off_ground if OWN_SHADOW_HISTORY_S[0] <= kf.t - t0]
        self._off_ground.append((kf.t, centre, kf.vehicle_ne, h_now))
        while self._off_ground and kf.t - self._off_ground[0][0] > OWN_SHADOW_HISTORY_S[1]:
            self._off_ground.popleft()
        pixel = OWN_SHADOW_TOLERANCE_PX * h_now / self.camera.fx
        for _t0, c0, v0, h0 in earlier:
            if self._moves_like_own_shadow(centre, kf.vehicle_ne, h_now, c0, v0, h0, pixel + OWN_SHADOW_POSE_TOLERANCE_M):
                return True
        then_ne = then_ne[np.all(np.isfinite(then_ne), axis=1)]
        h_then = old.ground_down_m - old.centre[2]
        if len(then_ne) == 0 or h_then <= 0.1:
            return False
        return self._moves_like_own_shadow(centre, kf.vehicle_ne, h_now, then_ne.mean(axis=0), old.vehicle_ne, h_then,
                                           pixel + OWN_SHADOW_PAIR_TOLERANCE_M)

    @staticmethod
    def _moves_like_own_shadow(c, v, h, c0, v0, h0, tolerance: float) -> bool:
        moved = (c - c0) - (v - v0)  # its travel less the vehicle's
        dh = h - h0
        if abs(dh) < OWN_SHADOW_MIN_CLIMB_M:
            return float(np.linalg.norm(moved)) <= tolerance
        q = moved / dh
        return float(np.linalg.norm(q)) <= OWN_SHADOW_MAX_Q and float(np.linalg.norm(c - v - q * h)) <= OWN_SHADOW_RADIUS_M

    # ------------------------------------------------------------------ geometry

    def _ray_points(self, ideal: np.ndarray, kf: _Keyframe, heights: np.ndarray) -> np.ndarray:
        """(N, 3) NED points where each pixel's ray (frame kf) is `heights` above the ground."""
        rays = (np.column_stack([ideal, np.ones(len(ideal))]) @ self._k_inv.T) @ kf.r_nc.T
        down = rays[:, 2]
        lam = np.where(down > 1e-3, (kf.ground_down_m - heights - kf.centre[2]) / np.maximum(down, 1e-3), np.nan)
        return kf.centre + rays * lam[:, None]

    def _ideal_in(self, points_ned: np.ndarray, kf: _Keyframe) -> np.ndarray:
        """NED points -> ideal pixels of frame kf (NaN behind the camera)."""
        cam = (points_ned - kf.centre) @ kf.r_nc
        z = cam[:, 2]
        px = cam @ self._k.T
        with np.errstate(invalid="ignore", divide="ignore"):
            out = px[:, :2] / z[:, None]
        out[z <= 0.05] = np.nan
        return out

    def _ground_of(self, ideal: np.ndarray, kf: _Keyframe) -> np.ndarray:
        return self._ray_points(ideal, kf, np.zeros(len(ideal)))[:, :2]

    def _zone_in_image(self, zone_ne: np.ndarray, kf: _Keyframe) -> np.ndarray | None:
        """The zone's outline in the (ideal, full-resolution) image, cut to the view; None if out of view."""
        ideal = self._ideal_in(np.column_stack([zone_ne, np.full(len(zone_ne), kf.ground_down_m)]), kf)
        if not np.all(np.isfinite(ideal)):
            return None
        w, h = self.camera.width, self.camera.height
        view = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32)
        hull = cv2.convexHull(ideal.astype(np.float32))
        area, cut = cv2.intersectConvexConvex(hull, view)
        return None if cut is None or area <= 0 else cut.reshape(-1, 2)

    def _to_image(self, points_ned: np.ndarray, r_nc: np.ndarray, centre: np.ndarray, clip: bool = True):
        """NED points -> distorted full-resolution pixels; with clip, None if none is in view."""
        cam = (np.asarray(points_ned, float) - centre) @ r_nc
        if clip and np.all(cam[:, 2] <= 0.05):
            return None
        cam[:, 2] = np.maximum(cam[:, 2], 0.05)
        px = self.camera.project(cam, np.zeros(3), np.zeros(3))
        if clip:
            w, h = self.camera.width, self.camera.height
            inside = (px[:, 0] > -w) & (px[:, 0] < 2 * w) & (px[:, 1] > -h) & (px[:, 1] < 2 * h)
            if not inside.any():
                return None
        return px

    @staticmethod
    def inside(points_ne: np.ndarray, polygon_ne: np.ndarray) -> np.ndarray:
        """Which points lie inside a convex polygon (either winding)."""
        poly = np.asarray(polygon_ne, float)
        edge = np.roll(poly, -1, axis=0) - poly
        rel = points_ne[:, None, :] - poly[None, :, :]
        cross = edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0]
        with np.errstate(invalid="ignore"):
            inside = np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)
        return inside & np.all(np.isfinite(points_ne), axis=1)

    # ------------------------------------------------------------------ image work

    def _highpass(self, image: np.ndarray) -> np.ndarray:
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        small = cv2.resize(grey, self.size, interpolation=cv2.INTER_AREA).astype(np.float32)
        detail = small - cv2.blur(small, (HIGHPASS_BOX_PX, HIGHPASS_BOX_PX))
        # Local contrast: the same texture in shade and in sun looks the same.
        # (a box filter's running sums can leave a square a hair below zero)
        spread = cv2.blur(detail * detail, (HIGHPASS_BOX_PX, HIGHPASS_BOX_PX))
        np.maximum(spread, 0.0, out=spread)
        np.sqrt(spread, out=spread)
        spread += 2.0
        # In place: a working frame's float planes are a megabyte each.
        detail *= HIGHPASS_GAIN * 16.0
        detail /= spread
        detail += 128.0
        return np.clip(detail, 0, 255, out=detail).astype(np.uint8)

    def _corners(self, grey: np.ndarray) -> np.ndarray:
        """Corners over the view (the ground fit needs the ground around the zone too), found at
        half the working scale (a quarter of the cost; Lucas-Kanade then works at full working
        scale)."""
        small = cv2.pyrDown(grey)
        found = cv2.goodFeaturesToTrack(small, self.cfg.max_features, CORNER_QUALITY, CORNER_MIN_DISTANCE_PX / 2)
        return np.zeros((0, 2), np.float32) if found is None else (found.reshape(-1, 2) * 2.0 + 0.5).astype(np.float32)

    def _ground_map(self, kf: _Keyframe, old: _Keyframe) -> tuple[np.ndarray, np.ndarray]:
        """For each working pixel of kf, where the ground seen there appears in `old` (working
        pixels): the pose's prediction, on a coarse grid, interpolated."""
        w, h = self.size
        ground = self._ray_points(self._grid_ideal, kf, np.zeros(len(self._grid_ideal)))
        seen = self._to_image(ground, old.r_nc, old.centre, clip=False) * self.scale
        seen[~np.all(np.isfinite(ground), axis=1)] = -1e4
        mx = cv2.resize(seen[:, 0].reshape(MAP_GRID[1], MAP_GRID[0]).astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
        my = cv2.resize(seen[:, 1].reshape(MAP_GRID[1], MAP_GRID[0]).astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
        return mx, my

    def _track(self, kf: _Keyframe, old: _Keyframe, pts_a: np.ndarray):
        """Each corner of kf in the older frame (working pixels), which were tracked well, and how far
        the track back missed its start (full-resolution pixels: each corner's own noise). The
        older frame is first warped onto the newer one by the pose's ground mapping, so that what
        is left to track is the small residual (height, motion, the pose's error), not a change of
        scale or a long shift that Lucas-Kanade follows badly."""
        mx, my = self._ground_map(kf, old)
        warped = cv2.remap(old.grey, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=128)
        start = pts_a.reshape(-1, 1, 2)
        q, st, _ = cv2.calcOpticalFlowPyrLK(kf.grey, warped, start, None, winSize=LK_WINDOW_PX, maxLevel=LK_LEVELS,
                                            criteria=LK_CRITERIA)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(warped, kf.grey, q, start.copy(), winSize=LK_WINDOW_PX, maxLevel=LK_LEVELS,
                                                criteria=LK_CRITERIA, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        q, back = q.reshape(-1, 2), back.reshape(-1, 2)
        w, h = self.size
        ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm(back - pts_a, axis=1) < FORWARD_BACKWARD_MAX_PX)
        ok &= (q[:, 0] >= 0) & (q[:, 0] < w - 1) & (q[:, 1] >= 0) & (q[:, 1] < h - 1)
        b = np.column_stack([_bilinear(mx, q), _bilinear(my, q)])
        ok &= (b[:, 0] >= 0) & (b[:, 0] < w) & (b[:, 1] >= 0) & (b[:, 1] < h)
        return b, ok, np.linalg.norm(back - pts_a, axis=1) / self.scale

    def _previous(self, kf: _Keyframe) -> _Keyframe | None:
        """The newest frame at least min_pair_age_s old."""
        for f in reversed(self.frames):
            if kf.t - f.t >= self.cfg.min_pair_age_s - 1e-6:
                return f
        return None

    def _partner(self, kf: _Keyframe) -> _Keyframe | None:
        """The older frame to measure heights against: the most camera travel (at least
        min_baseline_m) within max_pair_age_s, but no more than keeps the parallax of the tallest
        thing looked for within Lucas-Kanade's reach; None while hovering."""
        depth = max(kf.ground_down_m - kf.centre[2], 0.1)
        tallest = min(MAX_STATIC_HEIGHT_M, 0.5 * depth)
        # parallax ~ f * travel * h / (depth * (depth - h)), in full-resolution pixels
        max_travel = LK_REACH_PX / self.scale * depth * (depth - tallest) / (self.camera.fx * tallest)
        best, best_travel = None, max(MIN_BASELINE_M, self.cfg.min_baseline_m)
        for f in self.frames:
            age = kf.t - f.t
            if age < self.cfg.min_pair_age_s - 1e-6 or age > self.cfg.max_pair_age_s + 1e-6:
                continue
            travel = float(np.linalg.norm(kf.centre - f.centre))
            if best_travel <= travel <= max_travel:
                best, best_travel = f, travel
        return best


def _bilinear(image: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """image sampled at (N, 2) float pixel positions inside it."""
    h, w = image.shape
    x = np.clip(np.nan_to_num(pts[:, 0]), 0, w - 1.001)
    y = np.clip(np.nan_to_num(pts[:, 1]), 0, h - 1.001)
    x0, y0 = x.astype(int), y.astype(int)
    fx, fy = x - x0, y - y0
    top = image[y0, x0] * (1 - fx) + image[y0, x0 + 1] * fx
    bottom = image[y0 + 1, x0] * (1 - fx) + image[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def _groups(points: np.ndarray, radius: float, min_size: int) -> list[np.ndarray]:
    """Index groups of points chained within `radius` of each other, with at least min_size members."""
    n = len(points)
    parent = list(range(n))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    for i, j in zip(*np.nonzero(np.triu(d <= radius, 1))):
        parent[root(i)] = root(j)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(root(i), []).append(i)
    return [np.array(g) for g in groups.values() if len(g) >= min_size]


def _footprint(points_ne: np.ndarray, label: str, score: float, height_m: float | None = None,
               velocity_ne: np.ndarray | None = None) -> GroundFootprint:
    """The convex outline of a group's feet, grown a little (its corners lie inside the object)."""
    hull = cv2.convexHull(points_ne.astype(np.float32)).reshape(-1, 2).astype(float)
    centre = hull.mean(axis=0)
    if len(hull) < 3:
        hull = np.array([centre + [-FOOTPRINT_PAD_M, -FOOTPRINT_PAD_M], centre + [-FOOTPRINT_PAD_M, FOOTPRINT_PAD_M],
                         centre + [FOOTPRINT_PAD_M, FOOTPRINT_PAD_M], centre + [FOOTPRINT_PAD_M, -FOOTPRINT_PAD_M]])
    else:
        away = hull - centre
        norm = np.linalg.norm(away, axis=1, keepdims=True)
        hull = hull + away / np.maximum(norm, 1e-6) * FOOTPRINT_PAD_M
    return GroundFootprint(hull, label, score, height_m=height_m, velocity_ne=velocity_ne)


def zone_polygon(pad_ne: np.ndarray, heading_rad: float, pad_size_m: float, reach_m: float) -> np.ndarray:
    """The square around the pad that the check judges: the pad grown by reach_m on each side."""
    half = pad_size_m / 2 + reach_m
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    along, across = np.array([c, s]) * half, np.array([-s, c]) * half
    centre = np.asarray(pad_ne, float)[:2]
    return np.array([centre + along - across, centre + along + across, centre - along + across, centre - along - across])
