"""Renders what the downward camera sees from the true vehicle pose.

The ground is a flat plane (z = 0 in the simulator's NED frame) with a texture: the procedural
one (the default) or a photographed or generated surface with finer layers near the pad; the
pad lies on it. Both are planar, so each is one homography warp. The pad texture is kept as a
mip pyramid so that it is not aliased when seen from high up. Obstacles are upright prisms, each
visible face one homography warp into its own bounding rectangle, far ones first. The sun makes
the obstacles and the vehicle cast soft shadows on the ground and the pad, and shades their
faces; clouds drift over as a low-resolution light map. Lens distortion is applied last with a
precomputed remap, so the companion sees distorted frames as from a real lens.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from companion.camera import CameraModel
from companion.geometry import camera_rotation_in_body, rot_ned_from_body

from .obstacles import TEXTURE_PX_PER_M, obstacle_blocks
from .scenario import Clouds, Ground, Sun

PAD_TEXTURE_PX_PER_M = 1800.0
GROUND_HALF_SIZE_M = 60.0
GROUND_PX_PER_M = 12.0
# The textured grounds' finer layers around the pad's start: the coarse layer's 8 cm texels are
# a blur from the last metres of a descent. Each layer is the next finer one averaged where
# they overlap, so that they agree where one gives way to the other.
DETAIL_HALF_SIZE_M = 8.0
DETAIL_PX_PER_M = 100.0
DETAIL_LEVELS = 3  # 100, 50, 25 px/m; below that the coarse layer is as good
MICRO_HALF_SIZE_M = 2.0  # the last few metres over the pad
MICRO_PX_PER_M = 400.0
MICRO_LEVELS = 2  # 400, 200 px/m
LAYER_MIN_MAGNIFICATION = 1.5  # a finer layer is drawn once the coarser one is enlarged this much
LAYER_FADE_M = (1.0, 0.3)  # the detail and the micro layer fade into the coarser one over this
# Where each photograph's texels are, at its real scale: grass blades about 5 mm wide and
# clover leaves 2-3 cm; gravel stones about 2 cm.
GROUND_PHOTO_PX_PER_M = {"grass": 1200.0, "gravel": 500.0}
GROUND_PALETTE_BGR = {  # dark and light end of each photographed surface's colours
    "grass": ((18, 48, 32), (72, 152, 118)),
    "gravel": ((66, 70, 76), (192, 196, 202)),
}
# Bricks: a running bond of 0.2 x 0.1 m bricks with 1 cm joints (scikit-image's brick
# photograph is a pavement seen at a slant: repeated, its courses would meet in V shapes).
BRICK_M = (0.2, 0.1)
BRICK_JOINT_M = 0.01
BRICK_COLOURS_BGR = ((52, 62, 140), (45, 52, 118), (60, 78, 150), (40, 44, 96), (70, 88, 156))
MORTAR_BGR = (150, 160, 168)
ASPHALT_STONES_PER_M2 = 120.0  # light stones of the aggregate
GROUND_TINT_BGR = {  # per-channel change with the second low-frequency field (dry grass, damp patches)
    "grass": (-0.08, -0.03, 0.18), "gravel": (-0.06, -0.02, 0.08), "brick": (-0.05, -0.05, 0.05),
    "asphalt": (0.02, 0.01, 0.0),
}
GROUND_BRIGHTNESS_SPREAD = 0.12  # low-frequency brightness variation (fraction)
GROUND_FIELD_SCALE_M = 6.0
NEAR_PLANE_M = 0.1  # faces with a corner nearer than this (or behind) are not drawn
MAX_OBSTACLE_DISTANCE_M = 200.0
SUN_ANGULAR_DIAMETER_RAD = 0.0093
SHADOW_MIN_SIGMA_PX = 0.7  # an edge a little soft even where the penumbra is sub-pixel
SHADOW_MAX_DIRECT_SIGMA_PX = 3.0  # blurrier masks are drawn small, blurred and enlarged
FACE_SHADE_MAX = 1.3  # a face turned to a low sun is brighter than the ground, up to this
# The vehicle's own shadow: a quadcopter 0.55 m from rotor tip to rotor tip.
VEHICLE_ARM_M = 0.20  # centre to motor
VEHICLE_ARM_WIDTH_M = 0.03
VEHICLE_BODY_M = (0.16, 0.10)  # along, across
VEHICLE_ROTOR_RADIUS_M = 0.075
VEHICLE_ROTOR_SHADOW = 0.35  # spinning blades block part of the light
CLOUD_MAP_DOWNSCALE = 8  # the clouds' light map is rendered at 1/8 of the image size
CLOUD_SPRITE_PX = 48
CLOUD_FIELD_MIN_M = 100.0  # clouds wrap around along their drift, this far (at least) around the camera
CLOUD_TRACK_SPREAD = 0.6  # a cloud's track passes this many of its sizes beside the pad, at most
SWAY_GRID_PX = 16  # the wind's displacement field is smooth over this many image pixels
SWAY_MIN_IMAGE_PX_PER_M = 150.0  # higher up the grass's sway is below a pixel: not drawn
SWAY_WAVES_RAD_PER_M = ((14.0, 6.0), (-5.0, 11.0), (9.0, -13.0))  # gusts over the grass, 0.4-0.6 m waves
SWAY_RATES_RAD_S = (2.1, 3.3, 2.7)
MAX_LENS_MARGIN_PX = 64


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


# ----------------------------------------------------------------------------- textured grounds


def _smooth_field(rng: np.random.Generator, side_px: int, scale_px: float) -> np.ndarray:
    """Zero-mean, unit-spread noise, smooth over scale_px."""
    n = max(int(side_px / scale_px) + 2, 4)
    base = cv2.GaussianBlur(rng.normal(0.0, 1.0, (n, n)).astype(np.float32), (0, 0), 1.0)
    field = cv2.resize(base, (side_px, side_px), interpolation=cv2.INTER_CUBIC)
    return (field - field.mean()) / (field.std() + 1e-6)


def _quilt(src: np.ndarray, side_px: int, rng: np.random.Generator) -> np.ndarray:
    """A side_px square of patches taken from src at random places and orientations, overlapping
    and blended so that the spread is kept (no seams, no grid of flatter lines, no repeat)."""
    patch = max(min(src.shape[0], src.shape[1]) * 2 // 5, 8)
    step = patch * 2 // 3
    n = side_px // step + 2
    size = (n - 1) * step + patch
    ramp = np.minimum(np.arange(patch) + 0.5, patch - np.arange(patch) - 0.5) / (patch - step)
    ramp = np.clip(ramp, 0.02, 1.0).astype(np.float32)
    weight = np.outer(ramp, ramp)
    detail = np.zeros((size, size), np.float32)
    wsq = np.zeros((size, size), np.float32)
    level = np.zeros((size, size), np.float32)
    wsum = np.zeros((size, size), np.float32)
    for i in range(n):
        for j in range(n):
            y, x = rng.integers(0, src.shape[0] - patch + 1), rng.integers(0, src.shape[1] - patch + 1)
            p = src[y:y + patch, x:x + patch]
            p = np.rot90(p, int(rng.integers(4)))
            if rng.random() < 0.5:
                p = p[:, ::-1]
            m = float(p.mean())
            at = (slice(i * step, i * step + patch), slice(j * step, j * step + patch))
            detail[at] += weight * (p - m)
            wsq[at] += weight * weight
            level[at] += weight * m
            wsum[at] += weight
    # Each patch's variation about its own mean is uncorrelated with its neighbours': those add
    # in quadrature (divide by the root of the summed squared weights, keeping the spread);
    # the means are averaged (added so, two dark patches would make a dark seam).
    out = detail / np.sqrt(np.maximum(wsq, 1e-6)) + level / np.maximum(wsum, 1e-6)
    return out[:side_px, :side_px]


def _photo_layers(kind: str, side_d: int, side_m: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The photographed surface, coloured (float BGR): the detail layer (DETAIL_PX_PER_M) and the
    micro layer (MICRO_PX_PER_M). The micro layer is quilted from the photograph at its real
    scale, the detail layer from the micro layer averaged (a larger source: fewer, larger
    patches); both coloured alike, so that the coarser is the finer averaged, spread and all."""
    import skimage.data

    gray = getattr(skimage.data, kind)().astype(np.float32) / 255.0
    k = MICRO_PX_PER_M / GROUND_PHOTO_PX_PER_M[kind]
    src = cv2.resize(gray, (max(int(gray.shape[1] * k), 16), max(int(gray.shape[0] * k), 16)), interpolation=cv2.INTER_AREA)
    micro = _quilt(src, side_m, rng)
    n = max(int(side_m * DETAIL_PX_PER_M / MICRO_PX_PER_M), 16)
    detail = _quilt(cv2.resize(micro, (n, n), interpolation=cv2.INTER_AREA), side_d, rng)
    mean, spread = float(src.mean()), 4.0 * float(src.std()) + 1e-6
    lo, hi = (np.array(c, np.float32) for c in GROUND_PALETTE_BGR[kind])

    def coloured(g):
        return lo + (hi - lo) * np.clip(0.5 + (g - mean) / spread, 0.0, 1.0)[..., None]

    return coloured(detail), coloured(micro)


