"""Real frames of drones seen from the ground (datasets/drone-real-train), split honestly.

The export (Svanström's Drone-detection-dataset through Roboflow, CC BY 4.0; see the folder's
README) stretched each 640x480 frame to 416x416 and holds every source frame about three times,
flipped, cropped (up to 34 %) and rotated (up to 30 deg), under names that no longer say which
copies belong together. So:

- each image is resized back to 640x480, the camera's own aspect and pixel scale;
- images are grouped by their colour distribution (an HSV histogram over the pixels that are not
  the rotation's black fill), linked by average linkage up to GROUP_DISTANCE: a group is a
  stretch of video under one sky. Whole groups go to the validation split (seeded) until it holds
  VAL_SHARE of the images; the rest train;
- the colour groups do not hold a frame's copies together: a rotation or a crop moves the
  histogram by 0.10-0.54, more than the distance between neighbouring frames (0.05-0.09). So each
  validation frame is also looked for in the training frames (CopyFinder: SIFT features, a
  RANSAC similarity transform, and the drone where that transform puts it, which tells a copy of
  the same moment from another frame of a fixed camera's video). Of the 578 frames of the
  validation groups, 427 had such a copy in training. They leave the validation split and do
  not join the training one, which stays as it was: 151 frames remain for validation. The
  search found 47 of 55 random flipped, rotated and cropped copies of training frames (85 %);
  it misses frames of nearly empty sky, too poor in features to register;
- the validation frames, with each drone painted out (OpenCV inpainting over its box, grown by
  a margin), make the drone-free set: the false alarms per frame on real sky and ground.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import ModelFileError
from .synthetic import write_coco_records

FRAME = (640, 480)  # the source camera's frame, width x height
SPLIT_RULE = 2  # bumped when the rule changes, so that ensure_split writes the split again
GROUP_DISTANCE = 0.10  # Hellinger-like distance between the square-rooted histograms
HIST_BINS = (12, 6, 6)  # hue, saturation, value
VAL_SHARE = 0.2
SPLIT_SEED = 7
FILL_BLACK = 8  # pixels at or below this (all channels) are the rotation's fill
INPAINT_MARGIN = 0.6  # the box grown by this share of its size on each side before it is painted out
LABEL_MIN_PX = 4.0
COPY_FEATURES = 300  # SIFT keypoints per frame
COPY_NEIGHBOURS = 8  # nearest training features each feature votes for
COPY_CANDIDATES = 12  # training frames with the most votes, checked by RANSAC
COPY_MIN_INLIERS = 15  # a registration this well supported is the same scene
COPY_RATIO = 0.75  # Lowe's ratio test
COPY_REPROJ_PX = 4.0
COPY_DRONE_PX = 6.0  # the drone within this (or half its width) of where the registration puts it


@dataclass(frozen=True)
class RealSplit:
    train: Path
    val: Path
    empty: Path
    groups: int
    val_groups: int


def source_items(source: Path) -> list[tuple[Path, np.ndarray]]:
    """(image, boxes [n, 4] as x, y, w, h in 640x480 pixels) for every image of the export."""
    source = Path(source)
    images = sorted((source / "images").glob("*.jpg"), key=lambda p: (len(p.stem), p.stem))
    if not images:
        raise ModelFileError(f"{source}/images: no .jpg images (the real drone frames: datasets/drone-real-train)")
    items = []
    for img in images:
        label = source / "labels" / f"label_{img.stem}.txt"
        rows = []
        text = label.read_text() if label.is_file() else ""
        for n, line in enumerate(text.splitlines(), 1):
            parts = line.split()
            if not parts:
                continue
            try:
                _, cx, cy, w, h = (float(v) for v in parts)
            except ValueError:
                raise ModelFileError(f"{label}: line {n}: expected 'class cx cy w h', got {line!r}") from None
            rows.append(((cx - w / 2) * FRAME[0], (cy - h / 2) * FRAME[1], w * FRAME[0], h * FRAME[1]))
        items.append((img, np.array(rows, float).reshape(-1, 4)))
    return items


def read_frame(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ModelFileError(f"{path}: not a readable image")
    return cv2.resize(img, FRAME, interpolation=cv2.INTER_LINEAR)


def colour_signature(img: np.ndarray) -> np.ndarray:
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    mask = (img.max(axis=2) > FILL_BLACK).astype(np.uint8)
    hist = cv2.calcHist([hsv], [0, 1, 2], mask, list(HIST_BINS), [0, 180, 0, 256, 0, 256]).ravel()
    return np.sqrt(hist / max(hist.sum(), 1.0))


def group_ids(signatures: np.ndarray) -> np.ndarray:
    from scipy.cluster.hierarchy import fcluster, linkage

    return fcluster(linkage(signatures, "average"), GROUP_DISTANCE, "distance")


def choose_val_groups(groups: np.ndarray, seed: int = SPLIT_SEED, share: float = VAL_SHARE) -> set[int]:
    rng = np.random.default_rng(seed)
    ids, counts = np.unique(groups, return_counts=True)
    chosen, total = set(), 0
    for k in rng.permutation(len(ids)):
        if total >= share * len(groups):
            break
        chosen.add(int(ids[k]))
        total += int(counts[k])
    return chosen


class CopyFinder:
    """Finds, among the training frames, an augmented copy (flipped, cropped, rotated) of the same
    moment as a given frame: many SIFT features registered by one similarity transform (RANSAC),
    and the drone where that transform puts it. A fixed camera's other frames register onto the
    same background too, but their drone is elsewhere (unless it hovered: then they are as good as
    a copy for a detector)."""

    def __init__(self, frames: list[np.ndarray], boxes: list[np.ndarray]):
        cv2.setRNGSeed(0)  # FLANN's trees are randomised
        self._sift = cv2.SIFT_create(nfeatures=COPY_FEATURES)
        self._boxes = boxes
        self._points, self._descriptors = zip(*(self._features(f) for f in frames)) if frames else ((), ())
        owners = [np.full(len(d), k) for k, d in enumerate(self._descriptors)]
        self._owner = np.concatenate(owners) if owners else np.zeros(0, int)
        self._index = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 32})
        self._index.add([np.vstack(self._descriptors)])
        self._index.train()

    def _features(self, img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        kp, des = self._sift.detectAndCompute(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), None)
        if des is None:
            return np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32)
        return np.array([k.pt for k in kp], np.float32), des

    def copy_of(self, img: np.ndarray, boxes: np.ndarray) -> int | None:
        """The index of a training frame holding a copy of img's moment, or None."""
        if not len(boxes):
            return None
        cx, cy = boxes[0, 0] + boxes[0, 2] / 2, boxes[0, 1] + boxes[0, 3] / 2
        tolerance = max(COPY_DRONE_PX, 0.5 * boxes[0, 2])
        for flipped in (False, True):  # SIFT is not mirror-invariant; a turn by 180 deg covers the vertical flip
            points, des = self._features(cv2.flip(img, 1) if flipped else img)
            if len(des) < 8:
                continue
            drone = np.array([FRAME[0] - 1 - cx if flipped else cx, cy, 1.0])
            # each feature votes for the frames of its nearest neighbours: no ratio test here, since
            # the other frames of a fixed camera's video hold near-identical features
            near = [m.trainIdx for ms in self._index.knnMatch(des, k=COPY_NEIGHBOURS) for m in ms]
            votes = np.bincount(self._owner[near], minlength=len(self._descriptors))
            for k in np.argsort(-votes, kind="stable")[:COPY_CANDIDATES]:
                if votes[k] >= 8 and len(self._boxes[k]) and self._registers(points, des, k, drone, tolerance):
                    return int(k)
        return None

    def _registers(self, points, des, k, drone, tolerance) -> bool:
        if len(self._descriptors[k]) < 8:
            return False
        pairs = [m for m in cv2.BFMatcher().knnMatch(des, self._descriptors[k], k=2) if len(m) == 2]
        good = [a for a, b in pairs if a.distance < COPY_RATIO * b.distance]
        if len(good) < COPY_MIN_INLIERS:
            return False
        M, inliers = cv2.estimateAffinePartial2D(points[[g.queryIdx for g in good]], self._points[k][[g.trainIdx for g in good]],
                                                 method=cv2.RANSAC, ransacReprojThreshold=COPY_REPROJ_PX)
        if M is None or int(inliers.sum()) < COPY_MIN_INLIERS:
            return False
        centres = self._boxes[k][:, :2] + self._boxes[k][:, 2:] / 2
        return bool(np.min(np.hypot(*(centres - M @ drone).T)) < tolerance)


