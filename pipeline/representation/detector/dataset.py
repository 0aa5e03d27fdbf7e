"""COCO detection datasets (as written by ``python cli.py synth``) for training and validation.

    >>> ds = CocoDataset(Path("runs/synth/train"), input_hw=(480, 640))
    >>> img_lb, boxes = ds.load_letterboxed(0)   # letterboxed RGB uint8, (n, 5) [cls, x1, y1, x2, y2] in its pixels

Layout: ``DIR/annotations.json`` with ``images`` (``id``, ``file_name`` relative to DIR — or to DIR/images —,
``width``, ``height``), ``annotations`` (``image_id``, ``category_id``, ``bbox`` = x, y, w, h in pixels, optional
``iscrowd``/``ignore``) and ``categories`` whose names are the detector's classes (ids 1..8 in CLASSES order).
Categories are matched by name, so a dataset with the classes in another id order still trains correctly; a
dataset with an unknown class name is refused. Ignored (``iscrowd``/``ignore``) boxes are not trained on.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline.errors import UserError
from pipeline.representation.detector.augment import letterbox
from pipeline.representation.detector.classes import CLASSES


@dataclass(frozen=True)
class ImageRecord:
    image_id: int
    path: Path
    boxes: np.ndarray  # (n, 5) float32: class index, x1, y1, x2, y2 in original pixels
    ignored: np.ndarray  # (m, 5) the same for iscrowd/ignore boxes (not trained on; "don't care" in evaluation)


def read_image_rgb(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise UserError(f"cannot read image {path} (missing or corrupt)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def load_coco_json(root: Path) -> dict:
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"dataset folder {root} does not exist")
    ann = root / "annotations.json"
    if not ann.is_file():
        raise UserError(f"{root} has no annotations.json (expected a COCO dataset written by `cli.py synth`)")
    try:
        coco = json.loads(ann.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{ann} is not valid JSON: {e}") from e
    for key in ("images", "annotations", "categories"):
        if not isinstance(coco.get(key), list):
            raise UserError(f"{ann} is not a COCO detection file (no '{key}' list)")
    return coco


def category_map(coco: dict, where: Path) -> dict[int, int]:
    """COCO category id → index into CLASSES, matched by name."""
    out = {}
    for c in coco["categories"]:
        name = c.get("name")
        if name not in CLASSES:
            raise UserError(f"{where}: category {name!r} is not a detector class ({', '.join(CLASSES)})")
        out[int(c["id"])] = CLASSES.index(name)
    return out


def resolve_image(root: Path, file_name: str) -> Path:
    for p in (root / file_name, root / "images" / file_name):
        if p.is_file():
            return p
    raise UserError(f"image {file_name!r} of {root / 'annotations.json'} not found in {root} or {root / 'images'}")


def read_records(root: Path) -> list[ImageRecord]:
    root = Path(root)
    coco = load_coco_json(root)
    cats = category_map(coco, root / "annotations.json")
    per_image: dict[int, list] = {}
    ignored: dict[int, list] = {}
    for a in coco["annotations"]:
        try:
            x, y, w, h = (float(v) for v in a["bbox"])
            cls = cats[int(a["category_id"])]
            image_id = int(a["image_id"])
        except (KeyError, TypeError, ValueError) as e:
            raise UserError(f"{root / 'annotations.json'}: bad annotation {a.get('id')!r} ({e})") from e
        if w > 0 and h > 0:
            into = ignored if a.get("iscrowd", 0) or a.get("ignore", 0) else per_image
            into.setdefault(image_id, []).append([cls, x, y, x + w, y + h])
    records = []
    for im in coco["images"]:
        try:
            image_id, file_name = int(im["id"]), str(im["file_name"])
        except (KeyError, TypeError, ValueError) as e:
            raise UserError(f"{root / 'annotations.json'}: bad image entry ({e})") from e
        boxes = np.asarray(per_image.get(image_id, []), np.float32).reshape(-1, 5)
        ign = np.asarray(ignored.get(image_id, []), np.float32).reshape(-1, 5)
        records.append(ImageRecord(image_id, resolve_image(root, file_name), boxes, ign))
    if not records:
        raise UserError(f"{root / 'annotations.json'} lists no images")
    return records


class CocoDataset:
    """Records of one or more COCO folders (concatenated, in the order given); images are read and letterboxed on
    demand (nothing cached: a few GB)."""

    def __init__(self, root: Path | list[Path] | tuple[Path, ...], input_hw: tuple[int, int], verify: bool = True):
        roots = [Path(r) for r in root] if isinstance(root, (list, tuple)) else [Path(root)]
        self.roots = roots
        self.root = roots[0]
        self.input_hw = tuple(input_hw)
        self.records = [r for one in roots for r in read_records(one)]
        if verify:  # a corrupt image is refused now, not an hour into training (1/8-size decode: ~1 ms each)
            for r in self.records:
                if cv2.imread(str(r.path), cv2.IMREAD_REDUCED_GRAYSCALE_8) is None:
                    raise UserError(f"cannot read image {r.path} (missing or corrupt)")

    def __len__(self) -> int:
        return len(self.records)

    def load_letterboxed(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        rec = self.records[i]
        img, r = letterbox(read_image_rgb(rec.path), self.input_hw)
        boxes = rec.boxes.copy()
        boxes[:, 1:] *= r
        return img, boxes

    def n_boxes_per_class(self) -> np.ndarray:
        counts = np.zeros(len(CLASSES), np.int64)
        for r in self.records:
            np.add.at(counts, r.boxes[:, 0].astype(int), 1)
        return counts
