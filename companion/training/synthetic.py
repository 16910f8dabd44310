"""Copy-paste synthetic scenes of the pattern pad, labelled from the rendering (the A-YOLOX paper's §3.1).

Each scene pastes the printed pad, through a random camera pose (scale, position, rotation,
tilt), onto a background: procedural ground, or a photograph that scikit-image ships. Three
kinds of view, as in the paper: high (the outer pattern only is big enough to see), low (both)
and ultra-low (the camera inside the pad: small patterns only). Then occluders, shadows, sun
glare, low light, blur, noise and JPEG artefacts. Labels are the boxes of the patterns' rings
(class `pad` for the outer one, `marker` for the small ones), written as COCO JSON.

A pattern too small or too hidden to be fairly asked for is written as a crowd (ignore) region:
COCO evaluation neither rewards nor penalises a detection there.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from functools import cache, lru_cache
from pathlib import Path

import cv2
import numpy as np

from ..assets import sample_photo
from ..pads import PatternPadGeometry

CLASSES = ("pad", "marker")
IMAGE_SIZE = 320
# A ring is labelled when at least this fraction of it is visible and its diameter is at least
# LABEL_MIN_PX; between IGNORE_MIN_* and those, it is an ignore region.
LABEL_MIN_VISIBLE = 0.6
IGNORE_MIN_VISIBLE = 0.25
LABEL_MIN_PX = 6.0
IGNORE_MIN_PX = 3.0
TEXTURE_PX = 2048
BACKGROUND_PHOTOS = ("grass", "gravel", "brick", "rocket", "coffee", "astronaut", "chelsea", "motorcycle_left",
                     "camera", "coins", "moon", "horse", "page", "text", "color", "hubble_deep_field")


@dataclass(frozen=True)
class SceneConditions:
    """How hard the scenes are. The test set uses HARD_CONDITIONS and another seed."""

    max_tilt_deg: float = 35.0
    view_mix: tuple[float, float, float] = (0.4, 0.35, 0.25)  # high, low, ultra-low
    second_pad_probability: float = 0.1
    occlusion_probability: float = 0.25
    shadow_probability: float = 0.3
    glare_probability: float = 0.1
    low_light_probability: float = 0.15
    max_blur_sigma: float = 1.2
    motion_blur_probability: float = 0.15
    max_noise_sigma: float = 6.0
    jpeg_probability: float = 0.5
    min_jpeg_quality: int = 35
    distractor_probability: float = 0.5


TRAIN_CONDITIONS = SceneConditions()
HARD_CONDITIONS = replace(TRAIN_CONDITIONS, max_tilt_deg=40.0, occlusion_probability=0.35, shadow_probability=0.45,
                          glare_probability=0.2, low_light_probability=0.25, max_blur_sigma=1.6,
                          motion_blur_probability=0.25, max_noise_sigma=9.0, jpeg_probability=0.7, min_jpeg_quality=25)


@dataclass(frozen=True)
class Label:
    category: int  # index into CLASSES
    box: tuple[float, float, float, float]  # x, y, w, h in pixels (COCO)
    ignore: bool


# --------------------------------------------------------------------------- backgrounds


@cache
def _photo(name: str) -> np.ndarray:
    """A background from scikit-image's sample photographs (skimage.data), as 8-bit BGR. The
    same pixels as the files read with OpenCV, except `horse`: skimage.data gives its silhouette
    thresholded, without the file's anti-aliased edge."""
    return sample_photo(name)


