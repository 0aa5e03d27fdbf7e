"""Per-epoch validation during training: COCO mAP of a model on (a fixed subset of) a val COCO folder.

    >>> val = Validator(Path("runs/synth/val"), input_hw=(480, 640), max_images=200)
    >>> val(ema.module)     # {"map50": ..., "map50_95": ..., "per_class": {...}, "seconds": ...}

The model is copied, fused and run through the same ``Detector`` as at inference, so the number is what a user gets.
"""

from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np
import torch

from pipeline.representation.detector.dataset import read_image_rgb, read_records
from pipeline.representation.detector.evaluate import coco_gt, evaluate
from pipeline.representation.detector.infer import Detector


class Validator:
    def __init__(self, root: Path, input_hw: tuple[int, int], max_images: int = 200):
        records = read_records(Path(root))
        if len(records) > max_images:
            records = [records[i] for i in np.linspace(0, len(records) - 1, max_images).round().astype(int)]
        self.records = records
        self.input_hw = input_hw
        self.hws = [read_image_rgb(r.path).shape[:2] for r in records]  # also refuses a corrupt image early
        self.gt = coco_gt([r.image_id for r in records], self.hws,
                          [np.concatenate([r.boxes, r.ignored]) for r in records],
                          [np.r_[np.zeros(len(r.boxes), bool), np.ones(len(r.ignored), bool)] for r in records])

    def __call__(self, model: torch.nn.Module) -> dict:
        t0 = time.perf_counter()
        det = Detector(copy.deepcopy(model).float(), self.input_hw)
        images = (read_image_rgb(r.path) for r in self.records)
        m = evaluate(det, images, self.gt, [r.image_id for r in self.records])
        m["seconds"] = round(time.perf_counter() - t0, 1)
        return m
