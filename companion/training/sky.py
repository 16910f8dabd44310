"""How a multirotor and the sky look from a camera on the ground looking up.

Shared by the drone detector's synthetic data (`drone_synthetic`) and the simulator's ground
camera, so that what the detector is trained on is what the simulation shows it:

- `MultirotorLook` / `multirotor_parts`: the planform of a quad or hex (rotor discs, arms, body)
  as flat 3D polygons in the body frame (x forward, y right, z down; metres);
- `project_parts` / `draw_parts`: through a pinhole camera into a picture, anti-aliased and
  alpha-blended (spinning rotor discs are translucent);
- `sky_background`: a blue-to-white sky with clouds, sun glare, dusk / overcast / strong-sun
  brightness, and building and tree silhouettes intruding from the frame edges;
- `draw_distractors`: birds, contrails, power lines and kites (what a detector must not fire on);
- `degrade`: blur, noise and JPEG artefacts, as the camera adds them.

No torch. A 1280x960 background takes a few milliseconds: the smooth parts are computed at an
eighth of the resolution and resized.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from .synthetic import degrade as _camera_degrade

SHIFT = 4  # sub-pixel bits for cv2.fillPoly
SUPERSAMPLE = 4  # polygon masks drawn at this many times the resolution, then averaged
_DISC_SIDES = 32


@dataclass(frozen=True)
class MultirotorLook:
    arms: int = 4  # 4 (X frame) or 6
    width_m: float = 0.56  # rotor tip to rotor tip: the diameter of the circle enclosing the rotor discs
    body_bgr: tuple[int, int, int] = (45, 45, 48)
    arm_bgr: tuple[int, int, int] = (35, 35, 35)
    rotor_bgr: tuple[int, int, int] = (60, 60, 60)
    rotor_alpha: float = 0.6  # spinning rotor discs are translucent

    @property
    def rotor_radius_m(self) -> float:
        # Adjacent rotor discs nearly touch (80 % of the gap their centres leave).
        arm, _ = _arm_and_rotor(self)
        return self.width_m / 2 - arm

    @property
    def arm_length_m(self) -> float:
        return _arm_and_rotor(self)[0]


def _arm_and_rotor(look: MultirotorLook) -> tuple[float, float]:
    """Centre-to-motor distance and rotor radius, so that arm + rotor = width / 2."""
    ratio = 0.8 * math.sin(math.pi / look.arms)  # rotor radius / arm length
    arm = look.width_m / 2 / (1 + ratio)
    return arm, arm * ratio


def _flat(poly_xy: np.ndarray, z: float = 0.0) -> np.ndarray:
    return np.column_stack([poly_xy, np.full(len(poly_xy), z)])


def multirotor_parts(look: MultirotorLook) -> list[tuple[np.ndarray, tuple[int, int, int], float]]:
    """Planform polygons in the body frame (x forward, y right, z down; metres; each (N, 3)),
    with BGR and alpha, in painter's order for a view from below: rotor discs, arms, body.
    The rotor discs' outer envelope is a circle of diameter width_m centred on the body."""
    if look.arms not in (4, 6):
        raise ValueError(f"arms must be 4 or 6, not {look.arms}")
    arm, rotor = _arm_and_rotor(look)
    offset = math.pi / look.arms  # X frame: no arm straight ahead
    angles = offset + 2 * math.pi * np.arange(look.arms) / look.arms
    ring = np.linspace(0, 2 * math.pi, _DISC_SIDES, endpoint=False)
    circle = np.column_stack([np.cos(ring), np.sin(ring)])
    parts: list[tuple[np.ndarray, tuple[int, int, int], float]] = []
    for a in angles:  # rotor discs, above the arms (z up is negative)
        centre = arm * np.array([math.cos(a), math.sin(a)])
        parts.append((_flat(centre + rotor * circle, -0.03 * look.width_m), tuple(look.rotor_bgr), float(look.rotor_alpha)))
        hub = _flat(centre + 0.12 * rotor * circle, -0.02 * look.width_m)
        parts.append((hub, tuple(look.arm_bgr), 1.0))  # the motor, solid under its disc
    half_w = 0.025 * look.width_m + 0.008
    for a in angles:  # arms: a strip from the centre to the motor
        d = np.array([math.cos(a), math.sin(a)])
        n = np.array([-d[1], d[0]])
        strip = np.array([n * half_w, d * arm + n * half_w * 0.7, d * arm - n * half_w * 0.7, -n * half_w])
        parts.append((_flat(strip), tuple(look.arm_bgr), 1.0))
    # Body: an elongated octagon (longer forward), a battery box under it slightly darker.
    bl, bw = 0.19 * look.width_m + 0.04, 0.11 * look.width_m + 0.03
    octagon = np.array([[1, 0.45], [0.55, 1], [-0.55, 1], [-1, 0.6], [-1, -0.6], [-0.55, -1], [0.55, -1], [1, -0.45]])
    parts.append((_flat(octagon * [bl, bw], 0.01), tuple(look.body_bgr), 1.0))
    battery = np.array([[0.6, 0.5], [-0.8, 0.5], [-0.8, -0.5], [0.6, -0.5]]) * [bl, bw]
    dark = tuple(int(c * 0.8) for c in look.body_bgr)
    parts.append((_flat(battery, 0.02), dark, 1.0))
    return parts


