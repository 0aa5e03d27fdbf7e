"""Inference: letterbox → fused YOLOX (channels-last, inference mode) → score filter → class-aware NMS.

    >>> det = Detector.load()                           # assets/models/yolox_nano.pt
    >>> for d in det.detect(rgb_uint8_hxwx3, score_thr=0.3):
    ...     print(d.label, d.score, d.box)              # box: x1, y1, x2, y2 in the original image's pixels

A detection's score is objectness × class probability of the best class of its anchor point (YOLOX). NMS is
per class, so a gear standing on the baseplate is not suppressed by it; torchvision's ``batched_nms`` is used if
torchvision is installed, else OpenCV's ``cv2.dnn.NMSBoxesBatched`` (both exact, same result).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from pipeline.representation.detector.augment import letterbox
from pipeline.representation.detector.classes import CLASSES, DEFAULT_WEIGHTS
from pipeline.representation.detector.model import YOLOX
from pipeline.representation.detector.weights import load_weights

try:
    from torchvision.ops import batched_nms as _tv_batched_nms

    NMS_BACKEND = "torchvision"
except ImportError:
    _tv_batched_nms = None
    NMS_BACKEND = "opencv"

PRE_NMS_TOP_K = 1000
MAX_DETECTIONS = 100


@dataclass
class Detection:
    label: str
    score: float
    box: np.ndarray  # (4,) x1, y1, x2, y2, float pixels in the original image


def nms(boxes_xyxy: np.ndarray, scores: np.ndarray, labels: np.ndarray, iou_thr: float) -> np.ndarray:
    """Class-aware non-maximum suppression: indices of the kept boxes, highest score first."""
    if len(boxes_xyxy) == 0:
        return np.zeros(0, np.int64)
    if _tv_batched_nms is not None:
        keep = _tv_batched_nms(torch.as_tensor(boxes_xyxy, dtype=torch.float32), torch.as_tensor(scores).float(),
                               torch.as_tensor(labels), iou_thr)
        return keep.numpy().astype(np.int64)
    xywh = np.concatenate([boxes_xyxy[:, :2], boxes_xyxy[:, 2:] - boxes_xyxy[:, :2]], 1).astype(np.float64)
    keep = cv2.dnn.NMSBoxesBatched(xywh, scores.astype(np.float32), labels.astype(np.int32), 0.0, float(iou_thr))
    keep = np.asarray(keep, np.int64).reshape(-1)
    return keep[np.argsort(-scores[keep], kind="stable")]


def postprocess(out: torch.Tensor, ratios: list[float], image_hws: list[tuple[int, int]], score_thr: float,
                nms_iou: float) -> list[list[Detection]]:
    """Decoded model output (B, A, 5 + C) → detections per image in original pixels."""
    results = []
    for b in range(out.shape[0]):
        o = out[b]
        conf, label = (o[:, 5:] * o[:, 4:5]).max(1)
        keep = conf >= score_thr
        o, conf, label = o[keep], conf[keep], label[keep]
        if conf.numel() > PRE_NMS_TOP_K:
            top = conf.topk(PRE_NMS_TOP_K).indices
            o, conf, label = o[top], conf[top], label[top]
        boxes = torch.cat([o[:, :2] - o[:, 2:4] / 2, o[:, :2] + o[:, 2:4] / 2], 1) / ratios[b]
        h, w = image_hws[b]
        boxes[:, [0, 2]] = boxes[:, [0, 2]].clamp(0, w)
        boxes[:, [1, 3]] = boxes[:, [1, 3]].clamp(0, h)
        boxes, conf, label = boxes.numpy(), conf.numpy(), label.numpy()
        k = nms(boxes, conf, label, nms_iou)[:MAX_DETECTIONS]
        results.append([Detection(CLASSES[int(label[i])], float(conf[i]), boxes[i].astype(np.float64)) for i in k])
    return results


def _check_image(img: np.ndarray) -> None:
    if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an RGB uint8 image (H, W, 3), got {getattr(img, 'dtype', type(img))} "
                         f"{getattr(img, 'shape', '')}")


class Detector:
    """YOLOX detector of the seven parts and the hand (``CLASSES``)."""

    def __init__(self, model: YOLOX, input_hw: tuple[int, int], model_name: str = "nano", meta: dict | None = None):
        self.model = model.eval().fuse().to(memory_format=torch.channels_last)
        self.input_hw = tuple(input_hw)
        self.model_name = model_name
        self.meta = meta or {}
        self.classes = CLASSES

    @classmethod
    def load(cls, path: Path = DEFAULT_WEIGHTS, expect_model: str | None = None) -> Detector:
        model, info = load_weights(Path(path), expect_model)
        return cls(model, info["input_hw"], info["model"], info["meta"])

    def preprocess(self, images: list[np.ndarray]) -> tuple[torch.Tensor, list[float]]:
        batch, ratios = [], []
        for img in images:
            _check_image(img)
            lb, r = letterbox(img, self.input_hw)
            batch.append(lb)
            ratios.append(r)
        x = torch.from_numpy(np.stack(batch)).permute(0, 3, 1, 2).float()
        return x.contiguous(memory_format=torch.channels_last), ratios

    def detect_batch(self, images: list[np.ndarray], score_thr: float = 0.3,
                     nms_iou: float = 0.45) -> list[list[Detection]]:
        if len(images) == 0:
            return []
        x, ratios = self.preprocess(images)
        with torch.inference_mode():
            out = self.model(x)
        return postprocess(out, ratios, [img.shape[:2] for img in images], score_thr, nms_iou)

    def detect(self, image: np.ndarray, score_thr: float = 0.3, nms_iou: float = 0.45) -> list[Detection]:
        """Detections in one RGB uint8 image (H, W, 3), highest score first."""
        return self.detect_batch([image], score_thr, nms_iou)[0]