def _brick_surface(px_per_m: float, side_px: int, tones: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A running bond, courses along east, centred on the ground's origin; tones: each brick's
    colour, indexed by (course, brick) from the middle, the same at every resolution."""
    m = ((np.arange(side_px, dtype=np.float32) + 0.5) / px_per_m - side_px / (2 * px_per_m)).astype(np.float32)
    bl, bw = BRICK_M
    course = np.floor(m / bw).astype(np.int64)  # rows: north-south
    y_in = m - course * bw
    x = m[None, :] + ((course % 2) * (bl / 2)).astype(np.float32)[:, None]
    brick = np.floor(x / bl).astype(np.int64)
    x_in = x - brick * bl
    img = tones[course[:, None] % tones.shape[0], brick % tones.shape[1]]
    # A little wear and grain on each brick; a joint of mortar round it, its edges a little dark.
    grain = rng.standard_normal((side_px, side_px), dtype=np.float32)
    img *= (1.0 + 0.05 * grain)[..., None]
    dist = np.minimum(np.minimum(x_in, bl - x_in), np.minimum(y_in, bw - y_in)[:, None])  # to the nearest joint's middle
    half_joint, pix = BRICK_JOINT_M / 2, 1.0 / px_per_m
    mortar = np.clip((half_joint + 0.5 * pix - dist) / pix, 0.0, 1.0)  # antialiased joint
    edge = np.clip((half_joint + 0.006 - dist) / 0.006, 0.0, 1.0) * (1 - mortar)
    img *= (1.0 - 0.25 * edge - mortar)[..., None]
    img += mortar[..., None] * np.array(MORTAR_BGR, np.float32)
    return img


def _asphalt_surface(px_per_m: float, side_px: int, features: dict, rng: np.random.Generator) -> np.ndarray:
    """Grey with fine grain (aggregate of a few millimetres to a centimetre), light stones, and the
    stains and cracks of `features` (metres from the middle, the same at every resolution)."""
    grain_px = max(0.004 * px_per_m, 0.5)
    grain = cv2.GaussianBlur(rng.normal(0.0, 1.0, (side_px, side_px)).astype(np.float32), (0, 0), grain_px)
    g = 96.0 + 14.0 * grain / (grain.std() + 1e-6)
    stones = (rng.random((side_px, side_px)) < ASPHALT_STONES_PER_M2 / px_per_m ** 2).astype(np.float32)
    g += 45.0 * cv2.GaussianBlur(stones, (0, 0), grain_px) * (2 * math.pi * grain_px * grain_px)  # peak ~1
    mid = side_px / 2

    def to_px(p):
        return np.asarray(p) * px_per_m + mid

    stains = np.zeros((side_px, side_px), np.float32)
    for centre, axes, angle, depth in features["stains"]:
        cv2.ellipse(stains, tuple(int(v) for v in to_px(centre)), tuple(max(int(a * px_per_m), 1) for a in axes),
                    angle, 0, 360, depth, -1)
    g *= 1.0 - cv2.GaussianBlur(stains, (0, 0), 0.1 * px_per_m)
    cracks = np.zeros((side_px, side_px), np.float32)
    for pts, width_m in features["cracks"]:
        thick = max(int(round(width_m * px_per_m)), 1)
        depth = min(1.0, width_m * px_per_m)  # a crack narrower than a pixel darkens it less
        cv2.polylines(cracks, [np.round(to_px(pts) * 16).astype(np.int32)], False, depth, thick, cv2.LINE_AA, shift=4)
    g = g * (1.0 - 0.6 * cracks)
    return np.stack([g * 1.03, g * 1.01, g], axis=-1)


def _asphalt_features(rng: np.random.Generator, half_m: float) -> dict:
    stains = [(rng.uniform(-half_m, half_m, 2), rng.uniform(0.15, 0.6, 2), float(rng.uniform(0, 180)),
               float(rng.uniform(0.08, 0.22))) for _ in range(int(rng.integers(3, 7)))]
    cracks = []
    for _ in range(int(rng.integers(5, 10))):
        p = rng.uniform(-half_m, half_m, 2)
        angle = rng.uniform(0, 2 * math.pi)
        pts = [p.copy()]
        for _ in range(int(rng.integers(20, 60))):  # a wandering line, 5 cm a step
            angle += rng.normal(0.0, 0.35)
            p = p + 0.05 * np.array([math.cos(angle), math.sin(angle)])
            pts.append(p.copy())
        cracks.append((np.array(pts), float(rng.uniform(0.008, 0.02))))
    return {"stains": stains, "cracks": cracks}


def _edge_ramp(side_px: int, fraction: float) -> np.ndarray:
    """(side, side, 1): 0 at a square's edges, rising to 1 over `fraction` of its side."""
    ramp = np.clip(np.minimum(np.arange(side_px) + 0.5, side_px - np.arange(side_px) - 0.5) / (fraction * side_px), 0, 1)
    return np.minimum(ramp[:, None], ramp[None, :]).astype(np.float32)[..., None]


def _surface(kind: str, px_per_m: float, side_px: int, shared, rng: np.random.Generator) -> np.ndarray:
    if kind == "brick":
        return _brick_surface(px_per_m, side_px, shared, rng)
    return _asphalt_surface(px_per_m, side_px, shared, rng)


@functools.lru_cache(maxsize=2)
def ground_layers(kind: str, seed: int) -> tuple[np.ndarray, tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """A textured ground: the coarse layer (GROUND_PX_PER_M over the whole ground), the detail
    layer's mip levels (DETAIL_PX_PER_M and halves) and the micro layer's (MICRO_PX_PER_M and
    halves), both around the ground's origin. Each coarser layer is the finer one averaged where
    they overlap. Read-only."""
    rng = np.random.default_rng([seed, 5])
    if kind == "brick":
        shared = np.array(BRICK_COLOURS_BGR, np.float32)[rng.integers(0, len(BRICK_COLOURS_BGR), (97, 89))]
        shared *= rng.uniform(0.85, 1.12, shared.shape[:2] + (1,)).astype(np.float32)
    else:
        shared = _asphalt_features(rng, DETAIL_HALF_SIZE_M) if kind == "asphalt" else None
    side_m = int(2 * MICRO_HALF_SIZE_M * MICRO_PX_PER_M)
    side_d = int(2 * DETAIL_HALF_SIZE_M * DETAIL_PX_PER_M)
    if kind in GROUND_PHOTO_PX_PER_M:
        detail, micro = _photo_layers(kind, side_d, side_m, rng)
    else:
        detail = _surface(kind, DETAIL_PX_PER_M, side_d, shared, rng)
        micro = _surface(kind, MICRO_PX_PER_M, side_m, shared, rng)
    # The detail layer over the micro one is the micro layer averaged, blended in toward its edge
    # (grass and gravel are random: blended so that the spread is kept).
    inner = int(2 * MICRO_HALF_SIZE_M * DETAIL_PX_PER_M)
    at = (side_d - inner) // 2
    small = cv2.resize(micro, (inner, inner), interpolation=cv2.INTER_AREA)
    w = _edge_ramp(inner, LAYER_FADE_M[1] / (2 * MICRO_HALF_SIZE_M))
    region = detail[at:at + inner, at:at + inner]
    if kind in GROUND_PHOTO_PX_PER_M:
        m = 0.5 * (small.mean(axis=(0, 1)) + region.mean(axis=(0, 1)))
        blend = m + (w * (small - m) + (1 - w) * (region - m)) / np.sqrt(w * w + (1 - w) ** 2)
    else:
        blend = region + (small - region) * w
    detail[at:at + inner, at:at + inner] = blend
    side_c = int(2 * GROUND_HALF_SIZE_M * GROUND_PX_PER_M)
    block_px = int(2 * DETAIL_HALF_SIZE_M * GROUND_PX_PER_M)
    block = cv2.resize(detail, (block_px, block_px), interpolation=cv2.INTER_AREA)
    # The coarse layer: that block repeated, flipped at random (mirrored and turned, except
    # bricks, whose courses keep their direction), the one at the centre as it is.
    start = (side_c - block_px) // 2
    first = start - block_px * math.ceil(start / block_px)
    coarse = np.empty((side_c, side_c, 3), np.float32)
    for y in range(first, side_c, block_px):
        for x in range(first, side_c, block_px):
            b = block
            if (y, x) != (start, start):
                if rng.random() < 0.5:
                    b = b[::-1]
                if rng.random() < 0.5:
                    b = b[:, ::-1]
                if kind != "brick" and rng.random() < 0.5:
                    b = b.transpose(1, 0, 2)
            ys, xs = max(y, 0), max(x, 0)
            ye, xe = min(y + block_px, side_c), min(x + block_px, side_c)
            coarse[ys:ye, xs:xe] = b[ys - y:ye - y, xs - x:xe - x]
    # Each finer layer is the coarser one enlarged plus the detail that it lacks (so the coarser
    # one is the finer averaged), that detail fading out toward the finer layer's edges, so that
    # where one gives way to the other there is neither a seam nor a step in sharpness.
    def refined(fine, coarse_img, coarse_px_per_m, half_m, fade_m):
        n = int(round(2 * half_m * coarse_px_per_m))
        a = (coarse_img.shape[0] - n) // 2
        side = fine.shape[0]
        up = cv2.resize(coarse_img[a:a + n, a:a + n], (side, side), interpolation=cv2.INTER_LINEAR)
        # what the coarser texels cannot hold: above their Nyquist frequency
        sigma = 0.35 * side / n
        finer = fine - cv2.GaussianBlur(fine, (0, 0), sigma)
        return up + finer * _edge_ramp(side, fade_m / (2 * half_m))

    detail = refined(detail, coarse, GROUND_PX_PER_M, DETAIL_HALF_SIZE_M, LAYER_FADE_M[0])
    micro = refined(micro, detail, DETAIL_PX_PER_M, MICRO_HALF_SIZE_M, LAYER_FADE_M[1])
    # Low-frequency brightness and tint, the same in every layer.
    scale_px = GROUND_FIELD_SCALE_M * GROUND_PX_PER_M
    light = 1.0 + GROUND_BRIGHTNESS_SPREAD * _smooth_field(rng, side_c, scale_px)
    tint = np.clip(_smooth_field(rng, side_c, 2 * scale_px), 0.0, None)
    tint_bgr = np.array(GROUND_TINT_BGR[kind], np.float32)

    def modulated(img, half_m):
        n = int(round(2 * half_m * GROUND_PX_PER_M))
        a = (side_c - n) // 2
        side = img.shape[0]
        lf = cv2.resize(light[a:a + n, a:a + n], (side, side), interpolation=cv2.INTER_LINEAR)
        tf = cv2.resize(tint[a:a + n, a:a + n], (side, side), interpolation=cv2.INTER_LINEAR)
        return np.clip(img * lf[..., None] * (1.0 + tf[..., None] * tint_bgr), 0, 255).astype(np.uint8)

    def mips(img, n):
        levels = [img]
        for _ in range(n - 1):
            levels.append(cv2.pyrDown(levels[-1]))
        return levels

    coarse_u8 = modulated(coarse, GROUND_HALF_SIZE_M)
    detail_levels = mips(modulated(detail, DETAIL_HALF_SIZE_M), DETAIL_LEVELS)
    micro_levels = mips(modulated(micro, MICRO_HALF_SIZE_M), MICRO_LEVELS)
    for a in (coarse_u8, *detail_levels, *micro_levels):
        a.flags.writeable = False
    return coarse_u8, tuple(detail_levels), tuple(micro_levels)


# ----------------------------------------------------------------------------- lens, targets


@functools.lru_cache(maxsize=4)
def _undistort_maps(matrix: bytes, distortion: bytes, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """For each distorted output pixel, where it falls in the ideal pinhole image (a second
    renderer for the same camera need not solve for them again). Read-only."""
    camera = CameraModel(matrix=np.frombuffer(matrix).reshape(3, 3).copy(), distortion=np.frombuffer(distortion).copy(),
                         width=width, height=height)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    ideal = camera.undistort_points(np.stack([u.ravel(), v.ravel()], axis=1))
    maps = (ideal[:, 0].reshape(height, width).astype(np.float32), ideal[:, 1].reshape(height, width).astype(np.float32))
    for m in maps:
        m.flags.writeable = False
    return maps


class LensDistortion:
    """Applies a camera's distortion to an ideal pinhole image (precomputed remap).

    The lens sees a little beyond the ideal image's edges (barrel distortion); with
    with_margin, the ideal image is to be rendered that much larger (margin_px on each side),
    so that the distorted frame's edges are not the ideal image's last pixels repeated."""

    def __init__(self, camera: CameraModel, with_margin: bool = False):
        map_x, map_y = _undistort_maps(np.asarray(camera.matrix, np.float64).tobytes(),
                                       np.asarray(camera.distortion, np.float64).tobytes(), camera.width, camera.height)
        self._map_x, self._map_y = map_x, map_y
        self.active = bool(np.any(camera.distortion != 0))
        self.margin_px = (0, 0)
        if with_margin and self.active:
            beyond_x = max(-float(map_x.min()), float(map_x.max()) - (camera.width - 1), 0.0)
            beyond_y = max(-float(map_y.min()), float(map_y.max()) - (camera.height - 1), 0.0)
            self.margin_px = (min(int(math.ceil(beyond_x)) + 2, MAX_LENS_MARGIN_PX),
                              min(int(math.ceil(beyond_y)) + 2, MAX_LENS_MARGIN_PX))
            self._map_x, self._map_y = map_x + self.margin_px[0], map_y + self.margin_px[1]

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


# ----------------------------------------------------------------------------- geometry helpers


def sun_direction(sun: Sun, t: float) -> np.ndarray:
    """Unit vector toward the sun at time t (NED)."""
    az = math.radians(sun.azimuth_deg + sun.azimuth_rate_deg_s * t)
    el = math.radians(sun.elevation_deg)
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)])


