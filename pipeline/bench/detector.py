"""Detector benchmark (DESIGN.md ``detector``): COCO mAP of the trained YOLOX on frames of recorded demos, CPU fps.

    $ python cli.py bench detector --json runs/bench/detector.json
    >>> from pipeline.bench import detector
    >>> result = detector.run(seed=0)

Two demonstrations (seed 101, layout general; seed 102, layout clutter — seeds used nowhere else) are recorded
once and cached under ``runs/bench_cache/detector/`` (keyed by a hash of the simulator's code and models); every
``FRAME_STRIDE``-th frame is scored against the simulator's visible-part boxes (``gt/boxes.npz``, allowed in
benches). A part with fewer than ``MIN_VISIBLE_PX`` visible pixels (hidden by the hand or another part) is a
"don't care" region (COCO iscrowd): neither a miss nor a false positive.
The recordings have no hand boxes, so the hand class is not scored (``hand``: "not available").
``--weights`` scores another weights file than the default (e.g. ``assets/models/yolox_nano_v3.pt``).
``fps_cpu`` is the whole ``Detector.detect`` call (letterbox, network, NMS) at batch 1 with 2 torch threads, on the
same frames; ``fps_cpu_1thread`` the same with one thread. The machine's load average is recorded beside them: on a
shared 2-core machine a 2-thread OpenMP team waits for its slower thread at every layer, so under load the 1-thread
figure can be several times higher than the 2-thread one; ``fps_cpu_omp_passive`` repeats the 2-thread measurement in
a fresh process with ``OMP_WAIT_POLICY=PASSIVE`` (idle OpenMP threads sleep instead of spinning).
All of these use the detector's default backend (ONNX Runtime when installed, ``backend`` in the JSON) and, for
weights trained for it, its zoomed second pass over the baseplate (``plate_zoom``); ``fps_cpu_torch`` is the same
2-thread measurement with the PyTorch backend, for comparison.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pipeline.bench.options import value
from pipeline.bench.versions import sim_version
from pipeline.errors import UserError
from pipeline.product import PART_NAMES, ROOT

CACHE = ROOT / "runs" / "bench_cache" / "detector"
DEMOS = ((101, "general"), (102, "clutter"))
FRAME_STRIDE = 10
MIN_VISIBLE_PX = 40
MIN_BOX_PX = 3
FPS_FRAMES = 60
FPS_THREADS = 2


def demo_dir(seed: int, layout: str) -> Path:
    """The cached recording (recorded on first use, about 3 minutes each)."""
    from pipeline.sim.record import RecordConfig, record

    out = CACHE / f"seed{seed}_{layout}_{sim_version()}"
    if not (out / "gt" / "boxes.npz").is_file():
        print(f"bench detector: recording demo seed {seed} ({layout}) into {out} (cached for later runs)")
        record(out, RecordConfig(seed=seed, layout=layout), force=True)
    return out


def recording_gt(demo: Path, stride: int = FRAME_STRIDE, id_offset: int = 0):
    """Frame paths and COCO gt (dict) of every ``stride``-th frame of a recording; part classes only."""
    from pipeline.representation.detector.evaluate import coco_gt

    gt = np.load(demo / "gt" / "boxes.npz")
    labels = [str(s) for s in gt["labels"]]
    cls = np.array([PART_NAMES.index(n) for n in labels])
    frames = np.arange(0, len(gt["boxes_xyxy"]), stride)
    paths, boxes, ignore = [], [], []
    for i in frames:
        b, px = gt["boxes_xyxy"][i], gt["visible_px"][i]
        ok = np.isfinite(b).all(1)
        wh = b[:, 2:] - b[:, :2]
        hard = (px < MIN_VISIBLE_PX) | (np.nan_to_num(wh, nan=0).min(1) < MIN_BOX_PX)
        boxes.append(np.c_[cls[ok], b[ok]])
        ignore.append(hard[ok])
        paths.append(demo / "rgb" / f"{i:06d}.jpg")
    cam = json.loads((demo / "camera.json").read_text())
    ids = [id_offset + int(i) for i in frames]
    return paths, coco_gt(ids, [(cam["height"], cam["width"])] * len(ids), boxes, ignore), ids


def _merge(gts: list[dict]) -> dict:
    anns = [a for g in gts for a in g["annotations"]]
    for k, a in enumerate(anns):
        a["id"] = k + 1
    return {"images": [im for g in gts for im in g["images"]], "annotations": anns, "categories": gts[0]["categories"]}


def _fps(det, images: list[np.ndarray], threads: int) -> float:
    """Frames per second of ``det.detect`` (batch 1) over ``images`` with ``threads`` torch threads."""
    torch.set_num_threads(threads)
    for img in images[:5]:
        det.detect(img)
    t0 = time.perf_counter()
    for img in images:
        det.detect(img)
    return round(len(images) / (time.perf_counter() - t0), 1)


def _fps_passive(paths: list[Path], threads: int) -> float | None:
    """The same measurement in a fresh process with OMP_WAIT_POLICY=PASSIVE (read only when OpenMP starts): idle
    OpenMP threads sleep instead of spinning, which is what a shared machine needs."""
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    r = subprocess.run([sys.executable, "-m", "pipeline.bench.detector", str(threads), *map(str, paths)], env=env,
                       capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        print(f"bench detector: OMP_WAIT_POLICY=PASSIVE fps run failed: {r.stderr.strip().splitlines()[-1:]}")
        return None
    return float(r.stdout.strip().splitlines()[-1])


def bench_weights() -> Path:
    """The weights file the bench scores: ``--weights`` (or its environment variable), else the default."""
    w = value("detector", "weights")
    return Path(w) if w else DEFAULT_WEIGHTS


def run(seed: int = 0) -> dict:
    del seed  # the demos have fixed seeds (101, 102) so the number is comparable between runs
    from pipeline.representation.detector import NMS_BACKEND, Detector
    from pipeline.representation.detector.dataset import read_image_rgb
    from pipeline.representation.detector.evaluate import evaluate

    n_threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the mAP pass: one thread is the robust choice on a loaded machine (see fps below)
    paths, gts, ids = [], [], []
    for k, (s, layout) in enumerate(DEMOS):
        p, g, i = recording_gt(demo_dir(s, layout), id_offset=k * 1_000_000)
        paths += p
        gts.append(g)
        ids += i
    gt = _merge(gts)
    images = [read_image_rgb(p) for p in paths]
    weights = bench_weights()
    if not weights.is_file():
        raise UserError(f"bench detector --weights: no weights file {weights}")
    det = Detector.load(weights)
    m = evaluate(det, images, gt, ids, classes=PART_NAMES)

    step = max(1, len(images) // FPS_FRAMES)
    sel, sel_paths = images[::step][:FPS_FRAMES], paths[::step][:FPS_FRAMES]
    load0 = os.getloadavg()[0]
    fps = {th: _fps(det, sel, th) for th in (FPS_THREADS, 1)}
    fps_passive = _fps_passive(sel_paths, FPS_THREADS)
    fps_torch = _fps(Detector.load(weights, backend="torch"), sel, FPS_THREADS) if det.backend != "torch" else None
    torch.set_num_threads(n_threads)
    n_ign = sum(a["iscrowd"] for a in gt["annotations"])
    return {"map50": m["map50"], "map50_95": m["map50_95"], "per_class": m["per_class"],
            "hand": "not available (the recordings' gt has no hand boxes)", "images": len(images),
            "gt_boxes": len(gt["annotations"]) - n_ign, "ignored_boxes": n_ign, "fps_cpu": fps[FPS_THREADS],
            "fps_threads": FPS_THREADS, "fps_cpu_1thread": fps[1],
            "fps_cpu_omp_passive": fps_passive, "fps_cpu_torch": fps_torch, "load_average_1min": round(load0, 2),
            "backend": det.backend, "plate_zoom": det.plate_zoom, "model": det.model_name,
            "input_size": [det.input_hw[1], det.input_hw[0]], "weights": str(weights),
            "nms": NMS_BACKEND, "demos": [{"seed": s, "layout": lay} for s, lay in DEMOS],
            "frame_stride": FRAME_STRIDE, "min_visible_px": MIN_VISIBLE_PX,
            "targets": {"map50": 0.95, "map50_95": 0.75, "fps_cpu": 30}}


def rows(result: dict) -> tuple[list[str], list[list]]:
    headers = ["class", "AP@0.5", "AP@0.5:0.95"]
    fmt = lambda v: "-" if v is None else round(v, 3)  # noqa: E731
    out = [[c, fmt(v and v["ap50"]), fmt(v and v["ap50_95"])] for c, v in result["per_class"].items()]
    out.append(["all parts", fmt(result["map50"]), fmt(result["map50_95"])])
    out.append(["hand", result["hand"], ""])
    size = f"{result['model']}, {result['input_size'][0]}x{result['input_size'][1]}, {result.get('backend', 'torch')}"
    if result.get("plate_zoom"):
        size += f" + plate zoom {result['plate_zoom']:g}x"
    out.append([f"fps_cpu ({size}, {result['fps_threads']} threads, load {result['load_average_1min']})",
                result["fps_cpu"], ""])
    out.append([f"fps_cpu ({size}, 1 thread)", result["fps_cpu_1thread"], ""])
    out.append([f"fps_cpu ({size}, {result['fps_threads']} threads, OMP_WAIT_POLICY=PASSIVE)",
                result["fps_cpu_omp_passive"], ""])
    if result.get("fps_cpu_torch") is not None:
        out.append([f"fps_cpu (PyTorch backend, {result['fps_threads']} threads)", result["fps_cpu_torch"], ""])
    out.append(["images", result["images"], ""])
    return headers, out


if __name__ == "__main__":  # python -m pipeline.bench.detector THREADS FRAME... → fps of Detector.detect
    from pipeline.representation.detector import DEFAULT_WEIGHTS, Detector
    from pipeline.representation.detector.dataset import read_image_rgb

    weights = bench_weights()  # the bench's weights, not the default
    print(_fps(Detector.load(weights), [read_image_rgb(Path(p)) for p in sys.argv[2:]], int(sys.argv[1])))
