"""COCO mAP of a Detector (pycocotools), used by training's per-epoch validation and by ``bench detector``.

    >>> gt = coco_gt_from_records(records, hws)            # or any COCO dict with categories 1..8 = CLASSES
    >>> m = evaluate(detector, images, gt, image_ids)       # {"map50", "map50_95", "per_class": {...}}

Detections are taken at a low score threshold (0.001), as COCO mAP is meant to be measured. ``classes`` restricts
the mean to some classes (the bench reports the seven parts and the hand separately); a class without any ground
truth in the set is left out of the mean (pycocotools' −1).
"""

from __future__ import annotations

import contextlib
import io
import itertools
from collections.abc import Iterable, Sequence

import numpy as np

from pipeline.representation.detector.classes import CLASSES

EVAL_SCORE_THR = 0.001


def coco_categories() -> list[dict]:
    return [{"id": k + 1, "name": n} for k, n in enumerate(CLASSES)]


def detections_to_coco(image_id: int, dets) -> list[dict]:
    out = []
    for d in dets:
        x1, y1, x2, y2 = (float(v) for v in d.box)
        out.append({"image_id": int(image_id), "category_id": CLASSES.index(d.label) + 1,
                    "bbox": [x1, y1, x2 - x1, y2 - y1], "score": float(d.score)})
    return out


def coco_map(gt: dict, det_list: list[dict], classes: Sequence[str] = CLASSES) -> dict:
    """pycocotools bbox evaluation of ``det_list`` against the COCO dict ``gt``, over ``classes``."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    cat_ids = [CLASSES.index(c) + 1 for c in classes]
    present = {a["category_id"] for a in gt["annotations"] if not a.get("iscrowd", 0)}
    cat_ids = [c for c in cat_ids if c in present]
    per_class = {c: None for c in classes}
    if not cat_ids:
        return {"map50": None, "map50_95": None, "per_class": per_class}
    gt = {"info": {}, "licenses": [], **gt}
    for a in gt["annotations"]:
        a.setdefault("area", float(a["bbox"][2] * a["bbox"][3]))
        a.setdefault("iscrowd", 0)
    with contextlib.redirect_stdout(io.StringIO()):
        cg = COCO()
        cg.dataset = gt
        cg.createIndex()
        cd = cg.loadRes(det_list) if det_list else COCO()
        if not det_list:  # pycocotools cannot load an empty result list
            cd.dataset = {"images": gt["images"], "categories": gt["categories"], "annotations": []}
            cd.createIndex()
        ev = COCOeval(cg, cd, "bbox")
        ev.params.catIds = cat_ids
        ev.params.imgIds = [im["id"] for im in gt["images"]]
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    prec = ev.eval["precision"]  # (T iou thresholds, R recall, K classes, A areas, M max dets)
    for k, cid in enumerate(cat_ids):
        p = prec[:, :, k, 0, -1]
        p50 = prec[0, :, k, 0, -1]
        per_class[CLASSES[cid - 1]] = {"ap50": _mean_valid(p50), "ap50_95": _mean_valid(p)}
    return {"map50": float(ev.stats[1]), "map50_95": float(ev.stats[0]), "per_class": per_class}


def _mean_valid(a: np.ndarray) -> float | None:
    a = a[a > -1]
    return float(a.mean()) if a.size else None


def coco_gt(image_ids: Iterable[int], hws: Iterable[tuple[int, int]], boxes_per_image: Iterable[np.ndarray],
            ignore_per_image: Iterable[np.ndarray] | None = None) -> dict:
    """A COCO ground-truth dict from per-image (n, 5) [cls, x1, y1, x2, y2] boxes; ``ignore`` marks boxes
    (iscrowd = 1) that neither count as misses nor make a detection on them a false positive."""
    images, anns = [], []
    ignores = ignore_per_image if ignore_per_image is not None else itertools.repeat(None)
    for image_id, (h, w), boxes, ign in zip(image_ids, hws, boxes_per_image, ignores):
        images.append({"id": int(image_id), "width": int(w), "height": int(h), "file_name": f"{image_id}"})
        for j, (c, x1, y1, x2, y2) in enumerate(np.asarray(boxes, np.float64).reshape(-1, 5)):
            anns.append({"id": len(anns) + 1, "image_id": int(image_id), "category_id": int(c) + 1,
                         "bbox": [x1, y1, x2 - x1, y2 - y1], "area": (x2 - x1) * (y2 - y1),
                         "iscrowd": int(bool(ign[j])) if ign is not None else 0})
    return {"images": images, "annotations": anns, "categories": coco_categories()}


def evaluate(detector, images: Iterable[np.ndarray], gt: dict, image_ids: Sequence[int],
             classes: Sequence[str] = CLASSES, batch: int = 1) -> dict:
    """Run ``detector`` on ``images`` (in the order of ``image_ids``) and score against ``gt``."""
    dets, buf, ids = [], [], iter(image_ids)
    for img in images:
        buf.append(img)
        if len(buf) == batch:
            for res in detector.detect_batch(buf, score_thr=EVAL_SCORE_THR):
                dets += detections_to_coco(next(ids), res)
            buf = []
    if buf:
        for res in detector.detect_batch(buf, score_thr=EVAL_SCORE_THR):
            dets += detections_to_coco(next(ids), res)
    return coco_map(gt, dets, classes)
