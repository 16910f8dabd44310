"""YOLOX's loss at a small scale: SimOTA label assignment, IoU loss for the boxes, binary
cross-entropy for objectness and classes, and the L1 term of the mosaic-free last epochs. Needs torch."""

from __future__ import annotations

import torch
import torch.nn.functional as F

CENTRE_RADIUS_STRIDES = 2.5


IOU_COST_WEIGHT = 3.0


BOX_LOSS_WEIGHT = 5.0


DYNAMIC_K_CANDIDATES = 10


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