def shadow_on_ground(points_ned: np.ndarray, to_sun: np.ndarray) -> np.ndarray:
    """(N, 2) north, east where the sun casts each point's shadow on the ground (z = 0)."""
    p = np.asarray(points_ned, float)
    return p[:, :2] - (p[:, 2:3] / to_sun[2]) * to_sun[:2]


def _clip_near(cam_pts: np.ndarray, near: float = NEAR_PLANE_M) -> np.ndarray:
    """A convex polygon in camera coordinates, less its part nearer than `near` (or behind)."""
    out = []
    n = len(cam_pts)
    for i in range(n):
        a, b = cam_pts[i], cam_pts[(i + 1) % n]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            out.append(a + (b - a) * (near - a[2]) / (b[2] - a[2]))
    return np.array(out).reshape(-1, 3)


def _prism_corners(centre_ne, heading: float, along_m: float, across_m: float, length: float, width: float,
                   bottom: float, top: float) -> np.ndarray:
    """(8, 3) NED corners: the bottom four (front-left, front-right, back-right, back-left), then the top."""
    c, s = math.cos(heading), math.sin(heading)
    along, across = np.array([c, s]), np.array([-s, c])
    mid = np.asarray(centre_ne, float) + along * along_m + across * across_m
    ne = [mid + along * length / 2 - across * width / 2, mid + along * length / 2 + across * width / 2,
          mid - along * length / 2 + across * width / 2, mid - along * length / 2 - across * width / 2]
    return np.array([[*p, -z] for z in (bottom, top) for p in ne])


