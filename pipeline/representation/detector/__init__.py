"""YOLOX object detector (nano / tiny) of the seven parts and the demonstrator's hand, in plain PyTorch.

    >>> from pipeline.representation.detector import Detector
    >>> det = Detector.load()                        # DEFAULT_WEIGHTS = assets/models/yolox_nano.pt
    >>> dets = det.detect(rgb)                       # list[Detection(label, score, box x1 y1 x2 y2)]
    $ python cli.py train-detector runs/synth/train --val runs/synth/val --out runs/det/yolox_nano.pt

Modules: ``model`` (CSPDarknet + PAFPN + decoupled head), ``simota`` (label assignment), ``loss``, ``augment``
(letterbox, Mosaic, MixUp, HSV, flip), ``dataset`` (COCO folders), ``train``, ``evaluate`` (pycocotools mAP),
``weights`` (file format), ``infer`` (Detector, NMS).
"""

from pipeline.representation.detector.classes import CLASSES, DEFAULT_INPUT_HW, DEFAULT_WEIGHTS
from pipeline.representation.detector.infer import NMS_BACKEND, Detection, Detector

__all__ = ["CLASSES", "DEFAULT_INPUT_HW", "DEFAULT_WEIGHTS", "NMS_BACKEND", "Detection", "Detector"]