def _procedural_ground(rng: np.random.Generator, size: int) -> np.ndarray:
    coarse = cv2.resize(rng.normal(0, 1, (size // 16 + 2, size // 16 + 2)).astype(np.float32), (size, size),
                        interpolation=cv2.INTER_CUBIC)
    fine = cv2.GaussianBlur(rng.normal(0, 1, (size, size)).astype(np.float32), (0, 0), rng.uniform(0.5, 2.0))
    g = rng.uniform(0.3, 0.8) * coarse + rng.uniform(0.2, 0.6) * fine
    base = np.array(rng.choice([(70, 120, 90), (90, 95, 100), (60, 90, 120), (140, 140, 140), (40, 60, 70), (150, 170, 180)]))
    base = base + rng.normal(0, 15, 3)
    amp = rng.uniform(10, 40, 3)
    img = base[None, None, :] + g[..., None] * amp[None, None, :]
    if rng.random() < 0.3:  # paving: a grid of joints
        step = int(rng.integers(12, 60))
        img[::step, :, :] *= 0.6
        img[:, ::step, :] *= 0.6
    return np.clip(img, 0, 255).astype(np.uint8)


def _photo_crop(rng: np.random.Generator, size: int) -> np.ndarray:
    photo = _photo(str(rng.choice(BACKGROUND_PHOTOS)))
    fit = size / min(photo.shape[:2])  # the smallest scale that still covers the crop
    scale = max(rng.uniform(0.5, 2.0) * fit, fit)
    img = cv2.resize(photo, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    y = int(rng.integers(0, img.shape[0] - size + 1))
    x = int(rng.integers(0, img.shape[1] - size + 1))
    crop = img[y:y + size, x:x + size]
    crop = np.rot90(crop, int(rng.integers(0, 4)))
    return np.ascontiguousarray(crop[:, ::-1] if rng.random() < 0.5 else crop)


def _distractors(img: np.ndarray, rng: np.random.Generator) -> None:
    """Circles, rings, squares and lines that are not the pad (hard negatives)."""
    s = img.shape[0]
    for _ in range(int(rng.integers(1, 7))):
        colour = tuple(int(v) for v in (rng.integers(0, 60, 3) if rng.random() < 0.5 else rng.integers(150, 256, 3)))
        c = (int(rng.integers(0, s)), int(rng.integers(0, s)))
        r = int(rng.integers(3, s // 4))
        kind = rng.integers(0, 4)
        if kind == 0:
            cv2.circle(img, c, r, colour, -1 if rng.random() < 0.5 else int(rng.integers(1, 6)), cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, (c[0] - r, c[1] - r), (c[0] + r, c[1] + r), colour,
                          -1 if rng.random() < 0.5 else int(rng.integers(1, 6)), cv2.LINE_AA)
        elif kind == 2:
            e = (int(rng.integers(0, s)), int(rng.integers(0, s)))
            cv2.line(img, c, e, colour, int(rng.integers(1, 8)), cv2.LINE_AA)
        else:
            pts = rng.integers(0, s, (int(rng.integers(3, 7)), 2)).astype(np.int32)
            cv2.fillPoly(img, [pts], colour, cv2.LINE_AA)


def background(rng: np.random.Generator, size: int, conditions: SceneConditions) -> np.ndarray:
    img = _photo_crop(rng, size) if rng.random() < 0.5 else _procedural_ground(rng, size)
    if rng.random() < conditions.distractor_probability:
        _distractors(img, rng)
    return img


# --------------------------------------------------------------------------- the pad, through a camera


@lru_cache(maxsize=4)
def _pad_pyramid(size_m: float) -> tuple[np.ndarray, ...]:
    levels = [PatternPadGeometry(size_m).draw(TEXTURE_PX / size_m)]
    while levels[-1].shape[0] > 16:
        levels.append(cv2.pyrDown(levels[-1]))
    return tuple(levels)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    r, _ = cv2.Rodrigues(np.asarray(axis, float) * angle)
    return r


@dataclass(frozen=True)
class PadPose:
    """The pad in the camera frame of a pinhole camera with matrix k (for one scene)."""

    k: np.ndarray
    rotation: np.ndarray  # camera from pad
    translation: np.ndarray  # pad origin in the camera frame

    def project(self, points_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.column_stack([points_xy, np.zeros(len(points_xy))]) @ self.rotation.T + self.translation
        z = p[:, 2]
        uv = (p[:, :2] / np.maximum(z, 1e-6)[:, None]) * [self.k[0, 0], self.k[1, 1]] + [self.k[0, 2], self.k[1, 2]]
        return uv, z


def random_pose(rng: np.random.Generator, geometry: PatternPadGeometry, size: int, view: str,
                conditions: SceneConditions) -> PadPose:
    f = size / (2 * math.tan(math.radians(35))) * rng.uniform(0.8, 1.25)
    k = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])
    ring_d = 2 * geometry.pad_ring_radius_m
    if view == "high":
        d_px = math.exp(rng.uniform(math.log(7), math.log(70)))
    elif view == "low":
        d_px = math.exp(rng.uniform(math.log(70), math.log(300)))
    else:
        d_px = math.exp(rng.uniform(math.log(300), math.log(1400)))
    distance = f * ring_d / d_px
    tilt = math.radians(rng.uniform(0, conditions.max_tilt_deg))
    az = rng.uniform(0, 2 * math.pi)
    rot = _rotation([math.cos(az), math.sin(az), 0.0], tilt) @ _rotation([0, 0, 1.0], rng.uniform(0, 2 * math.pi))
    if view == "ultra_low":
        # The camera looks at a point inside the pad, so the small patterns are in view.
        target = rng.uniform(-0.3, 0.3, 2) * geometry.size_m
        centre_uv = np.array([size / 2, size / 2]) + rng.uniform(-0.2, 0.2, 2) * size
        ray = np.linalg.inv(k) @ np.array([*centre_uv, 1.0])
        t = ray / np.linalg.norm(ray) * distance - rot @ np.array([*target, 0.0])
    else:
        margin = 0.0 if view == "high" else -0.25
        u, v = rng.uniform(margin * size, (1 - margin) * size, 2)
        ray = np.linalg.inv(k) @ np.array([u, v, 1.0])
        t = ray / np.linalg.norm(ray) * distance
    return PadPose(k, rot, t)


def pad_corners(geometry: PatternPadGeometry) -> np.ndarray:
    """The printed sheet's corners in the pad's plane (m), in order round it."""
    return np.array([[1, -1], [1, 1], [-1, 1], [-1, -1]], float) * geometry.size_m / 2


def paste_pad(img: np.ndarray, pose: PadPose, geometry: PatternPadGeometry, rng: np.random.Generator) -> bool:
    """Warp the printed pad into img; False if the pose puts it behind or edge-on to the camera."""
    size_m = geometry.size_m
    _, z = pose.project(pad_corners(geometry))
    if np.any(z < 0.05):
        return False
    levels = _pad_pyramid(size_m)
    px_per_m_image = pose.k[0, 0] / float(np.linalg.norm(pose.translation))
    level = int(np.clip(math.floor(math.log2(max(TEXTURE_PX / size_m / px_per_m_image, 1.0))), 0, len(levels) - 1))
    tex = levels[level]
    kp = tex.shape[0] / size_m
    pad_from_tex = np.array([[0.0, -1 / kp, size_m / 2], [1 / kp, 0.0, -size_m / 2], [0.0, 0.0, 1.0]])
    h = pose.k @ np.column_stack([pose.rotation[:, 0], pose.rotation[:, 1], pose.translation]) @ pad_from_tex
    black, white = rng.uniform(5, 60), rng.uniform(170, 255)
    tint = rng.normal(0, 8, 3)
    grey = tex.astype(np.float32) / 255.0
    colour = np.clip((black + (white - black) * grey)[..., None] + tint[None, None, :], 0, 255).astype(np.uint8)
    cv2.warpPerspective(colour, h, (img.shape[1], img.shape[0]), dst=img, flags=cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_TRANSPARENT)
    return True


def pad_footprint(pose: PadPose, geometry: PatternPadGeometry, size: int) -> np.ndarray:
    """The image pixels (size x size, bool) that the printed pad covers."""
    uv, _ = pose.project(pad_corners(geometry))
    mask = np.zeros((size, size), np.uint8)
    cv2.fillPoly(mask, [np.round(uv).astype(np.int32)], 1)
    return mask > 0


def scene_labels(poses: list[PadPose], geometry: PatternPadGeometry, size: int, occluded: np.ndarray | None) -> list[Label]:
    """The rings' labels of the pads pasted in this order: a pad pasted later lies on top, so what
    it covers of an earlier one is hidden as the occluders are (occluded: their mask, or None)."""
    labels = []
    for i, pose in enumerate(poses):
        hidden = occluded
        for later in poses[i + 1:]:
            cover = pad_footprint(later, geometry, size)
            hidden = cover if hidden is None else hidden | cover
        labels += ring_labels(pose, geometry, size, hidden)
    return labels


def _ring_samples(radius: float, n_r: int = 6, n_a: int = 16) -> np.ndarray:
    """Points over a disc (for visibility) and on its rim (for the box)."""
    rr, aa = np.meshgrid(np.linspace(0.15, 1.0, n_r) * radius, np.linspace(0, 2 * np.pi, n_a, endpoint=False))
    return np.column_stack([(rr * np.cos(aa)).ravel(), (rr * np.sin(aa)).ravel()])


RIM = np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 48, endpoint=False)), np.sin(np.linspace(0, 2 * np.pi, 48, endpoint=False))])