def _vehicle_outline(centre_ne, yaw: float) -> list[tuple[np.ndarray, float]]:
    """A quadcopter seen from above: (polygon (N, 2) north, east, how much light it blocks)."""
    c, s = math.cos(yaw), math.sin(yaw)
    fwd, right = np.array([c, s]), np.array([-s, c])
    centre = np.asarray(centre_ne, float)
    shapes = []
    disc = np.linspace(0, 2 * math.pi, 16, endpoint=False)
    for k in range(4):
        a = math.radians(45 + 90 * k)
        d = fwd * math.cos(a) + right * math.sin(a)
        motor = centre + d * VEHICLE_ARM_M
        ring = motor + VEHICLE_ROTOR_RADIUS_M * (np.outer(np.cos(disc), fwd) + np.outer(np.sin(disc), right))
        shapes.append((ring, VEHICLE_ROTOR_SHADOW))
    for k in range(2):
        a = math.radians(45 + 90 * k)
        d = fwd * math.cos(a) + right * math.sin(a)
        n = np.array([-d[1], d[0]]) * VEHICLE_ARM_WIDTH_M / 2
        e = d * VEHICLE_ARM_M
        shapes.append((np.array([centre + e + n, centre + e - n, centre - e - n, centre - e + n]), 1.0))
    bl, bw = VEHICLE_BODY_M[0] / 2, VEHICLE_BODY_M[1] / 2
    shapes.append((np.array([centre + fwd * bl - right * bw, centre + fwd * bl + right * bw,
                             centre - fwd * bl + right * bw, centre - fwd * bl - right * bw]), 1.0))
    return shapes


