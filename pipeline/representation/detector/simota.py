"""SimOTA label assignment (YOLOX paper, Sec. 2.1 "SimOTA"): which anchor points learn which ground-truth box.

    >>> a = simota_assign(gt_xyxy, gt_cls, pred_xyxy, cls_prob, obj_prob, anchor_xy, anchor_stride)
    >>> a.fg            # (A,) bool: anchors that are positives
    >>> a.gt_index      # (n_fg,) which gt each positive learns; a.iou: IoU of its prediction with that gt

Per image, with the predictions detached:
1. centre prior: candidates are anchor points whose centre lies inside a gt box or within 2.5 strides of its
   centre; anchors that are not inside both get a prohibitive cost,
2. cost(g, a) = L_cls(g, a) + 3 · (−log IoU(g, a)) + 10⁵ · [a outside box-and-centre of g], where L_cls is the
   binary cross-entropy of √(p_cls · p_obj) against the one-hot class of g,
3. dynamic k: k_g = max(1, ⌊Σ top-10 IoUs of g⌋); g takes its k_g cheapest anchors,
4. an anchor claimed by several gts goes to the one with the lowest cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

CENTER_RADIUS = 2.5  # strides
IOU_WEIGHT = 3.0
OUTSIDE_COST = 1e5
TOPK_IOU = 10


@dataclass
class Assignment:
    fg: torch.Tensor  # (A,) bool
    gt_index: torch.Tensor  # (n_fg,) long, index into the image's gts, in anchor order
    iou: torch.Tensor  # (n_fg,) IoU between the positive's predicted box and its gt


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU of xyxy boxes: (N, 4) × (M, 4) → (N, M)."""
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area_a = (a[:, 2:] - a[:, :2]).clamp(min=0).prod(-1)
    area_b = (b[:, 2:] - b[:, :2]).clamp(min=0).prod(-1)
    return inter / (area_a[:, None] + area_b[None, :] - inter + 1e-9)


def cxcywh_to_xyxy(b: torch.Tensor) -> torch.Tensor:
    return torch.cat([b[..., :2] - b[..., 2:] / 2, b[..., :2] + b[..., 2:] / 2], -1)


def geometry_prior(gt_xyxy: torch.Tensor, anchor_xy: torch.Tensor, anchor_stride: torch.Tensor):
    """(G, A) masks: anchor centre inside the gt box, and within CENTER_RADIUS strides of the gt centre."""
    x, y = anchor_xy[None, :, 0], anchor_xy[None, :, 1]
    in_box = ((x > gt_xyxy[:, None, 0]) & (x < gt_xyxy[:, None, 2])
              & (y > gt_xyxy[:, None, 1]) & (y < gt_xyxy[:, None, 3]))
    c = (gt_xyxy[:, :2] + gt_xyxy[:, 2:]) / 2
    r = CENTER_RADIUS * anchor_stride[None, :]
    in_center = ((x - c[:, None, 0]).abs() < r) & ((y - c[:, None, 1]).abs() < r)
    return in_box, in_center


@torch.no_grad()
def simota_assign(gt_xyxy: torch.Tensor, gt_cls: torch.Tensor, pred_xyxy: torch.Tensor, cls_prob: torch.Tensor,
                  obj_prob: torch.Tensor, anchor_xy: torch.Tensor, anchor_stride: torch.Tensor) -> Assignment:
    """Assign anchors of one image.

    gt_xyxy (G, 4) input pixels, gt_cls (G,) long; pred_xyxy (A, 4), cls_prob (A, C), obj_prob (A,) — all
    sigmoid probabilities; anchor_xy (A, 2) cell centres in input pixels; anchor_stride (A,).
    """
    A = pred_xyxy.shape[0]
    dev = pred_xyxy.device
    if gt_xyxy.shape[0] == 0:
        return Assignment(torch.zeros(A, dtype=torch.bool, device=dev), torch.zeros(0, dtype=torch.long, device=dev),
                          torch.zeros(0, device=dev))
    in_box, in_center = geometry_prior(gt_xyxy, anchor_xy, anchor_stride)
    cand = (in_box | in_center).any(0)  # (A,)
    cand_idx = cand.nonzero().squeeze(1)
    if cand_idx.numel() == 0:
        return Assignment(torch.zeros(A, dtype=torch.bool, device=dev), torch.zeros(0, dtype=torch.long, device=dev),
                          torch.zeros(0, device=dev))
    both = (in_box & in_center)[:, cand_idx]  # (G, M)
    ious = box_iou(gt_xyxy.float(), pred_xyxy[cand_idx].float())  # (G, M)

    # BCE(√(p_cls p_obj), one-hot) summed over classes, without a (G, M, C) tensor: all-negative sum, then swap
    # the true class's negative term for its positive term.
    p = (cls_prob[cand_idx].float() * obj_prob[cand_idx, None].float()).sqrt().clamp(1e-6, 1 - 1e-6)  # (M, C)
    neg = -torch.log1p(-p)  # (M, C)
    cls_cost = neg.sum(1)[None, :] - neg.T[gt_cls] + (-torch.log(p)).T[gt_cls]  # (G, M)
    cost = cls_cost + IOU_WEIGHT * -torch.log(ious + 1e-8) + OUTSIDE_COST * (~both).float()

    M = cand_idx.numel()
    k_iou = min(TOPK_IOU, M)
    dynamic_k = ious.topk(k_iou, dim=1).values.sum(1).int().clamp(min=1, max=M)  # (G,)
    order = cost.topk(int(dynamic_k.max()), dim=1, largest=False).indices  # (G, kmax) cheapest first
    take = torch.arange(order.shape[1], device=dev)[None, :] < dynamic_k[:, None]
    matching = torch.zeros_like(cost, dtype=torch.bool)
    matching.scatter_(1, order, take)

    multi = matching.sum(0) > 1  # anchors claimed by several gts: keep the cheapest gt
    if multi.any():
        best = cost[:, multi].argmin(0)
        matching[:, multi] = False
        matching[best, multi.nonzero().squeeze(1)] = True
    fg_cand = matching.any(0)  # (M,)
    gt_index = matching[:, fg_cand].float().argmax(0)
    fg = torch.zeros(A, dtype=torch.bool, device=dev)
    fg[cand_idx[fg_cand]] = True
    iou = ious[:, fg_cand].gather(0, gt_index[None]).squeeze(0)
    return Assignment(fg, gt_index, iou)
