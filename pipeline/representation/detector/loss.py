"""YOLOX training loss over a batch: SimOTA positives, then IoU + objectness + class (+ L1) terms.

    >>> crit = YOLOXLoss(num_classes=8)
    >>> parts = crit(model.forward_raw(images), targets)   # targets: list of (n_i, 5) [cls, x1, y1, x2, y2]
    >>> parts["total"].backward()

Terms (YOLOX paper, Sec. 2.1), each normalised by the number of positives in the batch:
- IoU loss 1 − IoU² between a positive's predicted box and its gt, weight 5,
- BCE objectness on every anchor point (target 1 on positives, 0 elsewhere),
- BCE class on positives with an IoU-aware target (one-hot × IoU of the prediction with its gt),
- L1 on the raw regression outputs (centre offset, log size in strides), only when ``use_l1`` (the last epochs).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from pipeline.representation.detector.model import decode, flatten_levels, make_grid
from pipeline.representation.detector.simota import box_iou, cxcywh_to_xyxy, simota_assign

IOU_LOSS_WEIGHT = 5.0


def aligned_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of matching rows of two xyxy box sets (N, 4)."""
    lt = torch.maximum(a[:, :2], b[:, :2])
    rb = torch.minimum(a[:, 2:], b[:, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area = lambda x: (x[:, 2:] - x[:, :2]).clamp(min=0).prod(-1)  # noqa: E731
    return inter / (area(a) + area(b) - inter + 1e-9)


class YOLOXLoss:
    def __init__(self, num_classes: int):
        self.num_classes = num_classes

    def __call__(self, outs: list[torch.Tensor], targets: list[torch.Tensor], use_l1: bool = False) -> dict:
        raw = flatten_levels(outs)  # (B, A, 5 + C)
        grid, strides = make_grid([o.shape[-2:] for o in outs], device=raw.device)
        dec = decode(raw, grid, strides)
        pred_xyxy = cxcywh_to_xyxy(dec[..., :4])
        anchor_xy = (grid + 0.5) * strides[:, None]
        obj_logit, cls_logit = raw[..., 4], raw[..., 5:]

        fg_masks, cls_t, box_t, l1_t = [], [], [], []
        for b, t in enumerate(targets):
            a = simota_assign(t[:, 1:5], t[:, 0].long(), pred_xyxy[b].detach(), cls_logit[b].detach().sigmoid(),
                              obj_logit[b].detach().sigmoid(), anchor_xy, strides)
            fg_masks.append(a.fg)
            gt = t[a.gt_index]
            cls_t.append(F.one_hot(gt[:, 0].long(), self.num_classes).float() * a.iou[:, None])
            box_t.append(gt[:, 1:5])
            if use_l1:
                s = strides[a.fg][:, None]
                cxcy = (gt[:, 1:3] + gt[:, 3:5]) / 2
                wh = (gt[:, 3:5] - gt[:, 1:3]).clamp(min=1e-3)
                l1_t.append(torch.cat([cxcy / s - grid[a.fg], torch.log(wh / s)], 1))
        fg = torch.stack(fg_masks)  # (B, A)
        n_fg = max(int(fg.sum()), 1)

        iou = aligned_iou(pred_xyxy[fg], torch.cat(box_t))
        loss_iou = IOU_LOSS_WEIGHT * (1 - iou**2).sum() / n_fg
        loss_obj = F.binary_cross_entropy_with_logits(obj_logit, fg.float(), reduction="sum") / n_fg
        loss_cls = F.binary_cross_entropy_with_logits(cls_logit[fg], torch.cat(cls_t), reduction="sum") / n_fg
        loss_l1 = (F.l1_loss(raw[..., :4][fg], torch.cat(l1_t), reduction="sum") / n_fg if use_l1
                   else torch.zeros((), device=raw.device))
        total = loss_iou + loss_obj + loss_cls + loss_l1
        return {"total": total, "iou": loss_iou.detach(), "obj": loss_obj.detach(), "cls": loss_cls.detach(),
                "l1": loss_l1.detach(), "n_fg": n_fg}


__all__ = ["YOLOXLoss", "aligned_iou", "box_iou"]