def project_parts(parts: list[tuple[np.ndarray, tuple[int, int, int], float]], rotation: np.ndarray,
                  translation: np.ndarray, k: np.ndarray) -> list[tuple[np.ndarray, tuple[int, int, int], float]] | None:
    """Body-frame parts to (N, 2) pixel polygons of a pinhole camera (x right, y down, z along
    the optical axis): p_cam = rotation @ p_body + translation. None if any point is behind."""
    out = []
    for poly, bgr, alpha in parts:
        p = poly @ np.asarray(rotation).T + np.asarray(translation)
        if np.any(p[:, 2] < 0.05):
            return None
        uv = p[:, :2] / p[:, 2:3] * [k[0, 0], k[1, 1]] + [k[0, 2], k[1, 2]]
        out.append((uv, bgr, alpha))
    return out


def silhouette_box(parts_px: list[tuple[np.ndarray, tuple[int, int, int], float]]) -> tuple[float, float, float, float]:
    """x0, y0, x1, y1 of the projected silhouette (all polygons)."""
    pts = np.concatenate([p for p, _, _ in parts_px])
    x0, y0 = pts.min(axis=0)
    x1, y1 = pts.max(axis=0)
    return float(x0), float(y0), float(x1), float(y1)


def draw_parts(img: np.ndarray, parts_px: list[tuple[np.ndarray, tuple[int, int, int], float]]) -> None:
    """Fill each (N, 2) float pixel polygon in place, alpha-blended, with exact pixel coverage: the
    mask is drawn at SUPERSAMPLE x the resolution and averaged down (OpenCV's LINE_AA fill makes a
    shape about half a pixel fatter all round, which would bias anything measured from its size)."""
    h, w = img.shape[:2]
    ss = SUPERSAMPLE
    for poly, bgr, alpha in parts_px:
        poly = np.asarray(poly, np.float64)
        x0, y0 = np.floor(poly.min(axis=0)).astype(int) - 1
        x1, y1 = np.ceil(poly.max(axis=0)).astype(int) + 2
        cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if cx1 <= cx0 or cy1 <= cy0:
            continue
        big = np.zeros(((cy1 - cy0) * ss, (cx1 - cx0) * ss), np.uint8)
        # pixel (i, j) covers [i, i+1): its sub-pixel centres sit at (k + 0.5) / ss
        pts = np.round(((poly - [cx0, cy0]) * ss - 0.5) * (1 << SHIFT)).astype(np.int32)
        cv2.fillPoly(big, [pts], 255, cv2.LINE_8, SHIFT)
        mask = cv2.resize(big, (cx1 - cx0, cy1 - cy0), interpolation=cv2.INTER_AREA)
        a = mask.astype(np.float32)[..., None] * (float(alpha) / 255.0)
        roi = img[cy0:cy1, cx0:cx1]
        roi[:] = np.clip(roi * (1.0 - a) + np.asarray(bgr, np.float32) * a + 0.5, 0, 255).astype(np.uint8)


