"""``bench calibrate``: the hand–eye calibration (``pipeline/reproduction/calibrate.py``) on every camera preset,
several seeds each (the prior's tape-measure error, the board views and the depth noise drawn from the seed),
scored against the simulator's true camera pose.

    python cli.py bench calibrate --json docs/bench/calibrate.json

Fields: ``cases`` (per camera and seed: ``error_mm``, ``error_deg``, ``residual_mm``, ``residual_deg``, ``views``),
per camera the median and worst error, and over all: ``median_error_mm``, ``max_error_mm``, ``median_error_deg``,
``max_error_deg``. Seeds 4000 + 10·seed + k, never used while developing.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from pipeline.sim.camera import CAMERAS

SEEDS_PER_CAMERA = 3
TARGET_MM, TARGET_DEG = 2.0, 0.2  # what a careful hand-eye calibration achieves on a real cell


def run(seed: int = 0) -> dict:
    from tqdm import tqdm

    from pipeline.reproduction.calibrate import run_calibrate

    cases = []
    jobs = [(cam, 4000 + 10 * seed + k) for cam in CAMERAS for k in range(SEEDS_PER_CAMERA)]
    for cam, s in tqdm(jobs, desc="calibrations", unit="cell"):
        with tempfile.TemporaryDirectory() as tmp:
            r = run_calibrate(Path(tmp) / "out", seed=s, camera=cam, progress=False)
        cases.append({"camera": cam, "seed": s, **{k: r[k] for k in ("error_mm", "error_deg", "residual_mm",
                                                                      "residual_deg", "views", "prior_off_mm")}})
    per_camera = {}
    for cam in CAMERAS:
        cs = [c for c in cases if c["camera"] == cam]
        per_camera[cam] = {"median_error_mm": float(np.median([c["error_mm"] for c in cs])),
                           "max_error_mm": float(max(c["error_mm"] for c in cs)),
                           "median_error_deg": float(np.median([c["error_deg"] for c in cs])),
                           "max_error_deg": float(max(c["error_deg"] for c in cs)),
                           "median_residual_mm": float(np.median([c["residual_mm"] for c in cs]))}
    e_mm, e_deg = [c["error_mm"] for c in cases], [c["error_deg"] for c in cases]
    return {"cases": cases, "per_camera": per_camera, "median_error_mm": float(np.median(e_mm)),
            "max_error_mm": float(max(e_mm)), "median_error_deg": float(np.median(e_deg)),
            "max_error_deg": float(max(e_deg)),
            "prior_off_mm_median": float(np.median([c["prior_off_mm"] for c in cases]))}


def rows(result: dict) -> tuple[list[str], list[list]]:
    out = [[cam, f"{v['median_error_mm']:.2f}", f"{v['max_error_mm']:.2f}", f"{v['median_error_deg']:.3f}",
            f"{v['max_error_deg']:.3f}", f"{v['median_residual_mm']:.2f}"] for cam, v in result["per_camera"].items()]
    out.append(["all", f"{result['median_error_mm']:.2f}", f"{result['max_error_mm']:.2f}",
                f"{result['median_error_deg']:.3f}", f"{result['max_error_deg']:.3f}", ""])
    return ["camera", "error mm (median)", "max", "error deg (median)", "max", "residual mm"], out


def verdicts(result: dict) -> list[list]:
    return [["worst translation error", f"≤ {TARGET_MM} mm", f"{result['max_error_mm']:.2f} mm",
             result["max_error_mm"] <= TARGET_MM],
            ["worst rotation error", f"≤ {TARGET_DEG}°", f"{result['max_error_deg']:.3f}°",
             result["max_error_deg"] <= TARGET_DEG]]


def notes(result: dict) -> list[str]:
    return [f"The calibration starts from a prior {result['prior_off_mm_median']:.0f} mm (median) from its result: a "
            "camera placed by hand and measured with a tape. The residual is the spread of the board's place on the "
            "gripper over the views, the figure a real cell reports without ground truth."]
