"""The training data of the detectors: rendered scenes with their COCO labels, augmented (mosaic,
mirror, quarter turns, scale, HSV), seeded per (epoch, index), and the real frames mixed in. Needs torch."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch

from .augment import FILL, affine_window, hsv_jitter, mirror, turn
from .experiment import Experiment


class PatternDataset(torch.utils.data.Dataset):
    """Rendered scenes with their COCO labels; augmentation seeded per (epoch, index)."""

    def __init__(self, data_dir: Path, exp: Experiment, progress: bool = False, seed_offset: int = 0):
        self.dir = Path(data_dir)
        self.seed_offset = seed_offset  # another part of a mixture draws other augmentations
        coco = json.loads((self.dir / "annotations.json").read_text())
        self.files = {im["id"]: im["file_name"] for im in coco["images"]}
        self.heights = {im["id"]: int(im["height"]) for im in coco["images"]}
        self.widths = {im["id"]: int(im["width"]) for im in coco["images"]}
        self.ids = sorted(self.files)
        self.labels: dict[int, list] = {i: [] for i in self.ids}
        for a in coco["annotations"]:
            x, y, w, h = a["bbox"]
            self.labels[a["image_id"]].append((a["category_id"] - 1, x, y, x + w, y + h, a["iscrowd"]))
        self.exp = exp
        self.size = exp.input_size
        self.out_size = exp.train_size
        self.epoch = 0
        self.mosaic = True
        self.scenes = scene_cache(self, progress) if exp.cache_scenes else None

    def __len__(self) -> int:
        return len(self.ids)

    def _placement(self, k: int) -> tuple[float, int, int]:
        """Scene k's scale and offset into the input_size square: square scenes are resized, others
        letterboxed (centred, as the detector's letterbox)."""
        i = self.ids[k]
        w, h = self.widths[i], self.heights[i]
        scale = self.size / max(w, h)
        return scale, (self.size - int(round(w * scale))) // 2, (self.size - int(round(h * scale))) // 2

    def read_scene(self, k: int) -> np.ndarray:
        """Scene k decoded and resized (or letterboxed) to input_size."""
        path = self.dir / "images" / self.files[self.ids[k]]
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"{path}: not a readable image")
        if img.shape[0] == img.shape[1] == self.size:
            return img
        scale, px, py = self._placement(k)
        # enlarged as the detector's letterbox enlarges a window (linear), reduced by area
        nw, nh = int(round(img.shape[1] * scale)), int(round(img.shape[0] * scale))
        img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_LINEAR if scale > 1 else cv2.INTER_AREA)
        if (nw, nh) == (self.size, self.size):
            return img
        canvas = np.full((self.size, self.size, 3), FILL, np.uint8)
        canvas[py:py + nh, px:px + nw] = img
        return canvas

    def _load(self, k: int):
        i = self.ids[k]
        img = np.array(self.scenes[k]) if self.scenes is not None else self.read_scene(k)
        lab = np.array(self.labels[i], np.float32).reshape(-1, 6)
        scale, px, py = self._placement(k)
        lab[:, 1:5] *= scale  # the labels are in the scene's own pixels
        lab[:, [1, 3]] += px
        lab[:, [2, 4]] += py
        return img, lab

    def __getitem__(self, k: int):
        rng = np.random.default_rng([self.exp.seed, self.epoch, k + self.seed_offset])
        s = self.size
        if self.mosaic and rng.random() < self.exp.mosaic_probability:
            canvas = np.full((2 * s, 2 * s, 3), FILL, np.uint8)
            xc, yc = rng.uniform(0.5 * s, 1.5 * s, 2)
            labs = []
            for j, kk in enumerate([k, *rng.integers(0, len(self), 3)]):
                img, lab = self._load(int(kk))
                x0 = xc - s if j in (0, 2) else xc
                y0 = yc - s if j in (0, 1) else yc
                xi, yi = int(round(x0)), int(round(y0))
                dx0, dy0 = max(xi, 0), max(yi, 0)
                dx1, dy1 = min(xi + s, 2 * s), min(yi + s, 2 * s)
                canvas[dy0:dy1, dx0:dx1] = img[dy0 - yi:dy1 - yi, dx0 - xi:dx1 - xi]
                lab = lab.copy()
                lab[:, [1, 3]] += xi
                lab[:, [2, 4]] += yi
                labs.append(lab)
            scale = rng.uniform(*self.exp.scale_range) * self.exp.mosaic_scale
            centre = np.array([xc, yc])
            img, lab = canvas, np.concatenate(labs)
        else:
            img, lab = self._load(k)
            if rng.random() < 0.5:
                img, lab = mirror(img, lab)
            for _ in range(int(rng.integers(0, 4))):  # quarter turns keep boxes exact
                img, lab = turn(img, lab)
            scale = rng.uniform(*self.exp.scale_range)
            centre = np.array([s / 2, s / 2])
        # Out: a train_size window (smaller than the scenes: cheaper steps, same pixel scale).
        o = self.out_size
        shift = rng.uniform(-1, 1, 2) * self.exp.window_shift * s
        wanted = lab[lab[:, 5] == 0]
        if len(wanted) and self.exp.focus_probability and rng.random() < self.exp.focus_probability:
            # a window around one labelled object, which lands anywhere in its middle 70 %: in a frame
            # larger than the window, most windows would otherwise hold no object at all
            x1, y1, x2, y2 = wanted[int(rng.integers(len(wanted))), 1:5]
            centre = np.array([(x1 + x2) / 2, (y1 + y2) / 2])
            shift = rng.uniform(-FOCUS_SPREAD, FOCUS_SPREAD, 2) * o
        m = np.array([[scale, 0, o / 2 + shift[0] - scale * centre[0]], [0, scale, o / 2 + shift[1] - scale * centre[1]]])
        img, lab = affine_window(img, lab, m, o, self.exp.ignore_min_px, self.exp.label_min_px, self.exp.label_min_visible)
        img = hsv_jitter(img, rng, self.exp.hsv_gains)
        x = torch.from_numpy(img.transpose(2, 0, 1).astype(np.float32))
        return x, torch.from_numpy(lab)


