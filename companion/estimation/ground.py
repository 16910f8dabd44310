"""Image pixels onto the ground plane, and the ground the camera sees, from the vehicle's pose.

The ground is taken as the horizontal plane through the pad (its down coordinate in the local
frame); obstacles are judged on it in metres, where a tilted view does not distort distances.
"""

from __future__ import annotations

import numpy as np

from ..camera import CameraModel
from ..config import CameraMount
from ..geometry import camera_rotation_in_body, rot_ned_from_body

# Rays closer to the horizon than this (cosine with down) do not meet the ground usefully.
MIN_RAY_DOWN_COSINE = 0.15


class GroundProjector:
    def __init__(self, camera: CameraModel, mount: CameraMount):
        self.camera = camera
        self.mount = mount
        self._r_bc = camera_rotation_in_body(mount.yaw_deg)
        self._k_inv = np.linalg.inv(camera.matrix)

    def camera_in_ned(self, pose) -> tuple[np.ndarray, np.ndarray]:
        """(rotation taking camera vectors into NED, camera centre in NED) for a vehicle pose."""
        r_nb = rot_ned_from_body(pose.roll, pose.pitch, pose.yaw)
        centre = np.asarray(pose.position_ned, float) + r_nb @ np.asarray(self.mount.offset_frd_m, float)
        return r_nb @ self._r_bc, centre

    def to_ground(self, pixels, pose, ground_down_m: float) -> np.ndarray:
        """(N, 2) distorted pixels -> (N, 2) (north, east) on the ground; NaN where a ray misses."""
        ideal = self.camera.undistort_points(np.asarray(pixels, float).reshape(-1, 2))
        rays_cam = np.column_stack([ideal, np.ones(len(ideal))]) @ self._k_inv.T
        r_nc, centre = self.camera_in_ned(pose)
        rays = rays_cam @ r_nc.T
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        depth = ground_down_m - centre[2]
        out = np.full((len(rays), 2), np.nan)
        ok = rays[:, 2] > MIN_RAY_DOWN_COSINE
        scale = depth / rays[ok, 2]
        out[ok] = centre[:2] + rays[ok, :2] * scale[:, None]
        return out

    def view_on_ground(self, pose, ground_down_m: float, inset_px: float = 8.0) -> np.ndarray | None:
        """The ground polygon (N, 2) the image covers (its border, inset a little), or None."""
        w, h = self.camera.width, self.camera.height
        xs = np.linspace(inset_px, w - inset_px, 5)
        ys = np.linspace(inset_px, h - inset_px, 4)
        border = ([(x, ys[0]) for x in xs] + [(xs[-1], y) for y in ys[1:]] + [(x, ys[-1]) for x in xs[::-1][1:]]
                  + [(xs[0], y) for y in ys[::-1][1:-1]])
        pts = self.to_ground(np.array(border), pose, ground_down_m)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        return pts if len(pts) >= 3 else None

    def metres_per_pixel(self, pose, ground_down_m: float) -> float:
        _r, centre = self.camera_in_ned(pose)
        return max(ground_down_m - centre[2], 0.05) / self.camera.fx