def paint_out(img: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    mask = np.zeros(img.shape[:2], np.uint8)
    for x, y, w, h in boxes:
        mx, my = INPAINT_MARGIN * w + 2, INPAINT_MARGIN * h + 2
        cv2.rectangle(mask, (int(x - mx), int(y - my)), (int(np.ceil(x + w + mx)), int(np.ceil(y + h + my))), 255, -1)
    return cv2.inpaint(img, mask, 5, cv2.INPAINT_TELEA) if mask.any() else img


def write_split(source: Path, out_root: Path, progress: bool = True) -> RealSplit:
    """The train, val and drone-free (val, painted out) COCO folders under out_root."""
    from tqdm import tqdm

    items = source_items(source)
    frames = [read_frame(p) for p, _ in tqdm(items, desc="reading the real frames", unit="img", disable=not progress)]
    groups = group_ids(np.array([colour_signature(f) for f in frames]))
    val_groups = choose_val_groups(groups)
    in_val = [int(g) in val_groups for g in groups]
    train = [k for k, v in enumerate(in_val) if not v]
    finder = CopyFinder([frames[k] for k in train], [items[k][1] for k in train])
    copied = {k for k, v in enumerate(tqdm(in_val, desc="looking for copies of the validation frames", unit="img",
                                           disable=not progress))
              if v and finder.copy_of(frames[k], items[k][1]) is not None}
    info = {"description": "real drones seen from the ground (Drone-detection-dataset, F. Svanstrom, via Roboflow; CC BY 4.0)",
            "source": str(source), "frame": list(FRAME), "group_distance": GROUP_DISTANCE, "groups": int(len(set(groups))),
            "val_groups": sorted(val_groups), "split_seed": SPLIT_SEED,
            "split_rule": SPLIT_RULE, "val_left_out_as_copies": sorted(items[k][0].stem for k in copied)}
    out_root = Path(out_root)
    split = RealSplit(out_root / "drone_real_train", out_root / "drone_real_val", out_root / "drone_real_empty",
                      int(len(set(groups))), len(val_groups))

    def records(val: bool, empty: bool):
        for k, ((path, boxes), frame, g) in enumerate(zip(items, frames, groups)):
            if (int(g) in val_groups) != val or k in copied:
                continue
            if empty:
                yield path.stem, paint_out(frame, boxes), []
            else:
                yield path.stem, frame, [(0, tuple(b), bool(max(b[2], b[3]) < LABEL_MIN_PX)) for b in boxes]

    write_coco_records(split.train, records(False, False), ("drone",), {**info, "split": "train"})
    write_coco_records(split.val, records(True, False), ("drone",), {**info, "split": "val"})
    write_coco_records(split.empty, records(True, True), ("drone",), {**info, "split": "val, drones painted out"})
    return split


def ensure_split(source: Path, out_root: Path, progress: bool = True) -> RealSplit:
    """The split, written once (again when the source or the split rule changes)."""
    out_root = Path(out_root)
    split = RealSplit(out_root / "drone_real_train", out_root / "drone_real_val", out_root / "drone_real_empty", 0, 0)
    try:
        info = json.loads((split.empty / "annotations.json").read_text())["info"]
        if (info.get("source") == str(source) and info.get("group_distance") == GROUP_DISTANCE
                and info.get("split_seed") == SPLIT_SEED
                and info.get("split_rule") == SPLIT_RULE and (split.train / "annotations.json").is_file()
                and (split.val / "annotations.json").is_file()):
            return RealSplit(split.train, split.val, split.empty, info["groups"], len(info["val_groups"]))
    except (OSError, ValueError, KeyError):
        pass
    return write_split(source, out_root, progress)
