"""Training of the pattern-pad detector on CPU, and its ONNX export (the A-YOLOX paper's §3.2).

YOLOX's recipe at a small scale: SimOTA label assignment, IoU loss for the boxes and binary
cross-entropy for objectness and classes, mosaic and colour augmentation (mosaic off for the
last epochs), an exponential moving average of the weights, a cosine learning rate after a
warm-up. Everything is seeded: the same command gives the same model. Needs torch.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from dataclasses import MISSING, asdict, fields, replace
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..errors import ModelFileError
from .augment import FILL, affine_window, hsv_jitter, mirror, turn
from .experiment import Experiment, write_training_set
from .network import VARIANTS, PatternDetector, conv_bn_pairs, fold_batchnorm, freeze_batchnorm, grids, parameter_count

log = logging.getLogger("companion.training")

CENTRE_RADIUS_STRIDES = 2.5
IOU_COST_WEIGHT = 3.0
BOX_LOSS_WEIGHT = 5.0
DYNAMIC_K_CANDIDATES = 10


# --------------------------------------------------------------------------- data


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


# --------------------------------------------------------------------------- loss


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU of xyxy boxes, [len(a), len(b)]."""
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area_a = (a[:, 2:] - a[:, :2]).clamp(min=0).prod(-1)
    area_b = (b[:, 2:] - b[:, :2]).clamp(min=0).prod(-1)
    return inter / (area_a[:, None] + area_b[None, :] - inter + 1e-9)


