"""The detector's classes, in output order (COCO category id = index + 1): the seven parts, then the hand."""

from __future__ import annotations

from pipeline.product import DETECTOR_CLASSES, ROOT

CLASSES: tuple[str, ...] = DETECTOR_CLASSES
DEFAULT_WEIGHTS = ROOT / "assets" / "models" / "yolox_nano.pt"
DEFAULT_INPUT_HW = (480, 640)  # the recordings' native frame size: the parts are small, so no downscaling

__all__ = ["CLASSES", "DEFAULT_WEIGHTS", "DEFAULT_INPUT_HW"]
