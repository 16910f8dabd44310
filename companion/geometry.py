"""Frames and rotations used across the pipeline.

Conventions (as PX4): local frame NED, body frame FRD, angles in radians unless a name
ends in _deg. The camera frame is OpenCV's: x right, y down, z along the optical axis.
A downward camera with default mount has image top toward the vehicle nose.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pymap3d

# Camera axes expressed in body FRD for a downward camera, image top = nose:
# camera x (image right) = body right, camera y (image down) = body back, camera z = body down.
R_BODY_FROM_CAMERA_DOWN = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_ned_from_body(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """ZYX Euler (yaw, pitch, roll) rotation taking body FRD vectors into NED."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def camera_rotation_in_body(mount_yaw_deg: float) -> np.ndarray:
    """Rotation taking camera-frame vectors into body FRD for a (yawed) downward camera."""
    return rot_z(math.radians(mount_yaw_deg)) @ R_BODY_FROM_CAMERA_DOWN


def levelling_rotation(down: np.ndarray) -> np.ndarray:
    """The rotation that takes the direction `down` (any frame) to +z: applied to a camera's rays,
    it gives the view of a level camera at the same place."""
    g = np.asarray(down, float)
    g = g / np.linalg.norm(g)
    axis = np.cross(g, np.array([0.0, 0.0, 1.0]))
    s, c = float(np.linalg.norm(axis)), float(g[2])
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx


def level_rays(ideal_px: np.ndarray, camera_matrix: np.ndarray, down: np.ndarray) -> np.ndarray:
    """Rays (N, 3) through undistorted pixels (N, 2), turned into the frame of a level camera at
    the same place (z along `down`, given in the camera frame)."""
    px = np.asarray(ideal_px, float).reshape(-1, 2)
    rays = np.column_stack([px, np.ones(len(px))]) @ np.linalg.inv(camera_matrix).T
    return rays @ levelling_rotation(down).T


def rot_ned_from_sky_camera(elevation_deg: float, azimuth_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """Rotation taking camera-frame vectors into NED for a ground camera looking up: optical axis
    at elevation_deg above the horizon towards azimuth_deg, image bottom edge facing that azimuth
    (continuous through straight up), then rolled about the optical axis."""
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    z = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)])
    y = np.array([math.sin(el) * math.cos(az), math.sin(el) * math.sin(az), math.cos(el)])
    x = np.cross(y, z)
    r = np.column_stack([x, y, z])
    return r @ rot_z(math.radians(roll_deg))


def wrap_pi(angle: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def yaw_of(rotation_ned: np.ndarray) -> float:
    """Heading of a frame's x axis in NED (rotation taking that frame into NED)."""
    return math.atan2(rotation_ned[1, 0], rotation_ned[0, 0])


def geodetic_to_ned(lat_deg: float, lon_deg: float, alt_m: float, ref) -> np.ndarray:
    """Point in the local NED frame whose origin is ref = (lat_deg, lon_deg, alt_m)."""
    n, e, d = pymap3d.geodetic2ned(lat_deg, lon_deg, alt_m, *ref)
    return np.array([n, e, d], dtype=float)


def ned_to_geodetic(ned, ref) -> tuple[float, float, float]:
    lat, lon, alt = pymap3d.ned2geodetic(float(ned[0]), float(ned[1]), float(ned[2]), *ref)
    return float(lat), float(lon), float(alt)


def polygons_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Convex polygons (N, 2) share a positive area."""
    area, _ = cv2.intersectConvexConvex(np.asarray(a, np.float32), np.asarray(b, np.float32))
    return area > 1e-9


def polygon_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Closest distance between two convex polygons (0 where they overlap)."""
    if polygons_overlap(a, b):
        return 0.0
    a32, b32 = np.asarray(a, np.float32), np.asarray(b, np.float32)
    d = [abs(cv2.pointPolygonTest(b32, (float(p[0]), float(p[1])), True)) for p in a32]
    d += [abs(cv2.pointPolygonTest(a32, (float(p[0]), float(p[1])), True)) for p in b32]
    return float(min(d))
