"""Renders what the downward camera sees from the true vehicle pose.

The ground is a flat plane (z = 0 in the simulator's NED frame) with a procedural texture;
the pad lies on it. Both are planar, so each is one homography warp. The pad texture is kept
as a mip pyramid so that it is not aliased when seen from high up. Lens distortion is applied
last with a precomputed remap, so the companion sees distorted frames as from a real lens.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from companion.camera import CameraModel
from companion.geometry import camera_rotation_in_body, rot_ned_from_body

from .obstacles import obstacle_texture

PAD_TEXTURE_PX_PER_M = 1800.0
GROUND_HALF_SIZE_M = 60.0
GROUND_PX_PER_M = 12.0


@dataclass(frozen=True)
class CameraPose:
    rotation_cam_from_ned: np.ndarray
    position_ned: np.ndarray  # camera optical centre


def camera_pose(pos_ned, roll, pitch, yaw, mount_offset_frd, mount_yaw_deg) -> CameraPose:
    r_nb = rot_ned_from_body(roll, pitch, yaw)
    r_bc = camera_rotation_in_body(mount_yaw_deg)
    centre = np.asarray(pos_ned, float) + r_nb @ np.asarray(mount_offset_frd, float)
    return CameraPose((r_nb @ r_bc).T, centre)


def _ground_texture(rng: np.random.Generator) -> np.ndarray:
    side = int(2 * GROUND_HALF_SIZE_M * GROUND_PX_PER_M)
    base = rng.normal(0.0, 1.0, (side // 8, side // 8)).astype(np.float32)
    coarse = cv2.resize(cv2.GaussianBlur(base, (0, 0), 2.0), (side, side), interpolation=cv2.INTER_CUBIC)
    fine = rng.normal(0.0, 1.0, (side, side)).astype(np.float32)
    fine = cv2.GaussianBlur(fine, (0, 0), 1.0)
    g = 0.6 * coarse / (coarse.std() + 1e-6) + 0.4 * fine / (fine.std() + 1e-6)
    # grass-like greens and browns
    bgr = np.stack([60 + 12 * g, 110 + 25 * g, 85 + 20 * g], axis=-1)
    return np.clip(bgr, 0, 255).astype(np.uint8)


class LensDistortion:
    """Applies a camera's distortion to an ideal pinhole image (precomputed remap)."""

    def __init__(self, camera: CameraModel):
        u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
        # For each distorted output pixel, where it falls in the ideal pinhole image.
        ideal = camera.undistort_points(np.stack([u.ravel(), v.ravel()], axis=1))
        self._map_x = ideal[:, 0].reshape(camera.height, camera.width).astype(np.float32)
        self._map_y = ideal[:, 1].reshape(camera.height, camera.width).astype(np.float32)
        self.active = bool(np.any(camera.distortion != 0))

    def apply(self, img: np.ndarray) -> np.ndarray:
        if not self.active:
            return img
        return cv2.remap(img, self._map_x, self._map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def render_planar_target(camera: CameraModel, lens: LensDistortion, texture: np.ndarray, px_per_m: float,
                         rvec, tvec, background: int = 128) -> np.ndarray:
    """A flat printed target (texture, top-left at its origin, x right, y down) at pose (rvec, tvec)
    in the camera frame, as the camera sees it: the view a calibration session records."""
    r, _ = cv2.Rodrigues(np.asarray(rvec, float))
    plane_from_tex = np.diag([1 / px_per_m, 1 / px_per_m, 1.0])
    h = camera.matrix @ np.column_stack([r[:, 0], r[:, 1], np.asarray(tvec, float).ravel()]) @ plane_from_tex
    img = cv2.warpPerspective(texture, h, (camera.width, camera.height), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=background)
    return lens.apply(img)


class SceneRenderer:
    def __init__(self, camera: CameraModel, pad, pad_ned, pad_heading_rad: float, seed: int = 0,
                 obstacles=()):
        """obstacles: the scenario's SimObstacle list (drawn where render() is told they are)."""
        self.camera = camera
        self.pad = pad
        self.pad_ned = np.array([pad_ned[0], pad_ned[1], 0.0])
        self.pad_heading = pad_heading_rad
        self.ground_origin = self.pad_ned.copy()  # the ground stays put if the pad moves
        self.size = (camera.width, camera.height)
        gray = pad.draw(PAD_TEXTURE_PX_PER_M)
        self.pad_levels = [cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)]
        while self.pad_levels[-1].shape[0] > 32:
            self.pad_levels.append(cv2.pyrDown(self.pad_levels[-1]))
        self.ground = _ground_texture(np.random.default_rng(seed))
        self.lens = LensDistortion(camera)
        rng = np.random.default_rng(seed + 11)
        self.obstacles = list(obstacles)
        self.obstacle_textures = [obstacle_texture(o, rng) for o in self.obstacles]

    def _plane_homography(self, pose: CameraPose, origin_ned, ex, ey, plane_from_tex: np.ndarray) -> np.ndarray:
        """Homography from texture pixels to ideal image pixels for a plane origin + x*ex + y*ey."""
        r, c = pose.rotation_cam_from_ned, pose.position_ned
        cols = np.column_stack([r @ ex, r @ ey, r @ (np.asarray(origin_ned) - c)])
        return self.camera.matrix @ cols @ plane_from_tex

    def render(self, pose: CameraPose, pad_ned=None, obstacles: np.ndarray | None = None) -> np.ndarray:
        """The view from `pose`; pad_ned: where the pad is now, if it moves; obstacles: rows of
        (active, north, east, heading) for the obstacles given at construction."""
        w, h = self.size
        pad_ned = self.pad_ned if pad_ned is None else np.array([pad_ned[0], pad_ned[1], 0.0])
        # ground: texture pixel (u, v) -> north = (v - half) / k... with +north up in the texture
        k = GROUND_PX_PER_M
        half = GROUND_HALF_SIZE_M
        ground_from_tex = np.array([[0.0, -1 / k, half], [1 / k, 0.0, -half], [0.0, 0.0, 1.0]])
        origin = self.ground_origin
        hg = self._plane_homography(pose, origin, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), ground_from_tex)
        img = cv2.warpPerspective(self.ground, hg, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        # pad: pick the mip level whose texel size matches the image pixel size at the pad
        dist = float(np.linalg.norm(pad_ned - pose.position_ned))
        img_px_per_m = self.camera.fx / max(dist, 0.05)
        level = int(np.clip(math.floor(math.log2(max(PAD_TEXTURE_PX_PER_M / img_px_per_m, 1.0))), 0, len(self.pad_levels) - 1))
        tex = self.pad_levels[level]
        kp = tex.shape[0] / self.pad.size_m
        lp = self.pad.size_m / 2
        pad_from_tex = np.array([[0.0, -1 / kp, lp], [1 / kp, 0.0, -lp], [0.0, 0.0, 1.0]])
        ch, sh = math.cos(self.pad_heading), math.sin(self.pad_heading)
        hp = self._plane_homography(pose, pad_ned, np.array([ch, sh, 0.0]), np.array([-sh, ch, 0.0]), pad_from_tex)
        cv2.warpPerspective(tex, hp, (w, h), dst=img, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
        if obstacles is not None:
            for o, tex_o, st in zip(self.obstacles, self.obstacle_textures, obstacles):
                if st[0] > 0.5:
                    self._draw_flat(img, pose, tex_o, o.size, st[1:3], st[3])
        return self.lens.apply(img)

    def _draw_flat(self, img, pose: CameraPose, tex: np.ndarray, size, centre_ne, heading: float) -> None:
        """A texture lying flat on the ground: rows along the heading (row 0 at the front)."""
        length, width = size
        rows, cols = tex.shape[:2]
        # texture (col, row) -> ground: front-left corner + col * across + row * back
        c, s = math.cos(heading), math.sin(heading)
        along, across = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
        origin = np.array([centre_ne[0], centre_ne[1], 0.0]) + along * length / 2 - across * width / 2
        dist = float(np.linalg.norm(origin - pose.position_ned))
        if dist > 200:
            return
        from_tex = np.diag([width / cols, length / rows, 1.0])
        h = self._plane_homography(pose, origin, across, -along, from_tex)
        if self.camera.fx / max(dist, 0.05) * width / cols < 0.5:
            # Seen from afar: shrink first so the warp does not alias the photograph.
            k = max(self.camera.fx / max(dist, 0.05) * width / cols, 0.02)
            small = cv2.resize(tex, (max(int(cols * k * 2), 2), max(int(rows * k * 2), 2)), interpolation=cv2.INTER_AREA)
            h = h @ np.diag([cols / small.shape[1], rows / small.shape[0], 1.0])
            tex = small
        cv2.warpPerspective(tex, h, self.size, dst=img, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