def _mip(texture: np.ndarray) -> list[np.ndarray]:
    levels = [texture]
    while min(levels[-1].shape[:2]) >= 8:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def _cloud_sprite(rng: np.random.Generator) -> np.ndarray:
    """A cloud's shadow: 1 under it, 0 outside, a soft irregular edge; the sprite spans twice the
    cloud's size."""
    n = CLOUD_SPRITE_PX
    y, x = (np.mgrid[0:n, 0:n] + 0.5) / n * 2.0 - 1.0  # -1..1 over twice the size
    r = np.hypot(x, y) * 2.0  # 1 at the cloud's nominal edge
    shape = 1.0 - r + 0.35 * _smooth_field(rng, n, n / 5)
    cover = np.clip((shape + 0.25) / 0.5, 0.0, 1.0)
    cover = cover * cover * (3 - 2 * cover)  # smoothstep
    return (cover * np.clip((1.9 - r) / 0.3, 0.0, 1.0)).astype(np.float32)


# ----------------------------------------------------------------------------- the scene


class SceneRenderer:
    def __init__(self, camera: CameraModel, pad, pad_ned, pad_heading_rad: float, seed: int = 0,
                 obstacles=(), sun: Sun | None = None, ground: Ground | None = None, clouds: Clouds | None = None):
        """obstacles: the scenario's SimObstacle list (drawn where render() is told they are);
        sun, ground, clouds: the scenario's sections (None: their defaults)."""
        self.camera = camera
        self.pad = pad
        self.pad_ned = np.array([pad_ned[0], pad_ned[1], 0.0])
        self.pad_heading = pad_heading_rad
        self.ground_origin = self.pad_ned.copy()  # the ground stays put if the pad moves
        self.sun = sun or Sun()
        self.ground_cfg = ground or Ground()
        self.clouds_cfg = clouds or Clouds()
        gray = pad.draw(PAD_TEXTURE_PX_PER_M)
        self.pad_levels = [cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)]
        while self.pad_levels[-1].shape[0] > 32:
            self.pad_levels.append(cv2.pyrDown(self.pad_levels[-1]))
        textured = self.ground_cfg.texture != "procedural"
        # (mip levels, px per m of level 0, half size m) of each layer finer than the coarse one
        self.layers: list[tuple[tuple[np.ndarray, ...], float, float]] = []
        if textured:
            self.ground, detail, micro = ground_layers(self.ground_cfg.texture, seed)
            self.layers = [(detail, DETAIL_PX_PER_M, DETAIL_HALF_SIZE_M), (micro, MICRO_PX_PER_M, MICRO_HALF_SIZE_M)]
        else:
            self.ground = _ground_texture(np.random.default_rng(seed))
        # The procedural ground keeps its frames exactly as they were (the lens's edge pixels
        # repeated); the others are rendered a little beyond the frame for the lens.
        self.lens = LensDistortion(camera, with_margin=textured)
        self._texel_centre = 0.5 if textured else 0.0
        mx, my = self.lens.margin_px
        self.size = (camera.width + 2 * mx, camera.height + 2 * my)  # the ideal image rendered
        self.k = camera.matrix.astype(float).copy()
        self.k[0, 2] += mx
        self.k[1, 2] += my
        rng = np.random.default_rng(seed + 11)
        self.obstacles = list(obstacles)
        # Each obstacle's prisms, and each face's mip pyramid (a face seen from afar is not aliased).
        self.obstacle_blocks = [obstacle_blocks(o, rng) for o in self.obstacles]
        self._face_levels = [[{name: _mip(tex) for name, tex in b.faces.items()} for b in blocks]
                             for blocks in self.obstacle_blocks]
        crng = np.random.default_rng([seed, 17])
        self._cloud_sprites = [_cloud_sprite(crng) for _ in range(self.clouds_cfg.count)]
        # Along their drift anywhere in the field (they wrap around), across it over the pad's
        # surroundings: each passes over the landing at some time.
        self._cloud_start = np.column_stack([crng.uniform(-0.5, 0.5, self.clouds_cfg.count) * self._cloud_field_m(),
                                             crng.uniform(-CLOUD_TRACK_SPREAD, CLOUD_TRACK_SPREAD, self.clouds_cfg.count)
                                             * self.clouds_cfg.size_m])
        self._sway_phase = np.random.default_rng([seed, 23]).uniform(0, 2 * math.pi, 8)

    # ------------------------------------------------------------------ projection

    def _plane_homography(self, pose: CameraPose, origin_ned, ex, ey, plane_from_tex: np.ndarray) -> np.ndarray:
        """Homography from texture pixels to ideal image pixels for a plane origin + x*ex + y*ey."""
        r, c = pose.rotation_cam_from_ned, pose.position_ned
        cols = np.column_stack([r @ ex, r @ ey, r @ (np.asarray(origin_ned) - c)])
        return self.k @ cols @ plane_from_tex

    def _to_cam(self, pose: CameraPose, points_ned: np.ndarray) -> np.ndarray:
        return (np.asarray(points_ned, float) - pose.position_ned) @ pose.rotation_cam_from_ned.T

    def _pixels(self, cam_pts: np.ndarray) -> np.ndarray:
        h = cam_pts @ self.k.T
        return h[:, :2] / h[:, 2:3]

    def _roi(self, px: np.ndarray, margin: float = 0.0) -> tuple[int, int, int, int] | None:
        """The image rectangle (x0, y0, x1, y1) around pixels, clipped; None if off the image."""
        w, h = self.size
        lo = np.floor(px.min(axis=0) - margin)
        hi = np.ceil(px.max(axis=0) + margin) + 1
        x0, y0 = int(max(lo[0], 0)), int(max(lo[1], 0))
        x1, y1 = int(min(hi[0], w)), int(min(hi[1], h))
        if x1 <= x0 or y1 <= y0:
            return None
        return x0, y0, x1, y1

    def _ground_polygon_px(self, pose: CameraPose, ne: np.ndarray) -> np.ndarray | None:
        """A convex ground polygon (north, east) in ideal pixels, less what is behind the camera,
        clipped to a band around the image (so that far corners stay finite)."""
        cam = _clip_near(self._to_cam(pose, np.column_stack([ne, np.zeros(len(ne))])))
        if len(cam) < 3:
            return None
        px = self._pixels(cam).astype(np.float32)
        w, h = self.size
        pad_px = 64.0
        view = np.array([[-pad_px, -pad_px], [w + pad_px, -pad_px], [w + pad_px, h + pad_px], [-pad_px, h + pad_px]], np.float32)
        hull = cv2.convexHull(px)
        area, clipped = cv2.intersectConvexConvex(hull, view)
        if clipped is None or area <= 0:
            return None
        return clipped.reshape(-1, 2).astype(np.float64)

    def _ground_distance(self, pose: CameraPose) -> float:
        """Distance along the optical axis to the ground (inf if it looks at or above the horizon)."""
        axis = pose.rotation_cam_from_ned[2]  # the optical axis in NED
        height = -pose.position_ned[2]
        return height / axis[2] if axis[2] > 0.05 and height > 0 else math.inf

    # ------------------------------------------------------------------ render

    def render(self, pose: CameraPose, pad_ned=None, obstacles: np.ndarray | None = None, t: float = 0.0,
               vehicle=None) -> np.ndarray:
        """The view from `pose`; pad_ned: where the pad is now, if it moves; obstacles: rows of
        (active, north, east, heading) for the obstacles given at construction; t: seconds since
        the start (the sun and the clouds move); vehicle: (true NED position, yaw) of the vehicle,
        for its shadow (None: no shadow of it)."""
        pad_ned = self.pad_ned if pad_ned is None else np.array([pad_ned[0], pad_ned[1], 0.0])
        img = self._draw_ground(pose, t)
        self._draw_pad(img, pose, pad_ned)
        to_sun = sun_direction(self.sun, t)
        active = []
        if obstacles is not None:
            for i, st in enumerate(obstacles[:len(self.obstacles)]):
                if st[0] > 0.5:
                    active.append((i, np.asarray(st[1:3], float), float(st[3])))
        cover = self._cloud_cover(pose, t)
        if self.sun.shadows:
            self._draw_shadows(img, pose, to_sun, active, vehicle, cover)
        if active:
            c = pose.position_ned
            dist = [np.linalg.norm(np.array([*ne, -0.5 * self.obstacles[i].height]) - c) for i, ne, _ in active]
            for k in np.argsort(dist)[::-1]:  # far ones first
                if dist[k] <= MAX_OBSTACLE_DISTANCE_M:
                    self._draw_obstacle(img, pose, *active[k], to_sun)
        if cover is not None:
            light = 1.0 - (1.0 - self.clouds_cfg.darkness) * cover
            cv2.multiply(img, cv2.merge([light, light, light]), dst=img, dtype=cv2.CV_8U)
        return self.lens.apply(img)

    def _draw_ground(self, pose: CameraPose, t: float) -> np.ndarray:
        w, h = self.size
        # ground: texture pixel (u, v) -> north = (v - half) / k... with +north up in the texture
        origin = self.ground_origin
        north, east = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])

        # (the textured grounds' texel centres at +0.5, where resizing puts them: their layers line up)
        c = self._texel_centre

        def homography(k, half):
            ground_from_tex = np.array([[0.0, -1 / k, half - c / k], [1 / k, 0.0, -half + c / k], [0.0, 0.0, 1.0]])
            return self._plane_homography(pose, origin, north, east, ground_from_tex)

        # The finer layers this view needs, each at the mip level that matches its pixels.
        img_px_per_m = self.camera.fx / self._ground_distance(pose)
        use, coarser_px = [], GROUND_PX_PER_M
        for levels, px_per_m, half in self.layers:
            if img_px_per_m < LAYER_MIN_MAGNIFICATION * coarser_px:
                break
            level = int(np.clip(math.floor(math.log2(max(px_per_m / img_px_per_m, 1.0))), 0, len(levels) - 1))
            use.append((levels[level], half))
            coarser_px = px_per_m
        # Start from the finest layer that fills the view (low over the pad: no coarse warp at all).
        first = next((i for i in reversed(range(len(use))) if self._layer_covers_view(pose, use[i][1])), None)
        if first is None:
            img = cv2.warpPerspective(self.ground, homography(GROUND_PX_PER_M, GROUND_HALF_SIZE_M), (w, h),
                                      flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
            finer = use
        else:
            tex, half = use[first]
            img = cv2.warpPerspective(tex, homography(tex.shape[0] / (2 * half), half), (w, h), flags=cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_REFLECT)
            finer = use[first + 1:]
        sway_roi = (0, 0, w, h) if first is not None else None
        for tex, half in finer:
            corners = origin[:2] + np.array([[half, -half], [half, half], [-half, half], [-half, -half]])
            px = self._ground_polygon_px(pose, corners)
            roi = None if px is None else self._roi(px)
            if roi is None:
                break
            sway_roi = sway_roi or roi
            x0, y0, x1, y1 = roi
            hd = np.array([[1.0, 0, -x0], [0, 1.0, -y0], [0, 0, 1]]) @ homography(tex.shape[0] / (2 * half), half)
            cv2.warpPerspective(tex, hd, (x1 - x0, y1 - y0), dst=img[y0:y1, x0:x1], flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_TRANSPARENT)
        if (self.ground_cfg.wind_sway_px > 0 and self.ground_cfg.texture == "grass" and sway_roi is not None
                and img_px_per_m >= SWAY_MIN_IMAGE_PX_PER_M):
            x0, y0, x1, y1 = sway_roi
            img[y0:y1, x0:x1] = self._sway(img[y0:y1, x0:x1], pose, sway_roi, t)
        return img

    def _layer_covers_view(self, pose: CameraPose, half_m: float) -> bool:
        """Whether every corner of the rendered image sees the ground inside a layer's square."""
        w, h = self.size
        k_inv = np.linalg.inv(self.k)
        rays = (k_inv @ np.array([[0, 0, 1], [w, 0, 1], [w, h, 1], [0, h, 1]], float).T).T @ pose.rotation_cam_from_ned
        c = pose.position_ned
        if np.any(rays[:, 2] <= 1e-6) or c[2] >= 0:
            return False
        hits = c[:2] + rays[:, :2] * (-c[2] / rays[:, 2])[:, None]
        return bool(np.all(np.abs(hits - self.ground_origin[:2]) < half_m - 0.02))

    def _sway(self, roi_img: np.ndarray, pose: CameraPose, roi, t: float) -> np.ndarray:
        """The grass moving in the wind: a smooth displacement of the ground, a few of the fine
        layer's texels, in waves that travel over the ground."""
        x0, y0, x1, y1 = roi
        gw, gh = max((x1 - x0) // SWAY_GRID_PX, 2), max((y1 - y0) // SWAY_GRID_PX, 2)
        gx, gy = np.meshgrid(np.linspace(x0, x1 - 1, gw, dtype=np.float32), np.linspace(y0, y1 - 1, gh, dtype=np.float32))
        rays = np.stack([gx, gy, np.ones_like(gx)], axis=-1) @ np.linalg.inv(self.k).T @ pose.rotation_cam_from_ned
        c = pose.position_ned
        reach = -c[2] / np.maximum(rays[..., 2], 1e-3)
        n, e = c[0] + rays[..., 0] * reach, c[1] + rays[..., 1] * reach  # where each grid point is on the ground
        ph = self._sway_phase
        dn = np.zeros_like(n)
        de = np.zeros_like(n)
        for i, ((kn, ke), rate) in enumerate(zip(SWAY_WAVES_RAD_PER_M, SWAY_RATES_RAD_S)):
            dn += np.sin(kn * n + ke * e + rate * t + ph[2 * i])
            de += np.sin(kn * n + ke * e + rate * t + ph[2 * i + 1])
        amp_m = self.ground_cfg.wind_sway_px / DETAIL_PX_PER_M / len(SWAY_RATES_RAD_S)
        # ground displacement -> image displacement: px per m along the rows and columns there
        scale = self.camera.fx / np.maximum(reach, 0.05)  # reach: the point's depth in the camera
        r = pose.rotation_cam_from_ned
        du = (r[0, 0] * dn + r[0, 1] * de) * amp_m * scale
        dv = (r[1, 0] * dn + r[1, 1] * de) * amp_m * scale
        size = (x1 - x0, y1 - y0)
        mx = cv2.resize((gx - x0 + du).astype(np.float32), size, interpolation=cv2.INTER_LINEAR)
        my = cv2.resize((gy - y0 + dv).astype(np.float32), size, interpolation=cv2.INTER_LINEAR)
        return cv2.remap(roi_img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)

    def _draw_pad(self, img: np.ndarray, pose: CameraPose, pad_ned: np.ndarray) -> None:
        # pick the mip level whose texel size matches the image pixel size at the pad
        w, h = self.size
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

    # ------------------------------------------------------------------ obstacles

    def _draw_obstacle(self, img, pose: CameraPose, index: int, centre_ne, heading: float, to_sun) -> None:
        c, s = math.cos(heading), math.sin(heading)
        along, across = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
        up = np.array([0.0, 0.0, -1.0])
        dark = self.sun.shadow_darkness
        sin_el = max(-to_sun[2], 1e-3)
        for block, levels in zip(self.obstacle_blocks[index], self._face_levels[index]):
            k = _prism_corners(centre_ne, heading, block.along_m, block.across_m, block.length_m, block.width_m,
                               block.bottom_m, block.top_m)
            # (name, outward normal, corners: top-left, top-right, bottom-right, bottom-left as seen from outside)
            faces = (("top", up, (k[4], k[5], k[6], k[7])),
                     ("front", along, (k[5], k[4], k[0], k[1])), ("back", -along, (k[7], k[6], k[2], k[3])),
                     ("left", -across, (k[4], k[7], k[3], k[0])), ("right", across, (k[6], k[5], k[1], k[2])))
            for name, normal, quad in faces:
                if name not in levels:
                    continue  # a picture on the ground has a top only
                quad = np.array(quad)
                if np.dot(normal, pose.position_ned - quad[0]) <= 0:
                    continue  # turned away from the camera
                # Lit like the ground where the sun falls as on the ground, darker turned away.
                shade = dark + (1.0 - dark) * max(float(np.dot(normal, to_sun)), 0.0) / sin_el
                self._draw_face(img, pose, levels[name], quad, min(shade, FACE_SHADE_MAX))

    def _draw_face(self, img, pose: CameraPose, levels: list[np.ndarray], quad: np.ndarray, shade: float) -> None:
        """A textured rectangle (corners top-left, top-right, bottom-right, bottom-left) warped into
        its bounding rectangle in the image."""
        cam = self._to_cam(pose, quad)
        if np.any(cam[:, 2] < NEAR_PLANE_M):
            return
        px = self._pixels(cam)
        roi = self._roi(px)
        if roi is None:
            return
        x0, y0, x1, y1 = roi
        ex, ey = quad[1] - quad[0], quad[3] - quad[0]
        dist = float(np.linalg.norm(quad.mean(axis=0) - pose.position_ned))
        img_px_per_m = self.camera.fx / max(dist, 0.05)
        level = int(np.clip(math.floor(math.log2(max(TEXTURE_PX_PER_M / img_px_per_m, 1.0))), 0, len(levels) - 1))
        tex = levels[level]
        rows, cols = tex.shape[:2]
        # texel (u, v), centres at +0.5: the face's edges are the texture's edges
        from_tex = np.array([[1.0 / cols, 0.0, 0.5 / cols], [0.0, 1.0 / rows, 0.5 / rows], [0.0, 0.0, 1.0]])
        hf = self._plane_homography(pose, quad[0], ex, ey, from_tex)
        hf = np.array([[1.0, 0, -x0], [0, 1.0, -y0], [0, 0, 1]]) @ hf
        if abs(shade - 1.0) > 1e-3:
            tex = cv2.convertScaleAbs(tex, alpha=shade)
        cv2.warpPerspective(tex, hf, (x1 - x0, y1 - y0), dst=img[y0:y1, x0:x1], flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_TRANSPARENT)

    # ------------------------------------------------------------------ shadows and clouds

    def _draw_shadows(self, img, pose: CameraPose, to_sun, active, vehicle, cover) -> None:
        """Every shadow into one mask (one sun: a place is in shadow or not), then the ground and
        the pad darkened under it, in the rectangle around them only."""
        shapes = []  # (image polygon, strength, blur sigma px)
        sin_el = max(-to_sun[2], 1e-3)
        for i, ne, heading in active:
            for b in self.obstacle_blocks[i]:
                if b.top_m <= b.bottom_m:
                    continue  # flat: no shadow
                corners = _prism_corners(ne, heading, b.along_m, b.across_m, b.length_m, b.width_m, b.bottom_m, b.top_m)
                ground = shadow_on_ground(corners, to_sun)
                hull = cv2.convexHull(ground.astype(np.float32)).reshape(-1, 2).astype(float)
                penumbra_m = 0.5 * b.top_m * SUN_ANGULAR_DIAMETER_RAD / sin_el
                shapes.append((hull, 1.0, penumbra_m))
        if vehicle is not None and self.sun.vehicle_shadow:
            pos, yaw = np.asarray(vehicle[0], float), float(vehicle[1])
            height = -pos[2]
            if height > 0:
                centre = shadow_on_ground(pos[None], to_sun)[0]
                for poly, strength in _vehicle_outline(centre, yaw):
                    shapes.append((poly, strength, height * SUN_ANGULAR_DIAMETER_RAD / sin_el))
        drawn = []
        for ne, strength, penumbra_m in shapes:
            px = self._ground_polygon_px(pose, ne)
            if px is None:
                continue
            centre = np.array([*ne.mean(axis=0), 0.0])
            img_px_per_m = self.camera.fx / max(float(np.linalg.norm(centre - pose.position_ned)), 0.05)
            sigma = max(SHADOW_MIN_SIGMA_PX, 0.5 * penumbra_m * img_px_per_m)
            roi = self._roi(px, 3.0 * sigma + 1.0)
            if roi is not None:
                drawn.append((px, strength, sigma, roi))
        if not drawn:
            return
        x0 = min(d[3][0] for d in drawn)
        y0 = min(d[3][1] for d in drawn)
        x1 = max(d[3][2] for d in drawn)
        y1 = max(d[3][3] for d in drawn)
        mask = np.zeros((y1 - y0, x1 - x0), np.float32)
        for px, strength, sigma, (rx0, ry0, rx1, ry1) in drawn:
            part = self._shadow_mask(px - [rx0, ry0], strength, sigma, (rx1 - rx0, ry1 - ry0))
            view = mask[ry0 - y0:ry1 - y0, rx0 - x0:rx1 - x0]
            np.maximum(view, part, out=view)
        if cover is not None:
            mask *= 1.0 - cover[y0:y1, x0:x1]  # under a cloud there is no direct sun to block
        light = 1.0 - (1.0 - self.sun.shadow_darkness) * mask
        roi = img[y0:y1, x0:x1]
        cv2.multiply(roi, cv2.merge([light, light, light]), dst=roi, dtype=cv2.CV_8U)

    @staticmethod
    def _shadow_mask(px: np.ndarray, strength: float, sigma: float, size: tuple[int, int]) -> np.ndarray:
        """A filled polygon (pixels relative to its rectangle of `size`), blurred by sigma."""
        scale = min(1.0, SHADOW_MAX_DIRECT_SIGMA_PX / sigma)  # big blurs are drawn small
        w, h = max(int(math.ceil(size[0] * scale)), 1), max(int(math.ceil(size[1] * scale)), 1)
        small = np.zeros((h, w), np.float32)
        pts = np.round(px * scale * 16).astype(np.int32)  # 4 bits of sub-pixel position
        cv2.fillPoly(small, [pts], float(strength), cv2.LINE_AA, shift=4)
        small = cv2.GaussianBlur(small, (0, 0), sigma * scale)
        if scale < 1.0:
            small = cv2.resize(small, size, interpolation=cv2.INTER_LINEAR)
        return small

    def _cloud_field_m(self) -> float:
        return max(CLOUD_FIELD_MIN_M, 6.0 * self.clouds_cfg.size_m)

    def _cloud_cover(self, pose: CameraPose, t: float) -> np.ndarray | None:
        """How much of the sun the clouds hide at each image pixel (0..1), or None if nowhere."""
        cfg = self.clouds_cfg
        if not self._cloud_sprites:
            return None
        w, h = self.size
        d = CLOUD_MAP_DOWNSCALE
        sw, sh = max(w // d, 2), max(h // d, 2)
        small_k = np.array([[sw / w, 0, 0], [0, sh / h, 0], [0, 0, 1.0]])
        field = self._cloud_field_m()
        a = math.radians(cfg.direction_deg)
        along, across = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
        cam_along = float(along @ (pose.position_ned[:2] - self.ground_origin[:2]))
        cover = np.zeros((sh, sw), np.float32)
        for sprite, (start, side) in zip(self._cloud_sprites, self._cloud_start):
            # The copy of the wrapped-around cloud nearest the camera along the drift.
            s = (start + cfg.speed_m_s * t - cam_along + field / 2) % field - field / 2 + cam_along
            centre = self.ground_origin[:2] + along * s + across * side
            n = sprite.shape[0]
            k = n / (2.0 * cfg.size_m)  # sprite texels per metre
            origin = np.array([centre[0] + cfg.size_m, centre[1] - cfg.size_m, 0.0])
            from_tex = np.array([[0.0, -1 / k, 0.0], [1 / k, 0.0, 0.0], [0.0, 0.0, 1.0]])
            hc = small_k @ self._plane_homography(pose, origin, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), from_tex)
            warped = cv2.warpPerspective(sprite, hc, (sw, sh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                         borderValue=0)
            np.maximum(cover, warped, out=cover)
        if cover.max() < 1.0 / 255:
            return None
        return cv2.resize(cover, (w, h), interpolation=cv2.INTER_LINEAR)