def scene_cache(data: PatternDataset, progress: bool) -> np.ndarray:
    """The dataset's scenes decoded and resized once, memory-mapped from a file beside them (the
    loads repeat every epoch, four per mosaic): the same pixels as read_scene. Rebuilt when the annotations or the size change; written whole, then renamed."""
    from tqdm import tqdm

    key = {"annotations_sha256": hashlib.sha256((data.dir / "annotations.json").read_bytes()).hexdigest(),
           "size": data.size, "scenes": len(data)}
    path, meta = data.dir / f"scenes-{data.size}.npy", data.dir / f"scenes-{data.size}.json"
    if path.is_file() and meta.is_file() and json.loads(meta.read_text()) == key:
        return np.load(path, mmap_mode="r")
    meta.unlink(missing_ok=True)
    tmp = path.with_suffix(".tmp.npy")
    pixels = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=(len(data), data.size, data.size, 3))
    for k in tqdm(range(len(data)), desc=f"caching {data.dir.name} at {data.size} px", unit="img", disable=not progress):
        pixels[k] = data.read_scene(k)
    pixels.flush()
    del pixels
    tmp.replace(path)
    meta.write_text(json.dumps(key))
    return np.load(path, mmap_mode="r")


REAL_WINDOW_SHIFT = 0.35  # of the 640 px frame: a 256 px window's centre anywhere within 16 px of the frame's edge


REAL_FOCUS_PROBABILITY = 0.75  # the rest of the real windows fall anywhere: tree lines, fields, empty sky


FOCUS_SPREAD = 0.35  # of the window: where the object it is cut around lands


class MixedDataset(torch.utils.data.ConcatDataset):
    """The synthetic scenes and the real frames (each part `repeat` times, with other augmentations
    each time), one epoch over all; epoch and mosaic reach every part."""

    def __init__(self, parts: list[PatternDataset]):
        super().__init__(parts)
        self.parts = parts

    def __setattr__(self, name, value):
        if name in ("epoch", "mosaic"):
            for part in self.parts:
                setattr(part, name, value)
        super().__setattr__(name, value)


def training_data(exp: Experiment, progress: bool) -> PatternDataset | MixedDataset:
    """The experiment's scenes, and its real frames where it has them (exp.real_data)."""
    synthetic = PatternDataset(exp.data_dir, exp, progress)
    if exp.real_data is None:
        return synthetic
    from .drone_real import ensure_split

    split = ensure_split(exp.real_data, exp.data_dir.parent, progress)
    # windows from anywhere in the larger frame, not only around its centre
    # (no mosaic there: four 640 px frames under a 256 px window would leave it mostly empty)
    real = replace(exp, input_size=exp.real_input_size, cache_scenes=False, window_shift=REAL_WINDOW_SHIFT,
                   mosaic_probability=0.0, focus_probability=REAL_FOCUS_PROBABILITY)
    offset = len(synthetic)
    parts = [PatternDataset(split.train, real, progress, seed_offset=offset * (1 + r)) for r in range(exp.real_repeat)]
    return MixedDataset([synthetic, *parts])


def collate(batch):
    return torch.stack([b[0] for b in batch]), [b[1] for b in batch]