def ring_labels(pose: PadPose, geometry: PatternPadGeometry, size: int, occluded: np.ndarray | None) -> list[Label]:
    rings = [(0, np.zeros(2), geometry.pad_ring_radius_m)]
    rings += [(1, c, geometry.marker_ring_radius_m) for c in geometry.marker_centres_m]
    labels = []
    for cat, centre, radius in rings:
        rim, _ = pose.project(centre + RIM * radius)
        x0, y0 = rim.min(axis=0)
        x1, y1 = rim.max(axis=0)
        diameter = max(x1 - x0, y1 - y0)
        cx0, cy0, cx1, cy1 = max(x0, 0.0), max(y0, 0.0), min(x1, float(size)), min(y1, float(size))
        if cx1 <= cx0 or cy1 <= cy0 or diameter < IGNORE_MIN_PX:
            continue
        pts, _ = pose.project(centre + _ring_samples(radius))
        inside = (pts[:, 0] >= 0) & (pts[:, 0] < size) & (pts[:, 1] >= 0) & (pts[:, 1] < size)
        visible = inside.copy()
        if occluded is not None and inside.any():
            ij = pts[inside].astype(int)
            visible[inside] = ~occluded[ij[:, 1], ij[:, 0]]
        frac = float(visible.mean())
        if frac < IGNORE_MIN_VISIBLE:
            continue
        box = (cx0, cy0, cx1 - cx0, cy1 - cy0)
        labels.append(Label(cat, box, ignore=frac < LABEL_MIN_VISIBLE or diameter < LABEL_MIN_PX))
    return labels


