"""A COCO detector dataset from recorded demonstrations: the demo camera's own views of our simulated cell.

    $ python cli.py synth-from-recordings runs/det_demos/s600 runs/det_demos/s601 --out runs/synth/demo_frames
    >>> export([Path("runs/det_demos/s600")], Path("runs/synth/demo_frames"), stride=5)

Why: the detector is trained on images this project renders (issue 4), and a recording (``cli.py record``) is
one of them — the same renderer, seen from the demo camera, with the assembly states (shafts standing in their
holes, gears on them) and the hand that domain-randomised ``synth`` scenes show less often. The bench
(``bench detector``) scores other recordings (seeds 101, 102), so these are never its frames.

Every ``stride``-th frame; boxes from the recording's ``gt/boxes.npz`` (tight boxes of the visible pixels of each
part, and of the hand without its sleeve, as in ``synth``). The rule for hard cases is the bench's: a part or hand
with fewer than ``MIN_VISIBLE_PX`` visible pixels, or a box thinner than ``MIN_BOX_PX``, is a "don't care" box
(COCO ``iscrowd``: neither trained as the object nor as background). Images are hard-linked (copied across file
systems). Output layout and ids as in :mod:`synth.coco`; written atomically.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.bench.detector import MIN_BOX_PX, MIN_VISIBLE_PX  # the bench's don't-care rule, not a copy of it
from pipeline.errors import UserError
from pipeline.io.atomic import atomic_dir
from synth.coco import ANNOTATIONS, categories, file_name
from synth.config import CLASS_NAMES


def _boxes(rec: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """(class names, boxes (T, n, 4) x0 y0 x1 y1 exclusive, visible px (T, n)) of a recording, hand included."""
    f = rec / "gt" / "boxes.npz"
    if not f.is_file():
        raise UserError(f"{rec} is not a recording with ground truth (no gt/boxes.npz; make one with `cli.py record`)")
    gt = np.load(f)
    if "hand_box_xyxy" not in gt:
        raise UserError(f"{f} has no hand boxes (recorded before they were written): record it again")
    names = [str(x) for x in gt["labels"]] + ["hand"]
    unknown = sorted(set(names) - set(CLASS_NAMES))
    if unknown:
        raise UserError(f"{f}: classes {unknown} are not the detector's ({', '.join(CLASS_NAMES)})")
    boxes = np.concatenate([gt["boxes_xyxy"], gt["hand_box_xyxy"][:, None]], axis=1)
    px = np.concatenate([gt["visible_px"], gt["hand_visible_px"][:, None]], axis=1)
    return names, boxes, px


def export(recordings: list[Path], out: Path, stride: int = 5, force: bool = False, progress: bool = True) -> dict:
    """Write the dataset; returns a summary (images, boxes per class, don't-care boxes)."""
    if stride < 1:
        raise UserError(f"--stride must be >= 1, got {stride}")
    plan = []
    for rec in map(Path, recordings):
        names, boxes, px = _boxes(rec)
        cam = json.loads((rec / "camera.json").read_text())
        for i in range(0, len(boxes), stride):
            src = rec / "rgb" / f"{i:06d}.jpg"
            if not src.is_file():
                raise UserError(f"{rec}: frame {src.name} missing (an incomplete recording?)")
            plan.append((rec, i, src, names, boxes[i], px[i], cam["width"], cam["height"]))
    if not plan:
        raise UserError("no frames to export")
    images, anns = [], []
    counts = {n: 0 for n in CLASS_NAMES}
    dont_care = 0
    with atomic_dir(out, force=force) as tmp:
        (tmp / "images").mkdir()
        for k, (rec, _i, src, names, b, n_px, w, h) in enumerate(tqdm(plan, desc="export", unit="img",
                                                                   disable=not progress)):
            dst = tmp / file_name(k)
            try:
                os.link(src, dst)
            except OSError:
                shutil.copy2(src, dst)
            images.append({"id": k + 1, "file_name": file_name(k), "width": w, "height": h,
                           "source": f"{rec.name}/rgb/{src.name}"})
            rank = 0
            for name, box, vis in zip(names, b, n_px):
                if not np.isfinite(box).all() or vis == 0:
                    continue
                x0, y0, x1, y1 = (float(v) for v in box)
                hard = vis < MIN_VISIBLE_PX or min(x1 - x0, y1 - y0) < MIN_BOX_PX
                anns.append({"id": 100 * k + rank + 1, "image_id": k + 1, "category_id": CLASS_NAMES.index(name) + 1,
                             "bbox": [x0, y0, x1 - x0, y1 - y0], "area": int(vis), "iscrowd": int(hard)})
                rank += 1
                if hard:
                    dont_care += 1
                else:
                    counts[name] += 1
        info = {"description": "frames of recorded demonstrations (synth/from_recordings.py)", "stride": stride,
                "recordings": [str(r) for r in recordings], "min_visible_px": MIN_VISIBLE_PX}
        coco = {"info": info, "licenses": [], "images": images, "annotations": anns, "categories": categories()}
        (tmp / ANNOTATIONS).write_text(json.dumps(coco) + "\n")
    return {"images": len(images), "boxes": counts, "dont_care": dont_care, "out": str(out)}


def print_summary(summary: dict) -> None:
    from pipeline.report import table

    rows = [[n, c] for n, c in summary["boxes"].items()] + [["don't care (iscrowd)", summary["dont_care"]],
                                                           ["images", summary["images"]]]
    print(table(["class", "boxes"], rows))
    print(f"wrote {summary['out']}")
