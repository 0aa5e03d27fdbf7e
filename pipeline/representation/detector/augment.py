"""Letterbox (shared by training and inference) and the training augmentations: Mosaic, MixUp, HSV, flip.

    >>> img_lb, r = letterbox(img_rgb, (480, 640))         # the one resize + pad every image goes through
    >>> aug = Augmenter(load=dataset.load_letterboxed, n=len(dataset), crop_hw=(320, 320))
    >>> img, boxes = aug.sample(i, rng, strong=True)       # boxes (n, 5): cls, x1, y1, x2, y2 in crop pixels

Every training image is first letterboxed to the model's input size exactly as at inference (same scale rule,
interpolation, pad value and top-left placement), so objects have the same size in pixels in training and in use.
Training then takes crops of ``crop_hw`` from the letterboxed image (the network is fully convolutional, and a crop
costs a fraction of a full frame on a CPU while keeping the small parts at their native scale):

- strong (Mosaic, YOLOX paper Sec. 2.1): the crop is split at a random point into four quadrants, each filled from
  a random window of a different image rescaled by a factor in ``scale``; then MixUp with probability
  ``mixup_prob`` (a second crop blended 50/50, boxes of both kept),
- plain (the last epochs, "no-aug" in the paper): one window of one image at scale 1,
- zoomed (with probability ``zoom_prob`` in either phase, instead of the above): one image rescaled by a factor in
  ``zoom_scale`` (> 1) and a window centred near one of its boxes — what the detector's second pass over the
  baseplate sees at inference (``infer.Detector``, ``plate_zoom``): the parts on the plate magnified.

Both then get an HSV colour jitter and a horizontal flip with probability 0.5.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.representation.detector.classes import CLASSES

PAD_VALUE = 114
HAND_CLASS = CLASSES.index("hand")
MIN_BOX_PX = 2.0  # a box narrower or lower than this after cropping is dropped
MIN_KEPT_FRACTION = 0.3  # ... and so is one with less than this fraction of its area left inside the crop


def letterbox_scale(hw: tuple[int, int], input_hw: tuple[int, int]) -> float:
    return min(input_hw[0] / hw[0], input_hw[1] / hw[1])


def letterbox(img: np.ndarray, input_hw: tuple[int, int]) -> tuple[np.ndarray, float]:
    """Resize keeping the aspect ratio so the image fits ``input_hw``, pad bottom/right with 114: (H, W, 3), r.

    A box in the original image maps to ``box * r`` in the letterboxed one."""
    r = letterbox_scale(img.shape[:2], input_hw)
    h, w = int(round(img.shape[0] * r)), int(round(img.shape[1] * r))
    if (h, w) != img.shape[:2]:
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_LINEAR)
    if (h, w) == tuple(input_hw):
        return np.ascontiguousarray(img), r
    out = np.full((input_hw[0], input_hw[1], 3), PAD_VALUE, np.uint8)
    out[:h, :w] = img
    return out, r


@dataclass
class AugmentConfig:
    crop_hw: tuple[int, int] = (320, 320)
    scale: tuple[float, float] = (0.75, 1.33)  # Mosaic rescale range (around native: the camera is fixed)
    mixup_prob: float = 0.3
    hsv_gain: tuple[float, float, float] = (0.015, 0.5, 0.35)  # hue, saturation, value (fractions)
    flip_prob: float = 0.5
    zoom_prob: float = 0.0  # fraction of the crops that are zoomed windows around one box (see the module doc)
    zoom_scale: tuple[float, float] = (1.6, 2.4)


def hsv_jitter(img: np.ndarray, rng: np.random.Generator, gain: tuple[float, float, float]) -> np.ndarray:
    """Random hue shift and saturation/value scaling through lookup tables (RGB uint8 in and out)."""
    g = rng.uniform(-1, 1, 3) * np.asarray(gain) + [0, 1, 1]
    h, s, v = cv2.split(cv2.cvtColor(img, cv2.COLOR_RGB2HSV))
    x = np.arange(256, dtype=np.float32)
    lut_h = ((x + g[0] * 180) % 180).astype(np.uint8)
    lut_s = np.clip(x * g[1], 0, 255).astype(np.uint8)
    lut_v = np.clip(x * g[2], 0, 255).astype(np.uint8)
    hsv = cv2.merge([cv2.LUT(h, lut_h), cv2.LUT(s, lut_s), cv2.LUT(v, lut_v)])
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def clip_boxes(boxes: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """Clip (n, 5) [cls, xyxy] boxes to a window; drop those left too small or too cut off."""
    if len(boxes) == 0:
        return boxes
    area = (boxes[:, 3] - boxes[:, 1]) * (boxes[:, 4] - boxes[:, 2])
    c = boxes.copy()
    c[:, [1, 3]] = c[:, [1, 3]].clip(x0, x1)
    c[:, [2, 4]] = c[:, [2, 4]].clip(y0, y1)
    w, h = c[:, 3] - c[:, 1], c[:, 4] - c[:, 2]
    keep = (w >= MIN_BOX_PX) & (h >= MIN_BOX_PX) & (w * h >= MIN_KEPT_FRACTION * np.maximum(area, 1e-9))
    return c[keep]


def _window(img: np.ndarray, boxes: np.ndarray, out_hw: tuple[int, int], rng: np.random.Generator):
    """A random window of size ``out_hw`` from ``img`` (padded if smaller); boxes shifted into it, not yet clipped."""
    H, W = img.shape[:2]
    h, w = out_hw
    oy = int(rng.integers(0, H - h + 1)) if H > h else 0
    ox = int(rng.integers(0, W - w + 1)) if W > w else 0
    win = img[oy:oy + h, ox:ox + w]
    if win.shape[:2] != (h, w):
        pad = np.full((h, w, 3), PAD_VALUE, np.uint8)
        pad[:win.shape[0], :win.shape[1]] = win
        win = pad
    b = boxes.copy()
    b[:, [1, 3]] -= ox
    b[:, [2, 4]] -= oy
    return win, b


def _rescale(img: np.ndarray, boxes: np.ndarray, s: float):
    if abs(s - 1.0) < 1e-3:
        return img, boxes
    img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_LINEAR)
    b = boxes.copy()
    b[:, 1:] *= s
    return img, b


class Augmenter:
    """Draws augmented training crops. ``load(i)`` returns the letterboxed image i and its (n, 5) boxes."""

    def __init__(self, load: Callable[[int], tuple[np.ndarray, np.ndarray]], n: int, cfg: AugmentConfig):
        self.load, self.n, self.cfg = load, n, cfg

    def _plain(self, i: int, rng: np.random.Generator, s: float = 1.0):
        img, boxes = _rescale(*self.load(i), s)
        win, b = _window(img, boxes, self.cfg.crop_hw, rng)
        h, w = self.cfg.crop_hw
        return win, clip_boxes(b, 0, 0, w, h)

    def _mosaic(self, i: int, rng: np.random.Generator):
        h, w = self.cfg.crop_hw
        yc, xc = int(rng.uniform(0.25, 0.75) * h), int(rng.uniform(0.25, 0.75) * w)
        canvas = np.empty((h, w, 3), np.uint8)
        out = []
        idx = [i, *rng.integers(0, self.n, 3)]
        for k, (x0, y0, x1, y1) in enumerate([(0, 0, xc, yc), (xc, 0, w, yc), (0, yc, xc, h), (xc, yc, w, h)]):
            img, boxes = _rescale(*self.load(int(idx[k])), float(rng.uniform(*self.cfg.scale)))
            win, b = _window(img, boxes, (y1 - y0, x1 - x0), rng)
            canvas[y0:y1, x0:x1] = win
            b[:, [1, 3]] += x0
            b[:, [2, 4]] += y0
            out.append(clip_boxes(b, x0, y0, x1, y1))
        return canvas, np.concatenate(out)

    def _zoomed(self, i: int, rng: np.random.Generator):
        img, boxes = self.load(i)
        if len(boxes) == 0:
            return self._plain(i, rng)
        img, boxes = _rescale(img, boxes, float(rng.uniform(*self.cfg.zoom_scale)))
        h, w = self.cfg.crop_hw
        parts = np.flatnonzero(boxes[:, 0] != HAND_CLASS)  # centred on a part (the second pass looks at parts)
        pick = parts if len(parts) else np.arange(len(boxes))
        b = boxes[int(pick[rng.integers(0, len(pick))])]
        cx = (b[1] + b[3]) / 2 + rng.uniform(-0.35, 0.35) * w
        cy = (b[2] + b[4]) / 2 + rng.uniform(-0.35, 0.35) * h
        ox = int(np.clip(cx - w / 2, 0, max(img.shape[1] - w, 0)))
        oy = int(np.clip(cy - h / 2, 0, max(img.shape[0] - h, 0)))
        win = np.full((h, w, 3), PAD_VALUE, np.uint8)
        part = img[oy:oy + h, ox:ox + w]
        win[:part.shape[0], :part.shape[1]] = part
        out = boxes.copy()
        out[:, [1, 3]] -= ox
        out[:, [2, 4]] -= oy
        return win, clip_boxes(out, 0, 0, w, h)

    def sample(self, i: int, rng: np.random.Generator, strong: bool) -> tuple[np.ndarray, np.ndarray]:
        """One training crop (h, w, 3) uint8 RGB and its boxes (n, 5) float32 [cls, x1, y1, x2, y2]."""
        if self.cfg.zoom_prob > 0 and rng.random() < self.cfg.zoom_prob:
            img, boxes = self._zoomed(i, rng)
        elif strong:
            img, boxes = self._mosaic(i, rng)
            if rng.random() < self.cfg.mixup_prob:
                img2, boxes2 = self._plain(int(rng.integers(0, self.n)), rng, float(rng.uniform(*self.cfg.scale)))
                img = cv2.addWeighted(img, 0.5, img2, 0.5, 0.0)
                boxes = np.concatenate([boxes, boxes2])
        else:
            img, boxes = self._plain(i, rng)
        img = hsv_jitter(img, rng, self.cfg.hsv_gain)
        if rng.random() < self.cfg.flip_prob:
            img = np.ascontiguousarray(img[:, ::-1])
            w = img.shape[1]
            boxes = boxes.copy()
            boxes[:, [1, 3]] = w - boxes[:, [3, 1]]
        return img, boxes.astype(np.float32)
