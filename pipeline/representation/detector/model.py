"""YOLOX network in plain PyTorch: CSPDarknet backbone → PAFPN neck → decoupled anchor-free head.

    >>> from pipeline.representation.detector.model import build_model
    >>> net = build_model("nano", num_classes=8).eval()
    >>> out = net(torch.zeros(1, 3, 480, 640))       # (1, 60*80 + 30*40 + 15*20, 4 + 1 + 8), decoded

    image ─► Focus stem ─► dark2 ─► dark3 ──────────────► PAFPN ─► P3 (stride 8)  ─┐
                                     dark4 ──────────────►       ─► P4 (stride 16) ─┼─► head: cls | reg, obj
                                     dark5 (SPP + CSP) ──►       ─► P5 (stride 32) ─┘

Built from the YOLOX paper (Ge et al. 2021, "YOLOX: Exceeding YOLO Series in 2021"): the YOLOv3/v5 CSPDarknet
with a Focus stem and SPP bottleneck, a PAN top-down + bottom-up neck, and per level a decoupled head (a 1×1 stem,
then two 3×3 convs for classification and two for regression, the regression branch also predicting objectness).
Each grid cell predicts one box (anchor-free): centre offset from the cell corner and log width/height, in strides.
The sizes follow the paper's nano (depth 0.33, width 0.25, depthwise convolutions) and tiny (width 0.375).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

STRIDES = (8, 16, 32)


@dataclass(frozen=True)
class ModelSize:
    depth: float
    width: float
    depthwise: bool


SIZES = {"nano": ModelSize(0.33, 0.25, True), "tiny": ModelSize(0.33, 0.375, False)}


class ConvBNAct(nn.Module):
    """Conv → BatchNorm → SiLU; ``fuse()`` folds the BN into the conv for inference."""

    def __init__(self, c_in: int, c_out: int, k: int = 1, s: int = 1, groups: int = 1):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, k, s, (k - 1) // 2, groups=groups, bias=False)
        self.bn = nn.BatchNorm2d(c_out, eps=1e-3, momentum=0.03)
        self.act = nn.SiLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)) if self.bn is not None else self.conv(x))

    @torch.no_grad()
    def fuse(self) -> None:
        if self.bn is None:
            return
        w, bn = self.conv.weight, self.bn
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        fused = nn.Conv2d(self.conv.in_channels, self.conv.out_channels, self.conv.kernel_size, self.conv.stride,
                          self.conv.padding, groups=self.conv.groups, bias=True)
        fused.weight.copy_(w * scale.view(-1, 1, 1, 1))
        fused.bias.copy_(bn.bias - bn.running_mean * scale)
        self.conv, self.bn = fused, None


class DWConv(nn.Module):
    """Depthwise k×k conv + pointwise 1×1 conv (each with BN + SiLU): the nano model's cheap convolution."""

    def __init__(self, c_in: int, c_out: int, k: int = 3, s: int = 1):
        super().__init__()
        self.dconv = ConvBNAct(c_in, c_in, k, s, groups=c_in)
        self.pconv = ConvBNAct(c_in, c_out, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pconv(self.dconv(x))


def _conv(depthwise: bool):
    return DWConv if depthwise else ConvBNAct


class Bottleneck(nn.Module):
    def __init__(self, c_in: int, c_out: int, shortcut: bool, depthwise: bool):
        super().__init__()
        self.cv1 = ConvBNAct(c_in, c_out, 1)
        self.cv2 = _conv(depthwise)(c_out, c_out, 3, 1)
        self.add = shortcut and c_in == c_out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class CSPLayer(nn.Module):
    """Cross-stage partial block: half the channels go through n bottlenecks, half bypass; concat, 1×1 mix."""

    def __init__(self, c_in: int, c_out: int, n: int, shortcut: bool = True, depthwise: bool = False):
        super().__init__()
        hidden = c_out // 2
        self.cv1 = ConvBNAct(c_in, hidden, 1)
        self.cv2 = ConvBNAct(c_in, hidden, 1)
        self.m = nn.Sequential(*(Bottleneck(hidden, hidden, shortcut, depthwise) for _ in range(n)))
        self.cv3 = ConvBNAct(2 * hidden, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.cv3(torch.cat([self.m(self.cv1(x)), self.cv2(x)], 1))


class SPPBottleneck(nn.Module):
    """Spatial pyramid pooling (max pools 5, 9, 13, stride 1) between two 1×1 convs."""

    def __init__(self, c_in: int, c_out: int, kernels: tuple[int, ...] = (5, 9, 13)):
        super().__init__()
        hidden = c_in // 2
        self.cv1 = ConvBNAct(c_in, hidden, 1)
        self.pools = nn.ModuleList(nn.MaxPool2d(k, 1, k // 2) for k in kernels)
        self.cv2 = ConvBNAct(hidden * (len(kernels) + 1), c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.cv1(x)
        return self.cv2(torch.cat([x, *(p(x) for p in self.pools)], 1))


class Focus(nn.Module):
    """Space-to-depth (each 2×2 pixel block → 4 channels, so H/2 × W/2 × 12) then a 3×3 conv."""

    def __init__(self, c_in: int, c_out: int, k: int = 3):
        super().__init__()
        self.conv = ConvBNAct(4 * c_in, c_out, k, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(torch.cat([x[..., ::2, ::2], x[..., 1::2, ::2], x[..., ::2, 1::2], x[..., 1::2, 1::2]], 1))


class CSPDarknet(nn.Module):
    def __init__(self, depth: float, width: float, depthwise: bool):
        super().__init__()
        Conv = _conv(depthwise)
        c = int(64 * width)
        n = max(round(3 * depth), 1)
        self.stem = Focus(3, c, 3)
        self.dark2 = nn.Sequential(Conv(c, 2 * c, 3, 2), CSPLayer(2 * c, 2 * c, n, depthwise=depthwise))
        self.dark3 = nn.Sequential(Conv(2 * c, 4 * c, 3, 2), CSPLayer(4 * c, 4 * c, 3 * n, depthwise=depthwise))
        self.dark4 = nn.Sequential(Conv(4 * c, 8 * c, 3, 2), CSPLayer(8 * c, 8 * c, 3 * n, depthwise=depthwise))
        self.dark5 = nn.Sequential(Conv(8 * c, 16 * c, 3, 2), SPPBottleneck(16 * c, 16 * c),
                                   CSPLayer(16 * c, 16 * c, n, shortcut=False, depthwise=depthwise))
        self.out_channels = (4 * c, 8 * c, 16 * c)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.dark2(self.stem(x))
        c3 = self.dark3(x)
        c4 = self.dark4(c3)
        return c3, c4, self.dark5(c4)


class PAFPN(nn.Module):
    """Top-down (FPN) then bottom-up (PAN) path over the stride 8/16/32 features."""

    def __init__(self, depth: float, channels: tuple[int, int, int], depthwise: bool):
        super().__init__()
        Conv = _conv(depthwise)
        c3, c4, c5 = channels
        n = max(round(3 * depth), 1)
        self.lateral5 = ConvBNAct(c5, c4, 1)
        self.td4 = CSPLayer(2 * c4, c4, n, shortcut=False, depthwise=depthwise)
        self.reduce4 = ConvBNAct(c4, c3, 1)
        self.td3 = CSPLayer(2 * c3, c3, n, shortcut=False, depthwise=depthwise)
        self.down3 = Conv(c3, c3, 3, 2)
        self.bu4 = CSPLayer(2 * c3, c4, n, shortcut=False, depthwise=depthwise)
        self.down4 = Conv(c4, c4, 3, 2)
        self.bu5 = CSPLayer(2 * c4, c5, n, shortcut=False, depthwise=depthwise)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")

    def forward(self, feats):
        c3, c4, c5 = feats
        l5 = self.lateral5(c5)
        l4 = self.reduce4(self.td4(torch.cat([self.up(l5), c4], 1)))
        p3 = self.td3(torch.cat([self.up(l4), c3], 1))
        p4 = self.bu4(torch.cat([self.down3(p3), l4], 1))
        p5 = self.bu5(torch.cat([self.down4(p4), l5], 1))
        return p3, p4, p5


class DecoupledHead(nn.Module):
    """Per level: 1×1 stem, then a classification branch and a regression branch (+ objectness)."""

    def __init__(self, num_classes: int, width: float, channels: tuple[int, int, int], depthwise: bool):
        super().__init__()
        Conv = _conv(depthwise)
        h = int(256 * width)
        self.stems = nn.ModuleList(ConvBNAct(c, h, 1) for c in channels)
        self.cls_convs = nn.ModuleList(nn.Sequential(Conv(h, h, 3, 1), Conv(h, h, 3, 1)) for _ in channels)
        self.reg_convs = nn.ModuleList(nn.Sequential(Conv(h, h, 3, 1), Conv(h, h, 3, 1)) for _ in channels)
        self.cls_preds = nn.ModuleList(nn.Conv2d(h, num_classes, 1) for _ in channels)
        self.reg_preds = nn.ModuleList(nn.Conv2d(h, 4, 1) for _ in channels)
        self.obj_preds = nn.ModuleList(nn.Conv2d(h, 1, 1) for _ in channels)
        prior = -math.log((1 - 0.01) / 0.01)  # start every score at p = 0.01 (focal-loss prior, stable early BCE)
        for m in (*self.cls_preds, *self.obj_preds):
            nn.init.constant_(m.bias, prior)

    def forward(self, feats) -> list[torch.Tensor]:
        """Raw outputs per level: (B, 4 + 1 + C, H, W) — reg (dx, dy, log w, log h), obj logit, class logits."""
        outs = []
        for k, x in enumerate(feats):
            x = self.stems[k](x)
            c = self.cls_convs[k](x)
            r = self.reg_convs[k](x)
            outs.append(torch.cat([self.reg_preds[k](r), self.obj_preds[k](r), self.cls_preds[k](c)], 1))
        return outs


def make_grid(shapes: list[tuple[int, int]], strides=STRIDES, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Cell corners (A, 2) as (x, y) in grid units and the stride (A,) of every anchor point, level by level."""
    grids, strs = [], []
    for (h, w), s in zip(shapes, strides):
        yy, xx = torch.meshgrid(torch.arange(h, device=device), torch.arange(w, device=device), indexing="ij")
        grids.append(torch.stack([xx, yy], -1).reshape(-1, 2))
        strs.append(torch.full((h * w,), float(s), device=device))
    return torch.cat(grids).float(), torch.cat(strs)


def flatten_levels(outs: list[torch.Tensor]) -> torch.Tensor:
    """(B, K, H, W) per level → (B, A, K) with A = Σ H·W, level-major, row-major (the order of make_grid)."""
    return torch.cat([o.flatten(2) for o in outs], 2).permute(0, 2, 1)


def decode(raw: torch.Tensor, grid: torch.Tensor, strides: torch.Tensor) -> torch.Tensor:
    """Raw (B, A, 5 + C) → boxes cx, cy, w, h in input pixels; objectness and class logits unchanged."""
    xy = (raw[..., :2] + grid) * strides[:, None]
    wh = torch.exp(raw[..., 2:4].clamp(max=10.0)) * strides[:, None]
    return torch.cat([xy, wh, raw[..., 4:]], -1)


def decode_probs(raw: torch.Tensor, grid: torch.Tensor, strides: torch.Tensor) -> torch.Tensor:
    """Raw (B, A, 5 + C) → boxes cx, cy, w, h in input pixels, objectness and class probabilities (sigmoid)."""
    y = decode(raw, grid, strides)
    return torch.cat([y[..., :4], y[..., 4:].sigmoid()], -1)


class YOLOX(nn.Module):
    def __init__(self, num_classes: int, size: ModelSize):
        super().__init__()
        self.num_classes = num_classes
        self.backbone = CSPDarknet(size.depth, size.width, size.depthwise)
        self.neck = PAFPN(size.depth, self.backbone.out_channels, size.depthwise)
        self.head = DecoupledHead(num_classes, size.width, self.backbone.out_channels, size.depthwise)

    def forward_raw(self, x: torch.Tensor) -> list[torch.Tensor]:
        return self.head(self.neck(self.backbone(x)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Images (B, 3, H, W) float 0..255, H and W multiples of 32 → (B, A, 4 + 1 + C): boxes cx, cy, w, h in
        input pixels, objectness and class probabilities (sigmoid)."""
        outs = self.forward_raw(x)
        grid, strides = make_grid([o.shape[-2:] for o in outs], device=x.device)
        return decode_probs(flatten_levels(outs), grid, strides)

    def fuse(self) -> YOLOX:
        """Fold every BatchNorm into its conv (inference only; call after ``eval()``)."""
        for m in self.modules():
            if isinstance(m, ConvBNAct):
                m.fuse()
        return self


def build_model(size: str, num_classes: int) -> YOLOX:
    if size not in SIZES:
        raise ValueError(f"unknown model size {size!r}; valid: {', '.join(SIZES)}")
    return YOLOX(num_classes, SIZES[size])


def count_params(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