def giou_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    lt = torch.maximum(pred[:, :2], target[:, :2])
    rb = torch.minimum(pred[:, 2:], target[:, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    union = (pred[:, 2:] - pred[:, :2]).clamp(min=0).prod(-1) + (target[:, 2:] - target[:, :2]).prod(-1) - inter
    iou = inter / (union + 1e-9)
    enclose = (torch.maximum(pred[:, 2:], target[:, 2:]) - torch.minimum(pred[:, :2], target[:, :2])).prod(-1)
    return 1 - iou + (enclose - union) / (enclose + 1e-9)


def decode_boxes(raw: torch.Tensor, cells: torch.Tensor, strides: torch.Tensor) -> torch.Tensor:
    xy = (raw[..., :2] + cells) * strides[:, None]
    wh = torch.exp(raw[..., 2:4].clamp(-10, 10)) * strides[:, None]
    return torch.cat([xy - wh / 2, xy + wh / 2], -1)


@torch.no_grad()
def simota(boxes, obj, cls, centres, strides, gt_boxes, gt_cls, classes: int):
    """YOLOX's SimOTA: candidates near each ground-truth box, a dynamic number of the cheapest
    (class + IoU cost) per box. Returns (foreground mask [A], matched gt index [fg], IoU [fg])."""
    x, y = centres[:, 0], centres[:, 1]
    in_box = (x[None] > gt_boxes[:, None, 0]) & (x[None] < gt_boxes[:, None, 2]) & \
             (y[None] > gt_boxes[:, None, 1]) & (y[None] < gt_boxes[:, None, 3])
    gc = (gt_boxes[:, :2] + gt_boxes[:, 2:]) / 2
    r = CENTRE_RADIUS_STRIDES * strides[None]
    in_ctr = ((x[None] - gc[:, None, 0]).abs() < r) & ((y[None] - gc[:, None, 1]).abs() < r)
    cand = (in_box | in_ctr).any(0)
    fg = torch.zeros_like(cand)
    if not cand.any():
        return fg, torch.zeros(0, dtype=torch.long), torch.zeros(0)
    ious = box_iou(gt_boxes, boxes[cand])
    p = (torch.sigmoid(cls[cand]) * torch.sigmoid(obj[cand])[:, None]).sqrt()
    onehot = F.one_hot(gt_cls, classes).float()
    cls_cost = F.binary_cross_entropy(p[None].expand(len(gt_boxes), -1, -1).clamp(1e-6, 1 - 1e-6),
                                      onehot[:, None].expand(-1, p.shape[0], -1), reduction="none").sum(-1)
    cost = cls_cost + IOU_COST_WEIGHT * -torch.log(ious + 1e-8) + 1e5 * (~(in_box & in_ctr)[:, cand]).float()
    k = torch.topk(ious, min(DYNAMIC_K_CANDIDATES, ious.shape[1]), dim=1).values.sum(1).int().clamp(min=1)
    matching = torch.zeros_like(cost)
    for g in range(len(gt_boxes)):
        idx = torch.topk(cost[g], int(min(k[g], cost.shape[1])), largest=False).indices
        matching[g, idx] = 1.0
    multi = matching.sum(0) > 1
    if multi.any():
        best = cost[:, multi].argmin(0)
        matching[:, multi] = 0.0
        matching[best, multi.nonzero().squeeze(1)] = 1.0
    fg_c = matching.sum(0) > 0
    matched = matching[:, fg_c].argmax(0)
    fg[cand.nonzero().squeeze(1)[fg_c]] = True
    return fg, matched, ious[matched, fg_c]


def l1_targets(gt: torch.Tensor, cells: torch.Tensor, strides: torch.Tensor) -> torch.Tensor:
    """The raw head outputs that decode exactly to the xyxy boxes gt (decode_boxes inverted)."""
    centre = (gt[:, :2] + gt[:, 2:]) / 2
    size = (gt[:, 2:] - gt[:, :2]).clamp(min=1e-3)
    return torch.cat([centre / strides[:, None] - cells, torch.log(size / strides[:, None])], 1)


def detection_loss(out: torch.Tensor, targets: list[torch.Tensor], cells, strides, classes: int, l1: bool = False):
    """YOLOX's loss; l1 adds its L1 term on the raw box outputs (for the last, mosaic-free epochs:
    it sharpens the boxes, which is what the stricter IoUs of mAP 0.5:0.95 ask for)."""
    boxes = decode_boxes(out[..., :4], cells, strides)
    obj_t = torch.zeros(out.shape[:2])
    obj_w = torch.ones(out.shape[:2])
    fg_boxes, fg_targets, fg_cls, fg_cls_t, fg_raw, fg_raw_t = [], [], [], [], [], []
    centres = (cells + 0.5) * strides[:, None]
    for b, t in enumerate(targets):
        ignore = t[:, 5] > 0.5
        gt = t[~ignore]
        if len(gt):
            fg, matched, iou = simota(boxes[b].detach(), out[b, :, 4].detach(), out[b, :, 5:].detach(), centres, strides,
                                      gt[:, 1:5], gt[:, 0].long(), classes)
            obj_t[b, fg] = 1.0
            fg_boxes.append(boxes[b, fg])
            fg_targets.append(gt[matched, 1:5])
            fg_cls.append(out[b, fg, 5:])
            fg_cls_t.append(F.one_hot(gt[matched, 0].long(), classes).float() * iou[:, None])
            if l1:
                fg_raw.append(out[b, fg, :4])
                fg_raw_t.append(l1_targets(gt[matched, 1:5], cells[fg], strides[fg]))
        else:
            fg = torch.zeros(out.shape[1], dtype=torch.bool)
        if ignore.any():  # anchors inside an ignore region learn nothing about objectness
            ib = t[ignore, 1:5]
            inside = ((centres[None, :, 0] > ib[:, None, 0]) & (centres[None, :, 0] < ib[:, None, 2]) &
                      (centres[None, :, 1] > ib[:, None, 1]) & (centres[None, :, 1] < ib[:, None, 3])).any(0)
            obj_w[b, inside & ~fg] = 0.0
    n_fg = max(sum(len(x) for x in fg_boxes), 1)
    loss_obj = (F.binary_cross_entropy_with_logits(out[..., 4], obj_t, reduction="none") * obj_w).sum() / n_fg
    if fg_boxes:
        loss_box = giou_loss(torch.cat(fg_boxes), torch.cat(fg_targets)).sum() / n_fg
        loss_cls = F.binary_cross_entropy_with_logits(torch.cat(fg_cls), torch.cat(fg_cls_t), reduction="sum") / n_fg
    else:
        loss_box = loss_cls = out.sum() * 0.0
    loss_l1 = F.l1_loss(torch.cat(fg_raw), torch.cat(fg_raw_t), reduction="sum") / n_fg if fg_raw else out.sum() * 0.0
    parts = {"box": float(loss_box.detach()), "obj": float(loss_obj.detach()), "cls": float(loss_cls.detach()),
             "l1": float(loss_l1.detach())}
    return BOX_LOSS_WEIGHT * loss_box + loss_obj + loss_cls + loss_l1, parts


# --------------------------------------------------------------------------- training


class ModelEMA:
    """Exponential moving average of the weights (with YOLOX's ramp-up of the decay)."""

    def __init__(self, model: nn.Module, decay: float):
        import copy

        self.ema = copy.deepcopy(model).eval()
        for p in self.ema.parameters():
            p.requires_grad_(False)
        self.decay = decay
        self.updates = 0

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / 2000))
        msd = model.state_dict()
        for k, v in self.ema.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(msd[k].detach(), alpha=1 - d)
            else:
                v.copy_(msd[k])