def random_look(rng: np.random.Generator) -> MultirotorLook:
    """Quads (70 %) and hexes, 0.35-1.2 m, mostly dark, sometimes light (white / grey shells)."""
    arms = 4 if rng.random() < 0.7 else 6
    width = float(math.exp(rng.uniform(math.log(0.35), math.log(1.2))))
    if rng.random() < 0.7:
        base = rng.uniform(15, 80)
        body = tuple(int(np.clip(base + v, 0, 255)) for v in rng.normal(0, 6, 3))
    else:
        base = rng.uniform(150, 240)
        body = tuple(int(np.clip(base + v, 0, 255)) for v in rng.normal(0, 10, 3))
    if rng.random() < 0.15:  # a coloured shell (red, orange, yellow)
        body = tuple(int(v) for v in rng.choice([(30, 30, 200), (20, 120, 230), (30, 200, 220), (160, 90, 30)]))
    arm_base = rng.uniform(15, 70) if rng.random() < 0.8 else rng.uniform(140, 220)
    arm = tuple(int(np.clip(arm_base + v, 0, 255)) for v in rng.normal(0, 5, 3))
    rotor_base = rng.uniform(20, 90) if rng.random() < 0.8 else rng.uniform(150, 230)
    rotor = tuple(int(np.clip(rotor_base + v, 0, 255)) for v in rng.normal(0, 5, 3))
    return MultirotorLook(arms, width, body, arm, rotor, float(rng.uniform(0.3, 0.75)))


# --------------------------------------------------------------------------- the sky


@dataclass(frozen=True)
class SkyConditions:
    """How hard the sky is. The held-out test set uses HARD."""

    cloud_probability: float = 0.7
    max_cloud_cover: float = 0.8
    overcast_probability: float = 0.15  # grey, flat, low contrast
    glare_probability: float = 0.25
    dusk_probability: float = 0.1  # dark, warm
    strong_sun_probability: float = 0.15  # washed out, bright
    brightness_range: tuple[float, float] = (0.75, 1.15)
    building_probability: float = 0.2
    tree_probability: float = 0.2
    haze_range: tuple[float, float] = (0.0, 0.35)  # how far a drone at 60 m fades into the sky (contrast loss)
    distractor_probability: float = 0.35
    # the camera (read by synthetic.degrade)
    max_blur_sigma: float = 1.0
    motion_blur_probability: float = 0.1
    max_noise_sigma: float = 5.0
    jpeg_probability: float = 0.5
    min_jpeg_quality: int = 40


TRAIN = SkyConditions()
HARD = replace(TRAIN, max_cloud_cover=0.95, overcast_probability=0.25, glare_probability=0.45, dusk_probability=0.25,
               strong_sun_probability=0.2, brightness_range=(0.55, 1.2), building_probability=0.3, tree_probability=0.3,
               haze_range=(0.1, 0.55), distractor_probability=0.5, max_blur_sigma=1.5, motion_blur_probability=0.25,
               max_noise_sigma=9.0, jpeg_probability=0.7, min_jpeg_quality=25)

_LOW = 8  # the smooth parts are computed at 1/_LOW resolution


def _smooth_noise(rng: np.random.Generator, h: int, w: int, octaves: int = 4) -> np.ndarray:
    """Fractal noise in about -1..1 on an (h, w) grid (cells of coarse noise resized)."""
    out = np.zeros((h, w), np.float32)
    amp, cells, total = 1.0, 3, 0.0
    for _ in range(octaves):
        gh, gw = max(2, round(cells * h / max(h, w))) + 1, cells + 1
        grid = rng.normal(0, 1, (gh, gw)).astype(np.float32)
        out += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.5
        cells *= 2
    return out / (total * 0.8)