# --------------------------------------------------------------------------- image conditions


def _occluders(img: np.ndarray, rng: np.random.Generator, near: np.ndarray) -> np.ndarray:
    """Blobs over part of the pad (a foot, a leaf, a bag); returns the covered mask."""
    s = img.shape[0]
    mask = np.zeros((s, s), np.uint8)
    for _ in range(int(rng.integers(1, 4))):
        c = near + rng.normal(0, 0.15 * s, 2)
        r = rng.uniform(0.03, 0.2) * s
        n = int(rng.integers(3, 9))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = r * rng.uniform(0.5, 1.0, n)
        pts = np.column_stack([c[0] + rad * np.cos(ang), c[1] + rad * np.sin(ang)]).astype(np.int32)
        cv2.fillPoly(mask, [pts], 1)
    if rng.random() < 0.5:
        fill = _procedural_ground(rng, s)
    else:
        fill = np.empty_like(img)
        fill[:] = rng.integers(0, 256, 3)
    img[mask > 0] = fill[mask > 0]
    return mask > 0


def _lighting(img: np.ndarray, rng: np.random.Generator, c: SceneConditions) -> np.ndarray:
    s = img.shape[0]
    f = img.astype(np.float32)
    gain = rng.uniform(0.15, 0.4) if rng.random() < c.low_light_probability else rng.uniform(0.6, 1.4)
    yy, xx = np.mgrid[0:s, 0:s].astype(np.float32) / s
    ang = rng.uniform(0, 2 * np.pi)
    gradient = 1.0 + rng.uniform(-0.3, 0.3) * ((xx - 0.5) * math.cos(ang) + (yy - 0.5) * math.sin(ang))
    f *= (gain * gradient)[..., None]
    if rng.random() < c.shadow_probability:
        shade = np.zeros((s, s), np.float32)
        pts = rng.integers(-s // 2, s + s // 2, (int(rng.integers(3, 6)), 2)).astype(np.int32)
        cv2.fillPoly(shade, [pts], 1.0)
        shade = cv2.GaussianBlur(shade, (0, 0), rng.uniform(1, 6))
        f *= (1.0 - rng.uniform(0.3, 0.65) * shade)[..., None]
    if rng.random() < c.glare_probability:
        glare = np.zeros((s, s), np.float32)
        cv2.circle(glare, (int(rng.integers(0, s)), int(rng.integers(0, s))), int(rng.uniform(0.05, 0.3) * s), 1.0, -1)
        glare = cv2.GaussianBlur(glare, (0, 0), rng.uniform(5, 25))
        f += (rng.uniform(80, 220) * glare)[..., None]
    return np.clip(f, 0, 255).astype(np.uint8)


def degrade(img: np.ndarray, rng: np.random.Generator, c) -> np.ndarray:
    """Blur, motion blur, noise and JPEG artefacts. c: any conditions with max_blur_sigma,
    motion_blur_probability, max_noise_sigma, jpeg_probability and min_jpeg_quality."""
    sigma = rng.uniform(0, c.max_blur_sigma)
    if sigma > 0.3:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    if rng.random() < c.motion_blur_probability:
        n = int(rng.integers(3, 9))
        kernel = np.zeros((n, n), np.float32)
        kernel[n // 2, :] = 1.0 / n
        rot = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), rng.uniform(0, 180), 1.0)
        kernel = cv2.warpAffine(kernel, rot, (n, n))
        img = cv2.filter2D(img, -1, kernel / max(kernel.sum(), 1e-6))
    noise = rng.uniform(0, c.max_noise_sigma)
    if noise > 0.5:
        img = np.clip(img.astype(np.float32) + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)
    if rng.random() < c.jpeg_probability:
        q = int(rng.integers(c.min_jpeg_quality, 96))
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, q])
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return img


