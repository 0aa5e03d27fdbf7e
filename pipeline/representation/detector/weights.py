"""The detector weights file: model size, class list, input size and the (EMA) state dict, in one small file.

    >>> save_weights(Path("assets/models/yolox_nano.pt"), model, "nano", (480, 640), meta={"epochs": 12})
    >>> model, info = load_weights(Path("assets/models/yolox_nano.pt"))   # checked against CLASSES

Format (``torch.save`` of a dict, read with ``weights_only=True``): ``format`` = "yolox-weights", ``version`` = 1,
``model`` ("nano" | "tiny"), ``classes`` (list of str, output order), ``input_hw`` ([H, W], multiples of 32),
``state_dict`` (float16 parameters; BatchNorm running statistics kept in float32, whose variances of 0..255 inputs
can exceed the float16 range), ``meta`` (training summary: dataset, epochs, seed, val mAP, ...).
"""

from __future__ import annotations

import io
from pathlib import Path

import torch

from pipeline.errors import UserError
from pipeline.io.atomic import atomic_write_bytes
from pipeline.representation.detector.classes import CLASSES
from pipeline.representation.detector.model import SIZES, YOLOX, build_model

FORMAT = "yolox-weights"
VERSION = 1


def check_input_hw(input_hw) -> tuple[int, int]:
    h, w = (int(v) for v in input_hw)
    if h <= 0 or w <= 0 or h % 32 or w % 32:
        raise UserError(f"input size {h}x{w} (HxW) must be positive multiples of 32")
    return h, w


def save_weights(path: Path, model: YOLOX, size: str, input_hw: tuple[int, int], meta: dict | None = None) -> None:
    sd = {k: (v.detach().cpu().float() if "running_" in k else v.detach().cpu().half()) if v.is_floating_point()
          else v.detach().cpu() for k, v in model.state_dict().items()}
    blob = {"format": FORMAT, "version": VERSION, "model": size, "classes": list(CLASSES),
            "input_hw": list(check_input_hw(input_hw)), "state_dict": sd, "meta": meta or {}}
    buf = io.BytesIO()
    torch.save(blob, buf)
    atomic_write_bytes(Path(path), buf.getvalue())


def read_blob(path: Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"detector weights {path} not found (train them with `cli.py train-detector`)")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means "not our file"
        raise UserError(f"{path} is not a detector weights file ({type(e).__name__})") from e
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise UserError(f"{path} is not a detector weights file (no '{FORMAT}' header)")
    if blob.get("version") != VERSION:
        raise UserError(f"{path}: weights format version {blob.get('version')} is not supported (want {VERSION})")
    return blob


def check_compatible(blob: dict, path: Path, expect_model: str | None = None) -> None:
    classes = list(blob.get("classes", []))
    if classes != list(CLASSES):
        raise UserError(f"{path} was trained for classes {classes}, this detector needs {list(CLASSES)}")
    if blob.get("model") not in SIZES:
        raise UserError(f"{path}: unknown model size {blob.get('model')!r} (valid: {', '.join(SIZES)})")
    if expect_model is not None and blob["model"] != expect_model:
        raise UserError(f"{path} holds a YOLOX-{blob['model']} model, expected YOLOX-{expect_model}")


def load_weights(path: Path, expect_model: str | None = None) -> tuple[YOLOX, dict]:
    """The model (float32, eval mode) and the file's header (``model``, ``classes``, ``input_hw``, ``meta``)."""
    path = Path(path)
    blob = read_blob(path)
    check_compatible(blob, path, expect_model)
    model = build_model(blob["model"], len(CLASSES))
    try:
        model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in blob["state_dict"].items()})
    except (RuntimeError, AttributeError) as e:
        raise UserError(f"{path}: the state dict does not fit a YOLOX-{blob['model']} model") from e
    info = {k: blob[k] for k in ("model", "classes", "meta")}
    info["input_hw"] = check_input_hw(blob["input_hw"])
    return model.eval(), info