def _sky_colours(rng: np.random.Generator, c: SkyConditions) -> tuple[np.ndarray, np.ndarray, float, str]:
    """Zenith and horizon BGR, brightness gain and the kind of light."""
    roll = rng.random()
    if roll < c.overcast_probability:
        g = rng.uniform(150, 215)
        zen = np.array([g + 8, g + 2, g - 4])
        hor = zen + rng.uniform(5, 25)
        kind = "overcast"
    elif roll < c.overcast_probability + c.dusk_probability:
        zen = np.array([rng.uniform(90, 150), rng.uniform(50, 90), rng.uniform(30, 70)])
        hor = np.array([rng.uniform(80, 140), rng.uniform(120, 170), rng.uniform(170, 230)])  # orange horizon
        kind = "dusk"
    else:
        zen = np.array([rng.uniform(190, 250), rng.uniform(120, 175), rng.uniform(50, 110)])
        hor = np.array([rng.uniform(225, 255), rng.uniform(205, 240), rng.uniform(180, 225)])
        kind = "clear"
    gain = rng.uniform(*c.brightness_range)
    if kind == "dusk":
        gain *= rng.uniform(0.35, 0.75)
    elif rng.random() < c.strong_sun_probability:
        gain *= rng.uniform(1.1, 1.3)
        kind = "strong_sun"
    return zen + rng.normal(0, 5, 3), hor + rng.normal(0, 5, 3), gain, kind


def _silhouettes(img: np.ndarray, rng: np.random.Generator, c: SkyConditions, gain: float) -> None:
    """Buildings (straight edges) and trees (blobby crowns) intruding from the frame edges."""
    h, w = img.shape[:2]
    for kind, p in (("building", c.building_probability), ("tree", c.tree_probability)):
        if rng.random() >= p:
            continue
        edge = int(rng.integers(0, 4))  # which frame edge it stands on (the horizon is there)
        depth = rng.uniform(0.08, 0.4) * (h if edge in (0, 2) else w)
        tone = rng.uniform(10, 70) * min(gain, 1.0)
        colour = tuple(float(np.clip(tone + v, 0, 255)) for v in rng.normal(0, 6, 3))
        along = w if edge in (0, 2) else h
        polys = []
        if kind == "building":
            x = rng.uniform(-0.2, 0.7) * along
            for _ in range(int(rng.integers(1, 4))):
                bw = rng.uniform(0.1, 0.4) * along
                d = depth * rng.uniform(0.5, 1.0)
                skew = rng.uniform(-0.15, 0.15) * d  # perspective: the walls converge towards the zenith
                polys.append(np.array([[x, 0], [x + bw, 0], [x + bw - skew, d], [x + skew, d]]))
                x += bw * rng.uniform(0.8, 1.3)
        else:
            for _ in range(int(rng.integers(1, 4))):
                cx, r = rng.uniform(0, along), rng.uniform(0.4, 1.0) * depth
                n = int(rng.integers(14, 26))
                ang = np.linspace(0, 2 * math.pi, n, endpoint=False)
                rad = r * (1 + 0.25 * np.sin(3 * ang + rng.uniform(0, 6)) + rng.uniform(-0.15, 0.15, n))
                polys.append(np.column_stack([cx + rad * np.cos(ang), rad * np.sin(ang) * 0.9]))
        for poly in polys:  # poly in (along, depth) coordinates; map onto the chosen edge
            a, d = poly[:, 0], poly[:, 1]
            pts = {0: (a, h - d), 1: (d, a), 2: (a, d), 3: (w - d, a)}[edge]
            px = np.round(np.column_stack(pts) * (1 << SHIFT)).astype(np.int32)
            cv2.fillPoly(img, [px], colour, cv2.LINE_AA, SHIFT)