def _param_groups(model: nn.Module, weight_decay: float):
    decay, no_decay = [], []
    for p in model.parameters():
        (no_decay if p.ndim <= 1 else decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


class ResumeError(ValueError):
    """A checkpoint that this experiment cannot continue from (the message says why)."""


# Recipe fields that do not change the result, so a run may resume with others.
RESUMABLE_CHANGES = ("threads", "cache_scenes")
# Fields that name a run and where it is written, not what it learns: a stage's checkpoint counts
# as that stage's whatever they say (it may have been trained under another name).
NAMING_FIELDS = ("name", "output", "quantized")


def native_bfloat16() -> bool:
    """Whether this CPU computes bfloat16 in hardware (else oneDNN emulates it, slowly)."""
    probes = [getattr(torch.cpu, name, None) for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported")]
    return any(probe() for probe in probes if probe is not None)


def checkpoint_path(exp: Experiment) -> Path:
    """Written after every epoch: the EMA weights ("model") and the whole training state ("state")."""
    return exp.data_dir / f"{exp.name}-last.pt"


def _recipe(exp: Experiment) -> dict:
    return {k: str(v) for k, v in asdict(exp).items() if k not in RESUMABLE_CHANGES}


def _read_checkpoint(path: Path) -> tuple[dict, dict | None]:
    """(the saved dict, its training state or None for a weights-only file)."""
    try:
        saved = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a truncated or foreign file: say which
        raise ResumeError(f"{path}: not a readable checkpoint ({exc})") from exc
    return saved, saved.get("state") if isinstance(saved, dict) else None


def _recipe_changes(saved_recipe: dict, exp: Experiment, ignore: tuple[str, ...] = ()) -> list[str]:
    now = _recipe(exp)
    # A checkpoint written before a field existed was trained with that field's default.
    defaults = {f.name: str(f.default) for f in fields(Experiment) if f.default is not MISSING}
    keys = sorted((saved_recipe.keys() | now.keys()) - set(ignore))
    return [f"{k}: checkpoint {saved_recipe.get(k, defaults.get(k))!r}, now {now.get(k)!r}" for k in keys
            if saved_recipe.get(k, defaults.get(k)) != now.get(k)]


def _load_resume_state(exp: Experiment) -> dict:
    path = checkpoint_path(exp)
    if not path.is_file():
        raise ResumeError(f"{path}: no checkpoint to resume from (train without --resume)")
    saved, state = _read_checkpoint(path)
    if state is None:
        raise ResumeError(f"{path}: holds weights only, no training state (an older trainer wrote it); train from the start")
    changed = _recipe_changes(state["recipe"], exp)
    if changed:
        raise ResumeError(f"{path}: written by another recipe ({'; '.join(changed)})")
    if state["epoch"] >= exp.epochs:
        raise ResumeError(f"{path}: already holds all {exp.epochs} epochs; nothing to resume")
    return {**state, "ema": saved["model"]}


def weights_from_onnx(model: PatternDetector, path: Path) -> PatternDetector:
    """Load the weights of an ONNX export of `model`'s architecture into it, BatchNorm folded
    (the export folds it; see fold_batchnorm). The exporter writes the convolutions in the order
    the forward pass runs them, so they are matched in that order, and the result is checked
    against onnxruntime on one input: a file of another architecture is refused, naming it."""
    import onnx
    import onnxruntime as ort
    from onnx import numpy_helper

    try:
        graph = onnx.load(str(path)).graph
    except Exception as exc:
        raise ModelFileError(f"{path}: not a readable ONNX model ({exc})") from exc
    tensors = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    tensors.update({n.output[0]: numpy_helper.to_array(a.t) for n in graph.node if n.op_type == "Constant"
                    for a in n.attribute if a.name == "value"})
    nodes = [n for n in graph.node if n.op_type == "Conv"]
    ran: list[nn.Conv2d] = []
    hooks = [m.register_forward_hook(lambda m, *_: ran.append(m)) for m in model.modules() if isinstance(m, nn.Conv2d)]
    probe = torch.rand(1, 3, 128, 128, generator=torch.Generator().manual_seed(0)) * 255
    with torch.no_grad():
        model.eval()(probe)
    for h in hooks:
        h.remove()
    if len(ran) != len(nodes):
        raise ModelFileError(f"{path}: {len(nodes)} convolutions, the network has {len(ran)}: another architecture")
    fold_batchnorm(model)  # BatchNorm the identity: the export's kernels and biases replace the folded ones
    bn_after = {id(conv): bn for conv, bn in conv_bn_pairs(model)}
    with torch.no_grad():
        for i, (conv, node) in enumerate(zip(ran, nodes)):
            weight = tensors.get(node.input[1])
            bias = tensors.get(node.input[2]) if len(node.input) > 2 else None
            if weight is None or tuple(weight.shape) != tuple(conv.weight.shape):
                raise ModelFileError(f"{path}: convolution {i} ({node.name}) has kernel "
                                     f"{None if weight is None else tuple(weight.shape)}, the network {tuple(conv.weight.shape)}")
            conv.weight.copy_(torch.from_numpy(weight.copy()))
            target = bn_after[id(conv)].bias if id(conv) in bn_after else conv.bias
            if bias is not None:
                target.copy_(torch.from_numpy(bias.copy()))
    model.export_mode = True
    with torch.no_grad():
        ours = model(probe).numpy()
    model.export_mode = False
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    theirs = session.run(None, {session.get_inputs()[0].name: probe.numpy()})[0]
    if ours.shape != theirs.shape or not np.allclose(ours, theirs, atol=1e-3, rtol=1e-3):
        raise ModelFileError(f"{path}: its weights do not reproduce its outputs in this network "
                             f"(largest difference {np.abs(ours - theirs).max() if ours.shape == theirs.shape else 'shape'}):"
                             " another architecture")
    return model


def _export_record(parent: Experiment) -> dict | None:
    """The parent's exported model's record, when its ONNX and JSON exist and the JSON names the
    parent's recipe (a stage may have been exported under another name or path)."""
    record_path = parent.output.with_suffix(".json")
    if not (parent.output.is_file() and record_path.is_file()):
        return None
    try:
        record = json.loads(record_path.read_text())
    except (OSError, ValueError) as exc:
        raise ModelFileError(f"{record_path}: not a readable model record ({exc})") from exc
    changed = _recipe_changes(record.get("experiment", {}), parent, ignore=NAMING_FIELDS + RESUMABLE_CHANGES + ("data_dir",))
    if changed:
        raise ResumeError(f"{record_path}: not an export of the {parent.name} recipe ({'; '.join(changed)}); "
                          "delete it to train that stage again")
    return record


def _stage_weights(exp: Experiment, progress: bool) -> tuple[dict, float, str]:
    """The final EMA weights of exp.init_from, the minutes they took, and where they came from:
    from its checkpoint when that holds the whole recipe; for a stage that folds BatchNorm
    (exp.fold_bn), else from its ONNX export when that names the recipe (the same folded
    weights); else trained (resumed, when it stopped part-way) first."""
    from .experiment import EXPERIMENTS

    if exp.init_from not in EXPERIMENTS:
        raise ResumeError(f"{exp.name}: init_from {exp.init_from!r} is not an experiment (known: {', '.join(EXPERIMENTS)})")
    parent = replace(EXPERIMENTS[exp.init_from], threads=exp.threads)
    path = checkpoint_path(parent)
    saved, state = _read_checkpoint(path) if path.is_file() else (None, None)
    if state is not None:
        changed = _recipe_changes(state["recipe"], parent, ignore=NAMING_FIELDS)
        if changed:
            raise ResumeError(f"{path}: not a checkpoint of the {parent.name} recipe ({'; '.join(changed)}); "
                              "delete it to train that stage again")
        if state["epoch"] >= parent.epochs:
            log.info("%s starts from %s (%d epochs, %.1f min)", exp.name, path, state["epoch"], state["minutes"])
            return saved["model"], float(state["minutes"]), f"its checkpoint `{path.name}`"
    record = _export_record(parent) if exp.fold_bn and state is None else None
    if record is not None:
        sha = hashlib.sha256(parent.output.read_bytes()).hexdigest()
        log.info("%s starts from %s (the export of %s, sha256 %s)", exp.name, parent.output, parent.name, sha[:12])
        weights = weights_from_onnx(build_model(parent), parent.output).state_dict()
        return weights, float(record["training_minutes"]), f"its ONNX export (sha256 `{sha}`, BatchNorm folded)"
    log.info("%s starts from %s: training that stage first", exp.name, parent.name)
    summary = train(parent, progress, resume=state is not None)
    return _read_checkpoint(path)[0]["model"], float(summary["training_minutes"]), f"its checkpoint `{path.name}`"


def train(exp: Experiment, progress: bool = True, resume: bool = False) -> dict:
    """Render the training set if it is missing, train, export ONNX; returns a summary.

    resume: continue from the checkpoint of an interrupted run of the same recipe; the result is
    the one the uninterrupted run gives (optimizer, EMA, step and data order are restored).
    A fine-tuning stage (exp.init_from) starts from that experiment's weights; its time counts in."""
    from tqdm import tqdm

    torch.set_num_threads(exp.threads)
    if exp.bf16 and not native_bfloat16():
        log.warning("%s: this CPU has no bfloat16 instructions (AMX or AVX512-BF16; torch sees %s), so the "
                    "recipe's bfloat16 forward pass is emulated, about 6.5x slower per step than float32 "
                    "(32 images at 256 px, forward + backward: 4.8 against 0.72 s on a 2-core AMD EPYC, Zen 3). "
                    "The recipe is kept, as the shipped model was trained; expect the training to take that "
                    "much longer", exp.name,
                    torch.backends.cpu.get_cpu_capability())
    state = _load_resume_state(exp) if resume else None
    initial, stage_minutes, initial_source = _stage_weights(exp, progress) if exp.init_from else (None, 0.0, "")
    torch.manual_seed(exp.seed)
    if not (exp.data_dir / "annotations.json").is_file():
        write_training_set(exp, progress)
    data = training_data(exp, progress)
    order = torch.Generator().manual_seed(exp.seed)  # the data order; part of the resumable state
    # Batches are made in this process: on two cores a loader process stalls both of torch's threads
    # (a step took 0.76 s with one, 0.56 s without). The augmentation is seeded per image, so the
    # batches are the same either way.
    loader = torch.utils.data.DataLoader(data, batch_size=exp.batch_size, shuffle=True, num_workers=0, collate_fn=collate,
                                         drop_last=True, generator=order, persistent_workers=False)
    model = build_model(exp)
    if initial is not None:
        model.load_state_dict(initial)
    if exp.fold_bn:
        fold_batchnorm(model)
    if exp.channels_last:
        model = model.to(memory_format=torch.channels_last)
    ema = ModelEMA(model, exp.ema_decay)
    opt = torch.optim.AdamW(_param_groups(model, exp.weight_decay), lr=exp.learning_rate)
    cells, strides = grids(exp.train_size)
    steps_per_epoch = len(loader)
    total = exp.epochs * steps_per_epoch
    warmup = int(exp.warmup_epochs * steps_per_epoch)
    step, first_epoch, minutes_before, history = 0, 0, 0.0, []
    if state is not None:
        model.load_state_dict(state["model"])
        ema.ema.load_state_dict(state["ema"])
        ema.updates = state["ema_updates"]
        opt.load_state_dict(state["optimizer"])
        order.set_state(state["order_rng"])
        torch.set_rng_state(state["torch_rng"])
        step, first_epoch, minutes_before, history = state["step"], state["epoch"], state["minutes"], state["history"]
        log.info("resuming %s after epoch %d/%d", exp.name, first_epoch, exp.epochs)
    started = time.perf_counter()
    for epoch in range(first_epoch, exp.epochs):
        data.epoch = epoch
        data.mosaic = epoch < exp.epochs - exp.no_mosaic_last_epochs
        model.train()
        if exp.fold_bn:
            freeze_batchnorm(model)
        use_l1 = exp.l1_loss and not data.mosaic
        sums = {"loss": 0.0, "box": 0.0, "obj": 0.0, "cls": 0.0, "l1": 0.0}
        bar = tqdm(loader, desc=f"{exp.name} epoch {epoch + 1}/{exp.epochs}", unit="batch", disable=not progress, leave=False)
        for images, targets in bar:
            lr = exp.learning_rate * (step / max(warmup, 1) if step < warmup else
                                      0.5 * (1 + math.cos(math.pi * (step - warmup) / max(total - warmup, 1))) * 0.95 + 0.05)
            for g in opt.param_groups:
                g["lr"] = lr
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=exp.bf16):
                out = model(images.contiguous(memory_format=torch.channels_last) if exp.channels_last else images)
            # the loss (label assignment, IoUs, L1) in float32 whatever the network ran in
            loss, parts = detection_loss(out.float(), targets, cells, strides, len(exp.classes), use_l1)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            ema.update(model)
            step += 1
            value = loss.item()
            sums["loss"] += value
            for k, v in parts.items():
                sums[k] += v
            bar.set_postfix(loss=f"{value:.3f}", lr=f"{lr:.2e}")
        means = {k: round(v / steps_per_epoch, 4) for k, v in sums.items()}
        minutes = minutes_before + (time.perf_counter() - started) / 60
        history.append({"epoch": epoch + 1, **means, "minutes": round(minutes, 1)})
        log.info("epoch %d/%d %s", epoch + 1, exp.epochs, history[-1])
        if progress:
            tqdm.write(f"epoch {epoch + 1}/{exp.epochs}: {history[-1]}")
        # the EMA weights are "model" (what an export reads); "state" is the rest of what a resume needs
        snapshot = {"epoch": epoch + 1, "step": step, "minutes": minutes, "history": history, "recipe": _recipe(exp),
                    "model": model.state_dict(), "ema_updates": ema.updates, "optimizer": opt.state_dict(),
                    "order_rng": order.get_state(), "torch_rng": torch.get_rng_state()}
        # written beside, then moved: an interruption while saving leaves the previous epoch's file whole
        path = checkpoint_path(exp)
        torch.save({"model": ema.ema.state_dict(), "epoch": epoch + 1, "state": snapshot}, path.with_suffix(".tmp"))
        path.with_suffix(".tmp").replace(path)
    minutes = minutes_before + (time.perf_counter() - started) / 60
    export_onnx(ema.ema, exp)
    summary = {"experiment": {k: str(v) for k, v in asdict(exp).items()}, "parameters": parameter_count(model),
               "gflops": round(gflops(ema.ema, exp.flops_size), 3), "gflops_input": exp.flops_size,
               "training_minutes": round(stage_minutes + minutes, 1),
               "history": history, "torch": torch.__version__, "cpu": cpu_name()}
    if exp.init_from:
        summary["stages"] = {exp.init_from: round(stage_minutes, 1), exp.name: round(minutes, 1)}
        summary["initial_weights"] = initial_source
    exp.output.with_suffix(".json").write_text(json.dumps(summary, indent=1))
    write_provenance(exp, summary)
    return summary


def build_model(exp: Experiment) -> PatternDetector:
    return PatternDetector(len(exp.classes), exp.attention, VARIANTS[exp.variant], exp.widths, exp.neck_width,
                           exp.stride4_width)


DATA_SOURCES = {
    "pattern": "scikit-image's sample photographs and procedural ground as backgrounds",
    "drone": "procedural sky, clouds, sun glare and building and tree silhouettes (companion/training/sky.py), "
             "multirotors projected through the ground camera's pinhole model",
}


REAL_DATA_SOURCE = ("real drones filmed from the ground: F. Svanstrom's Drone-detection-dataset (Halmstad University,"
                    " 2020) as exported by Roboflow (vfedorova/dataset-DroneDetection), CC BY 4.0")


def _relative(path: Path) -> str:
    from .experiment import REPO

    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def cpu_name() -> str:
    """The CPU's model name (what the training times were measured on)."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def write_provenance(exp: Experiment, summary: dict) -> Path:
    """A human-readable record next to the model: how to rebuild it, from what, and what it cost."""
    import hashlib
    import platform

    sha = hashlib.sha256(exp.output.read_bytes()).hexdigest()
    last = summary["history"][-1] if summary["history"] else {}
    exported = time.strftime("%Y-%m-%d %H:%M", time.localtime(exp.output.stat().st_mtime))
    lines = [
        f"# Provenance: {exp.output.name}",
        "",
        f"Trained by this project, `companion train --exp {exp.name}` (torch {summary['torch']}, CPU,"
        f" {exp.threads} threads, {summary.get('cpu', platform.machine())}; exported {exported}). Do not edit by hand;"
        " rerun the command.",
        "",
        f"- ONNX sha256 `{sha}`; {summary['parameters']} parameters, {summary['gflops']} GFLOPs at {exp.flops_size} px.",
        f"- Data: {exp.train_images} synthetic scenes rendered by `companion make-dataset"
        f"{' --task drone' if exp.task != 'pattern' else ''} --split train --seed {exp.train_seed} --images"
        f" {exp.train_images} --out {_relative(exp.data_dir)}` (the training command renders them when missing;"
        f" {DATA_SOURCES[exp.task]}; labels from the rendering). Nothing downloaded.",
        *([f"- Real frames: the training groups of `{_relative(exp.real_data)}` ({REAL_DATA_SOURCE}), split by"
           f" `companion/training/drone_real.py` (its validation groups never trained on), {exp.real_repeat}x per epoch"
           f" at their own 640x480 scale."] if exp.real_data else []),
        f"- Recipe: {exp.epochs} epochs, batch {exp.batch_size}, AdamW lr {exp.learning_rate} (cosine, warm-up"
        f" {exp.warmup_epochs} epoch), EMA {exp.ema_decay}, mosaic p {exp.mosaic_probability} (off for the last"
        f" {exp.no_mosaic_last_epochs} epochs{', with the L1 box loss' if exp.l1_loss else ''}), HSV jitter {exp.hsv_gains}, scale {exp.scale_range}, {exp.train_size} px"
        f" training windows of the scenes at the {exp.input_size} px input, CBAM {'on' if exp.attention else 'off'},"
        f" seed {exp.seed}{'; forward pass in bfloat16 (autocast)' if exp.bf16 else ''}"
        f"{', channels-last tensors' if exp.channels_last else ''}.",
        *([(f"- Network: variant `{exp.variant}` (the Ghost-YOLOv11n paper's Table 3), backbone widths {exp.widths}, neck/head width"
            f" {exp.neck_width}{f', neck path to stride 4 ({exp.stride4_width} wide)' if exp.stride4_width else ''},"
            f" classes {exp.classes}.")] if exp.task != "pattern" or exp.stride4_width else []),
        *([f"- Fine-tuned from `companion train --exp {exp.init_from}` (trained first by this command when missing);"
           f" learning rate {exp.learning_rate} here; started from {summary.get('initial_weights', 'its checkpoint')}"
           f"{'; BatchNorm folded into the convolutions and frozen' if exp.fold_bn else ''}."] if exp.init_from else []),
        f"- Training time: {summary['training_minutes']} min"
        f"{' (' + ', '.join(f'{k} {v} min' for k, v in summary['stages'].items()) + '; each stage timed on the machine that trained it)' if 'stages' in summary else ''};"
        f" last epoch's mean loss {last.get('loss')}.",
        f"- Full record: `{exp.output.with_suffix('.json').name}` (per-epoch losses and times).",
        ("- Licence: the project's (MIT); the weights derive from no third-party model; trained on the real frames"
         " above, CC BY 4.0: attribute them as the dataset's README asks." if exp.real_data else
         "- Licence: the project's (MIT); the weights derive from no third-party model."),
        "",
    ]
    path = exp.output.with_suffix(".md")
    path.write_text("\n".join(lines))
    return path


def gflops(model: nn.Module, size: int) -> float:
    """Forward GFLOPs at a size x size input (multiply-adds count as two)."""
    from torch.utils.flop_counter import FlopCounterMode

    model.eval()
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(torch.zeros(1, 3, size, size))
    return counter.get_total_flops() / 1e9


def export_onnx(model: PatternDetector, exp: Experiment) -> Path:
    """ONNX with a free input size (square, a multiple of 32): the detector runs it at its tracking
    input around a found pad and at its acquisition input over whole frames."""
    model = model.eval().to(memory_format=torch.contiguous_format)
    model.export_mode = True
    exp.output.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, 3, exp.input_size, exp.input_size)
    torch.onnx.export(model, dummy, str(exp.output), input_names=["images"], output_names=["output"], opset_version=17,
                      dynamo=False, dynamic_axes={"images": {2: "height", 3: "width"}, "output": {1: "anchors"}})
    model.export_mode = False
    return exp.output
