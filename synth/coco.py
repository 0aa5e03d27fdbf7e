"""COCO (and BOP-style pose) files of a synthetic dataset, and merging shard datasets.

    DIR/annotations.json     COCO: images, annotations, categories (ids 1..8, order of CLASS_NAMES)
    DIR/images/000000.jpg    file_name in annotations.json is relative to DIR: "images/000000.jpg"
    DIR/scene_gt.json        BOP-style: {"<image_id>": [{"obj_id", "cam_R_m2c" (9, row-major),
                             "cam_t_m2c" (mm), "visib_fract", "bbox_visib"}]} for annotated parts
    DIR/scene_camera.json    BOP-style: {"<image_id>": {"cam_K" (9, row-major), "width", "height"}}

Ids: image id = global image index + 1 and annotation id = 100 * image index + k + 1 (k: the
annotation's rank in its image). pycocotools' COCOeval treats the id 0 as "no match", so no id is 0;
ids depend only on the image index, so shards of one dataset never collide and merge as they are.
``area`` is the number of visible pixels of the object (its mask area), not w·h.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.errors import UserError
from pipeline.io.atomic import atomic_dir, atomic_write_json
from synth.annotate import Annotation
from synth.config import CLASS_NAMES

ANNOTATIONS = "annotations.json"


def categories() -> list[dict]:
    return [{"id": k + 1, "name": n, "supercategory": "hand" if n == "hand" else "part"}
            for k, n in enumerate(CLASS_NAMES)]


def file_name(index: int) -> str:
    return f"images/{index:06d}.jpg"


@dataclass
class ImageRecord:
    """One generated image and its annotations (what a worker sends back)."""

    index: int
    width: int
    height: int
    K: np.ndarray  # (3, 3)
    annotations: list[Annotation]
    dropped: int  # annotations below the visibility thresholds
    seconds: float
    notes: dict = field(default_factory=dict)


def coco_dict(records: list[ImageRecord], info: dict) -> dict:
    images, anns = [], []
    for r in sorted(records, key=lambda r: r.index):
        images.append({"id": r.index + 1, "file_name": file_name(r.index), "width": r.width, "height": r.height})
        for k, a in enumerate(r.annotations):
            x, y, w, h = a.bbox_xywh
            anns.append({"id": 100 * r.index + k + 1, "image_id": r.index + 1,
                         "category_id": CLASS_NAMES.index(a.name) + 1, "bbox": [x, y, w, h],
                         "area": a.visible_px, "iscrowd": 0, "visible_fraction": a.visible_fraction})
    return {"info": info, "licenses": [], "images": images, "annotations": anns, "categories": categories()}


def bop_dicts(records: list[ImageRecord]) -> tuple[dict, dict]:
    gt, cams = {}, {}
    for r in sorted(records, key=lambda r: r.index):
        key = str(r.index + 1)
        cams[key] = {"cam_K": np.asarray(r.K).reshape(-1).tolist(), "width": r.width, "height": r.height}
        gt[key] = [{"obj_id": CLASS_NAMES.index(a.name) + 1, "cam_R_m2c": a.T_cam[:3, :3].reshape(-1).tolist(),
                    "cam_t_m2c": (1000.0 * a.T_cam[:3, 3]).tolist(), "visib_fract": a.visible_fraction,
                    "bbox_visib": list(a.bbox_xywh)} for a in r.annotations if a.T_cam is not None]
    return gt, cams


def write_dataset_files(tmp: Path, records: list[ImageRecord], info: dict) -> dict:
    """scene_gt/scene_camera first, annotations.json last (inside the temp folder of atomic_dir)."""
    gt, cams = bop_dicts(records)
    atomic_write_json(tmp / "scene_gt.json", gt)
    atomic_write_json(tmp / "scene_camera.json", cams)
    coco = coco_dict(records, info)
    (tmp / ANNOTATIONS).write_text(json.dumps(coco) + "\n")
    return coco


def merge_shards(shard_dirs: list[Path], out: Path, force: bool = False, link: bool = True) -> dict:
    """One dataset from shard datasets of the same run (``--shard i/n`` each); images hard-linked
    where possible (else copied). Refuses shards with other categories or overlapping images."""
    cocos, gts, cams = [], {}, {}
    for d in shard_dirs:
        path = Path(d) / ANNOTATIONS
        if not path.is_file():
            raise UserError(f"{d} is not a synth dataset (no {ANNOTATIONS})")
        cocos.append(json.loads(path.read_text()))
        for name, acc in (("scene_gt.json", gts), ("scene_camera.json", cams)):
            f = Path(d) / name
            if f.is_file():
                acc.update(json.loads(f.read_text()))
    if any(c["categories"] != categories() for c in cocos):
        raise UserError("merge: the shards have different categories")
    ids = [im["id"] for c in cocos for im in c["images"]]
    if len(ids) != len(set(ids)):
        raise UserError("merge: the shards share images (same shard given twice?)")
    with atomic_dir(out, force=force) as tmp:
        (tmp / "images").mkdir()
        for d, c in zip(shard_dirs, cocos):
            for im in c["images"]:
                src, dst = Path(d) / im["file_name"], tmp / im["file_name"]
                try:
                    if not link:
                        raise OSError
                    os.link(src, dst)
                except OSError:
                    shutil.copy2(src, dst)
        merged = {"info": {**cocos[0]["info"], "merged_from": [str(d) for d in shard_dirs]}, "licenses": [],
                  "images": sorted((im for c in cocos for im in c["images"]), key=lambda im: im["id"]),
                  "annotations": sorted((a for c in cocos for a in c["annotations"]), key=lambda a: a["id"]),
                  "categories": categories()}
        atomic_write_json(tmp / "scene_gt.json", dict(sorted(gts.items(), key=lambda kv: int(kv[0]))))
        atomic_write_json(tmp / "scene_camera.json", dict(sorted(cams.items(), key=lambda kv: int(kv[0]))))
        (tmp / ANNOTATIONS).write_text(json.dumps(merged) + "\n")
    return merged