def sky_background(rng: np.random.Generator, height: int, width: int, conditions: SkyConditions = TRAIN) -> np.ndarray:
    """BGR uint8 upward view: gradient sky, procedural clouds, optional sun glare, overall
    brightness, optional building and tree silhouettes from the frame edges (dark)."""
    c = conditions
    lh, lw = max(height // _LOW, 8), max(width // _LOW, 8)
    zen, hor, gain, kind = _sky_colours(rng, c)
    # Gradient: towards the horizon on one side of the frame (the camera is not exactly vertical).
    zen, hor = zen.astype(np.float32), hor.astype(np.float32)
    yy, xx = np.mgrid[0:lh, 0:lw].astype(np.float32)
    ang = rng.uniform(0, 2 * math.pi)
    t = ((xx / lw - 0.5) * math.cos(ang) + (yy / lh - 0.5) * math.sin(ang)) * rng.uniform(0.6, 1.6) + 0.5
    t = np.clip(t, 0, 1) ** np.float32(rng.uniform(0.8, 2.0))
    sky = zen + (hor - zen) * t[..., None]
    if rng.random() < c.cloud_probability or kind == "overcast":
        cover = rng.uniform(0.05, c.max_cloud_cover) if kind != "overcast" else rng.uniform(0.5, 1.0)
        n = _smooth_noise(rng, lh, lw, octaves=int(rng.integers(3, 6)))
        a = np.clip((n - np.float32(1 - 2 * cover)) * np.float32(rng.uniform(0.8, 2.5)), 0, 1) * np.float32(rng.uniform(0.6, 1.0))
        shade = _smooth_noise(rng, lh, lw, 3)
        white = rng.uniform(200, 250) if kind != "dusk" else rng.uniform(120, 200)
        grey = np.float32(white) - np.float32(30 * rng.uniform(0.3, 1.5)) * np.clip(shade, 0, 1)
        tint = np.array([1.0, 0.99, 0.97 if kind != "dusk" else 0.85], np.float32)
        sky += (grey[..., None] * tint - sky) * a[..., None]
    sky *= np.float32(gain)
    if rng.random() < c.glare_probability:
        sx, sy = rng.uniform(-0.2, 1.2) * lw, rng.uniform(-0.2, 1.2) * lh
        r2 = ((xx - np.float32(sx)) ** 2 + (yy - np.float32(sy)) ** 2) / np.float32(lw * lw)
        disc_r = rng.uniform(0.01, 0.03)
        strength = rng.uniform(120, 300)
        bloom = np.exp(r2 * np.float32(-1 / (2 * rng.uniform(0.01, 0.06)))) * np.float32(strength)
        bloom += np.exp(r2 * np.float32(-1 / (2 * rng.uniform(0.05, 0.25)))) * np.float32(strength * 0.35)
        bloom += np.clip((np.float32(disc_r) - np.sqrt(r2)) * np.float32(lw / 1.5) + 0.5, 0, 1) * np.float32(400.0)
        sky += bloom[..., None]
    small = np.clip(sky, 0, 255).astype(np.uint8)
    img = cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)
    _silhouettes(img, rng, c, gain)
    return img


# --------------------------------------------------------------------------- distractors