DEFAULT_PAD = PatternPadGeometry()


def render_scene(rng: np.random.Generator, geometry: PatternPadGeometry = DEFAULT_PAD,
                 conditions: SceneConditions = TRAIN_CONDITIONS, size: int = IMAGE_SIZE) -> tuple[np.ndarray, list[Label]]:
    """One labelled scene."""
    img = background(rng, size, conditions)
    view = str(rng.choice(["high", "low", "ultra_low"], p=np.asarray(conditions.view_mix) / sum(conditions.view_mix)))
    poses = []
    for _ in range(2 if view == "high" and rng.random() < conditions.second_pad_probability else 1):
        for _attempt in range(10):
            pose = random_pose(rng, geometry, size, view, conditions)
            if paste_pad(img, pose, geometry, rng):
                poses.append(pose)
                break
    occluded = None
    if poses and rng.random() < conditions.occlusion_probability:
        uv, _ = poses[0].project(np.zeros((1, 2)))
        occluded = _occluders(img, rng, np.clip(uv[0], 0, size - 1))
    labels = scene_labels(poses, geometry, size, occluded)
    img = degrade(_lighting(img, rng, conditions), rng, conditions)
    return img, labels


# --------------------------------------------------------------------------- datasets on disk


def write_dataset(out_dir: Path, images: int, seed: int, conditions: SceneConditions = TRAIN_CONDITIONS,
                  size: int = IMAGE_SIZE, progress: bool = True) -> Path:
    """Render `images` scenes into out_dir/images/ and their labels into out_dir/annotations.json (COCO)."""
    info = {"description": "companion pattern-pad synthetic scenes", "seed": seed,
            "conditions": conditions.__dict__ | {"view_mix": list(conditions.view_mix)}}
    return write_coco(out_dir, images, seed, lambda rng: render_scene(rng, conditions=conditions, size=size), CLASSES, info,
                      progress)


def write_coco(out_dir: Path, images: int, seed: int, render, classes: tuple[str, ...], info: dict,
               progress: bool = True) -> Path:
    """Render `images` scenes with render(rng) -> (BGR image, [Label]) from one seeded generator
    into out_dir/images/ and their labels into out_dir/annotations.json (COCO)."""
    from tqdm import tqdm

    rng = np.random.default_rng(seed)

    def records():
        for i in tqdm(range(images), desc=f"rendering {Path(out_dir).name}", unit="img", disable=not progress):
            img, labels = render(rng)
            yield f"{i:06d}", img, [(lab.category, lab.box, lab.ignore) for lab in labels]

    return write_coco_records(out_dir, records(), classes, info)


def write_coco_records(out_dir: Path, records, classes: tuple[str, ...], info: dict) -> Path:
    """Images and labels from records, (name, BGR image, [(category, (x, y, w, h), ignore)]), into
    out_dir/images/NAME.jpg and out_dir/annotations.json (COCO; ignore labels are crowd regions)."""
    out_dir = Path(out_dir)
    (out_dir / "images").mkdir(parents=True, exist_ok=True)
    coco = {"info": info, "images": [], "annotations": [],
            "categories": [{"id": i + 1, "name": n} for i, n in enumerate(classes)]}
    for i, (stem, img, labels) in enumerate(records):
        name = f"{stem}.jpg"
        cv2.imwrite(str(out_dir / "images" / name), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        coco["images"].append({"id": i + 1, "file_name": name, "width": int(img.shape[1]), "height": int(img.shape[0])})
        for category, box, ignore in labels:
            x, y, w, h = (round(float(v), 2) for v in box)
            coco["annotations"].append({"id": len(coco["annotations"]) + 1, "image_id": i + 1, "category_id": category + 1,
                                        "bbox": [x, y, w, h], "area": round(w * h, 2), "iscrowd": int(ignore)})
    path = out_dir / "annotations.json"
    path.write_text(json.dumps(coco))
    return path
