"""Height above the pad by similar triangles and by PnP, against the simulator's truth.

Renders the mission's pad through its camera from a range of heights (with a small tilt and
offset and sensor noise, as in flight), runs the real detector and both ranging methods.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.camera import CameraModel
from companion.config import LoadedMission
from companion.daemon import make_pad_detector
from companion.estimation.ranging import camera_height_similar_triangles
from companion.geometry import camera_rotation_in_body, rot_ned_from_body
from companion.pads import pad_geometry_of

from .render import SceneRenderer, camera_pose

DEFAULT_HEIGHTS_M = (2.0, 3.0, 5.0, 7.5, 10.0, 15.0, 20.0, 25.0, 30.0)
VIEWS_PER_HEIGHT = 5
NOISE_SIGMA = 2.0


@dataclass
class RangingRow:
    true_height_m: float
    similar_triangles_m: float | None
    pnp_m: float | None
    detected_views: int

    def error_pct(self, value):
        return None if value is None else 100.0 * (value - self.true_height_m) / self.true_height_m


def ranging_table(loaded: LoadedMission, heights=DEFAULT_HEIGHTS_M, seed: int = 0) -> list[RangingRow]:
    rng = np.random.default_rng(seed)
    cam = CameraModel.from_config(loaded.camera)
    pad = pad_geometry_of(loaded.mission.pad)
    renderer = SceneRenderer(cam, pad, (0.0, 0.0), math.radians(loaded.mission.pad.heading_deg), seed=seed)
    detector = make_pad_detector(loaded)
    mount = loaded.vehicle.camera_mount
    r_bc = camera_rotation_in_body(mount.yaw_deg)
    rows = []
    for h in heights:
        sims, pnps, seen = [], [], 0
        for _ in range(VIEWS_PER_HEIGHT):
            roll, pitch = rng.normal(0, math.radians(3), 2)
            yaw = rng.uniform(-math.pi, math.pi)
            offset = rng.normal(0, 0.05 * h, 2)
            pos = np.array([offset[0], offset[1], -h])
            img = renderer.render(camera_pose(pos, roll, pitch, yaw, mount.offset_frd_m, mount.yaw_deg))
            img = np.clip(img + rng.normal(0, NOISE_SIGMA, img.shape), 0, 255).astype(np.uint8)
            r_nb = rot_ned_from_body(roll, pitch, yaw)
            down_cam = (r_nb @ r_bc).T @ np.array([0.0, 0.0, 1.0])
            obs = detector.detect(img, 0.0, down_cam)
            if obs is None:
                continue
            seen += 1
            cam_pos = camera_pose(pos, roll, pitch, yaw, mount.offset_frd_m, mount.yaw_deg).position_ned
            cam_h_true = -cam_pos[2]
            # Both methods give the camera's height; compare with the camera's true height.
            similar = camera_height_similar_triangles(cam, obs.object_points, obs.image_points, down_cam)
            r_nc = r_nb @ r_bc
            pnp = float((r_nc @ obs.translation_cam_m)[2])
            if similar is not None:
                sims.append(similar * h / cam_h_true)
            pnps.append(pnp * h / cam_h_true)
        rows.append(RangingRow(h, float(np.median(sims)) if sims else None, float(np.median(pnps)) if pnps else None, seen))
    return rows


def format_table(rows: list[RangingRow]) -> str:
    def cell(v, e):
        return f"{v:8.2f} {e:+6.1f} %" if v is not None else f"{'-':>8} {'':>8}"

    lines = [f"{'true height':>11} | {'similar triangles':>17} | {'PnP':>17} | views", "-" * 66]
    for r in rows:
        lines.append(f"{r.true_height_m:9.1f} m | {cell(r.similar_triangles_m, r.error_pct(r.similar_triangles_m) or 0)} | "
                     f"{cell(r.pnp_m, r.error_pct(r.pnp_m) or 0)} | {r.detected_views}/{VIEWS_PER_HEIGHT}")
    return "\n".join(lines)