def draw_distractors(img: np.ndarray, rng: np.random.Generator, count: int | None = None) -> None:
    """Birds (small dark blobs and flapping curves), contrails, power lines and kites."""
    h, w = img.shape[:2]
    for _ in range(int(rng.integers(1, 4)) if count is None else count):
        kind = rng.choice(["bird", "bird", "flock", "contrail", "power_line", "kite"])
        tone = tuple(float(v) for v in np.clip(rng.uniform(10, 70) + rng.normal(0, 5, 3), 0, 255))
        if kind in ("bird", "flock"):
            cx, cy = rng.uniform(0, w), rng.uniform(0, h)
            for _ in range(1 if kind == "bird" else int(rng.integers(3, 9))):
                x, y = cx + rng.normal(0, 40), cy + rng.normal(0, 40)
                s = math.exp(rng.uniform(math.log(2), math.log(25)))
                if rng.random() < 0.5:  # gliding: a dark "m" curve (two wings)
                    up = rng.uniform(-0.5, 0.5)
                    pts = np.array([[-1, up], [-0.5, -0.15], [0, 0.15], [0.5, -0.15], [1, up]]) * s
                    rot = rng.uniform(0, 2 * math.pi)
                    r = np.array([[math.cos(rot), -math.sin(rot)], [math.sin(rot), math.cos(rot)]])
                    pts = pts @ r.T + [x, y]
                    cv2.polylines(img, [np.round(pts * (1 << SHIFT)).astype(np.int32)], False, tone,
                                  max(1, int(s / 6)), cv2.LINE_AA, SHIFT)
                else:  # a blob with wings folded
                    cv2.ellipse(img, ((x, y), (s, s * rng.uniform(0.3, 0.6)), rng.uniform(0, 180)), tone, -1, cv2.LINE_AA)
        elif kind == "contrail":
            p0 = np.array([rng.uniform(0, w), rng.uniform(0, h)])
            d = rng.normal(0, 1, 2)
            d /= np.linalg.norm(d) + 1e-9
            p1 = p0 + d * rng.uniform(0.3, 1.5) * w
            trail = np.zeros((h, w), np.uint8)
            cv2.line(trail, tuple(int(v) for v in p0), tuple(int(v) for v in p1), 255, int(rng.integers(2, 10)), cv2.LINE_AA)
            trail = cv2.GaussianBlur(trail, (0, 0), rng.uniform(1, 4))
            a = trail.astype(np.float32)[..., None] / 255.0 * rng.uniform(0.3, 0.8)
            img[:] = np.clip(img * (1 - a) + 245 * a, 0, 255).astype(np.uint8)
            if rng.random() < 0.5:  # the aircraft at its head
                cv2.circle(img, tuple(int(v) for v in p0), int(rng.integers(1, 3)), (200, 200, 200), -1, cv2.LINE_AA)
        elif kind == "power_line":
            y0, y1, sag = rng.uniform(-0.2, 1.2) * h, rng.uniform(-0.2, 1.2) * h, rng.uniform(0, 0.1) * h
            xs = np.linspace(-10, w + 10, 40)
            for k in range(int(rng.integers(1, 4))):
                off = k * rng.uniform(8, 30)
                ys = y0 + (y1 - y0) * xs / w + sag * (1 - ((xs - w / 2) / (w / 2)) ** 2) + off
                pts = np.column_stack([xs, ys])
                if rng.random() < 0.5:
                    pts = pts[:, ::-1] * [w / h, h / w]  # a line across the other way
                cv2.polylines(img, [np.round(pts * (1 << SHIFT)).astype(np.int32)], False, tone, int(rng.integers(1, 3)),
                              cv2.LINE_AA, SHIFT)
        else:  # kite: a coloured diamond with a tail
            x, y, s = rng.uniform(0, w), rng.uniform(0, h), rng.uniform(6, 40)
            colour = tuple(int(v) for v in rng.integers(0, 256, 3))
            pts = np.array([[0, -1.3], [0.8, 0], [0, 1], [-0.8, 0]]) * s + [x, y]
            cv2.fillPoly(img, [np.round(pts * (1 << SHIFT)).astype(np.int32)], colour, cv2.LINE_AA, SHIFT)
            tail = np.array([[x, y + s], [x + s * 0.3, y + 2 * s], [x - s * 0.2, y + 3 * s]])
            cv2.polylines(img, [np.round(tail * (1 << SHIFT)).astype(np.int32)], False, tone, 1, cv2.LINE_AA, SHIFT)


def degrade(img: np.ndarray, rng: np.random.Generator, conditions: SkyConditions = TRAIN) -> np.ndarray:
    """Blur, motion blur, noise and JPEG artefacts (the pattern pipeline's camera model)."""
    return _camera_degrade(img, rng, conditions)
