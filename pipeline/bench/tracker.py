"""Tracker benchmark (DESIGN.md ``tracker``): our tracker vs Open3D point-to-plane ICP, against gt poses.

    $ python cli.py bench tracker --json runs/bench/tracker.json
    >>> from pipeline.bench import tracker
    >>> result = tracker.run(seed=0)                 # demos of seeds 201 (+ seed), recorded once into runs/bench_cache/

Protocol. Each demo (seeds not used in development; recorded with ``record`` defaults and cached)
is replayed by :class:`Perception` exactly as ``cli.py replay`` does. The detection source is the
trained detector (default); ``boxes="gt"`` (``bench tracker --boxes gt``) feeds boxes of the
simulator's segmentation instead, for use before detector weights exist — the result says which.
The ICP baseline (Open3D ``registration_icp``, point-to-plane, 1 cm then 5 mm correspondence
distance) tracks every part frame to frame from the *same initial poses* as ours: whenever our
tracker (re)initialises a part, the ICP track of that part restarts from the same pose. Its source
points are the same visible surface points of the nearest view; its target the back-projected
depth within the part's bounding sphere around the last pose, with normals from 20 neighbours.

Measures, over frames where the part is *visible* (gt visible pixels >= 25 % of its median count
over the demo):
* translation error of the part origin (on the symmetry axis, so symmetry-free), mm;
* rotation error, symmetry-aware: gears — the least geodesic angle over the 2π/teeth rotations
  about +Z; shafts (continuous symmetry about +Z) — the angle between the +Z axes; the baseplate —
  the plain geodesic angle;
* ``adds_auc``: BOP-style area under the ADD-S accuracy curve for thresholds 0..10 cm (ADD-S = mean
  distance from each model vertex under the estimate to the nearest vertex under gt); a missing
  estimate counts as infinite error;
* ``tracked_fraction``: visible frames with a valid estimate whose translation error is < 1 cm;
  ``tracked_fraction_with_in_hand`` the same where a part hidden in the hand counts with its fingertip-following
  prediction (``Representation.motion``: what ``learn`` reads), held apart from the measurements;
* ``fps``: frames per second for all seven parts together (reading frames excluded), plus a profile.
Medians are over visible frames with a valid estimate.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from pipeline import geometry as G
from pipeline.bench.options import value
from pipeline.errors import UserError
from pipeline.io.recording import Recording
from pipeline.product import PART_NAMES, ROOT
from pipeline.representation.perception import Perception, load_default_detector
from pipeline.representation.replay import run_tracking
from pipeline.representation.tracker.model import load_model
from pipeline.representation.tracker.tracker import yaw_period

CACHE = ROOT / "runs" / "bench_cache"
SEEDS = (201,)


class GtBoxes:
    """Detection source from the simulator's boxes (bench/test scaffolding only)."""

    def __init__(self, folder: Path, min_px: int = 30):
        z = np.load(Path(folder) / "gt" / "boxes.npz")
        self.labels, self.boxes, self.px = list(z["labels"]), z["boxes_xyxy"], z["visible_px"]
        self.min_px, self.i = min_px, 0

    def set_frame(self, i: int) -> None:
        self.i = i

    def __call__(self, rgb: np.ndarray) -> list:
        from types import SimpleNamespace
        return [SimpleNamespace(label=p, score=1.0, box=self.boxes[self.i, j]) for j, p in enumerate(self.labels)
                if self.px[self.i, j] >= self.min_px]


def rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray, name: str) -> np.ndarray:
    """Symmetry-aware rotation error (degrees), batched over (..., 3, 3)."""
    per = yaw_period(name)
    if per == 0:
        return np.degrees(G.axis_tilt(R_est, R_gt))
    n = int(round(2 * np.pi / per))
    Rz = G.rot_z(np.arange(n) * per)  # (n, 3, 3)
    ang = G.rotation_distance(R_gt[..., None, :, :] @ Rz, R_est[..., None, :, :])
    return np.degrees(ang.min(-1))


def adds(T_est: np.ndarray, T_gt: np.ndarray, verts: np.ndarray) -> np.ndarray:
    out = np.full(len(T_est), np.inf)
    for k in range(len(T_est)):
        if not np.all(np.isfinite(T_est[k])):
            continue
        tree = cKDTree(G.transform_points(T_gt[k], verts))
        out[k] = tree.query(G.transform_points(T_est[k], verts))[0].mean()
    return out


def adds_auc(err_m: np.ndarray, max_m: float = 0.10) -> float:
    th = np.linspace(0.0, max_m, 101)[1:]
    return float(np.mean([(err_m < t).mean() for t in th])) if len(err_m) else float("nan")


def icp_baseline(rec: Recording, poses_ours: np.ndarray, inits: list[tuple[int, int]],
                 progress: bool = True) -> tuple[np.ndarray, float]:
    """Frame-to-frame point-to-plane ICP per part, restarted from our pose at each of our (re)inits."""
    import open3d as o3d

    K = rec.camera.K
    T_all = np.full_like(poses_ours, np.nan)
    starts = {}
    for i, j in inits:
        starts.setdefault(i, []).append(j)
    models = [load_model(p) for p in PART_NAMES]
    cur: dict[int, np.ndarray] = {}
    t_icp = 0.0
    reg = o3d.pipelines.registration
    for i in tqdm(range(len(rec)), unit="frame", desc="icp baseline", disable=not progress):
        for j in starts.get(i, []):
            cur[j] = poses_ours[i, j].copy()
        if not cur:
            continue
        rgb, depth = rec.frame(i)
        if rgb is None:
            continue
        t0 = time.perf_counter()
        pts = G.depth_to_points(K, depth)
        for j, T in list(cur.items()):
            m = models[j]
            c = G.transform_points(T, m.centre)
            uv = G.project(K, c)
            if not np.all(np.isfinite(uv)) or c[2] < 0.1:
                cur.pop(j)
                continue
            r_px = 1.5 * m.radius * K[0, 0] / c[2]
            u0, u1 = int(max(uv[0] - r_px, 0)), int(min(uv[0] + r_px + 1, depth.shape[1]))
            v0, v1 = int(max(uv[1] - r_px, 0)), int(min(uv[1] + r_px + 1, depth.shape[0]))
            P = pts[v0:v1, u0:u1].reshape(-1, 3)
            P = P[(P[:, 2] > 0) & (np.linalg.norm(P - c, axis=1) < 1.5 * m.radius)]
            if len(P) < 20:
                T_all[i, j] = T
                continue
            tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
            tgt.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
            src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(m.surface_pts[m.nearest_view(T)]))
            for dist in (0.01, 0.005):
                T = reg.registration_icp(src, tgt, dist, T, reg.TransformationEstimationPointToPlane(),
                                         reg.ICPConvergenceCriteria(max_iteration=10)).transformation
            cur[j] = np.asarray(T)
            T_all[i, j] = cur[j]
        t_icp += time.perf_counter() - t0
    return T_all, t_icp


def _translation_errors_mm(T_est: np.ndarray, valid: np.ndarray, T_gt: np.ndarray, vis: np.ndarray,
                           j: int) -> tuple[np.ndarray, np.ndarray]:
    """(frames with an estimate among the visible ones (T,) bool, their translation errors in mm) of part j."""
    ok = vis & valid[:, j] & np.all(np.isfinite(T_est[:, j]), axis=(1, 2))
    return ok, np.linalg.norm(T_est[ok, j, :3, 3] - T_gt[ok, j, :3, 3], axis=1) * 1000


def tracked_fractions(T_est: np.ndarray, valid: np.ndarray, T_gt: np.ndarray, visible: np.ndarray) -> dict:
    """``tracked_fraction`` per part and over all parts: visible frames with an estimate < 1 cm off."""
    counts = {p: (int(np.sum(_translation_errors_mm(T_est, valid, T_gt, visible[:, j], j)[1] < 10.0)),
                  int(visible[:, j].sum())) for j, p in enumerate(PART_NAMES)}
    return {"per_part": {p: a / max(b, 1) for p, (a, b) in counts.items()},
            "all": sum(a for a, _ in counts.values()) / max(sum(b for _, b in counts.values()), 1)}


def score(T_est: np.ndarray, valid: np.ndarray, T_gt: np.ndarray, visible: np.ndarray) -> dict:
    per_part, te_all, re_all, ad_all = {}, [], [], []
    tracked = tracked_fractions(T_est, valid, T_gt, visible)
    for j, p in enumerate(PART_NAMES):
        vis = visible[:, j]
        ok, te = _translation_errors_mm(T_est, valid, T_gt, vis, j)
        re = rotation_error_deg(T_est[ok, j, :3, :3], T_gt[ok, j, :3, :3], p)
        Te = np.where(ok[:, None, None], T_est[:, j], np.nan)[vis]
        ad = adds(Te, T_gt[vis, j], load_model(p).vertices)
        per_part[p] = {"median_translation_error_mm": float(np.median(te)) if len(te) else None,
                       "median_rotation_error_deg": float(np.median(re)) if len(re) else None,
                       "adds_auc": adds_auc(ad), "tracked_fraction": float(tracked["per_part"][p]),
                       "visible_frames": int(vis.sum())}
        te_all.append(te)
        re_all.append(re)
        ad_all.append(ad)
    te, re = np.concatenate(te_all), np.concatenate(re_all)
    return {"median_translation_error_mm": float(np.median(te)), "median_rotation_error_deg": float(np.median(re)),
            "adds_auc": adds_auc(np.concatenate(ad_all)), "tracked_fraction": float(tracked["all"]),
            "per_part": per_part}


def demo_folder(seed: int) -> Path:
    folder = CACHE / f"seed{seed}" / "demo"
    if not (folder / "camera.json").is_file():
        from pipeline.sim.record import RecordConfig, record
        record(folder, RecordConfig(seed=seed), force=True)
    return folder


def bench_demo(folder: Path, boxes: str = "detector", max_frames: int | None = None, progress: bool = True,
               detect=None) -> dict:
    rec = Recording(folder)
    if max_frames is not None:
        rec._rgb, rec._depth, rec.t = rec._rgb[:max_frames], rec._depth[:max_frames], rec.t[:max_frames]
    gt_boxes = GtBoxes(folder) if boxes == "gt" else None
    per = Perception(rec.camera, detect=gt_boxes or detect)
    res = run_tracking(rec, per, progress=progress, before_frame=gt_boxes.set_frame if gt_boxes else None)
    rep = res["representation"]
    inits = sorted({(i, PART_NAMES.index(p)) for i, p in per.init_events if rep.valid[i, PART_NAMES.index(p)]})
    gt = np.load(folder / "gt" / "poses.npz")["T_cam_part"][: len(rec)]
    px = np.load(folder / "gt" / "boxes.npz")["visible_px"][: len(rec)]
    visible = px >= 0.25 * np.nanmedian(np.where(px > 0, px, np.nan), axis=0, keepdims=True)
    ours = score(rep.poses, rep.valid, gt, visible)
    _, motion_poses, known = rep.motion()  # + the fingertip-following prediction of a part hidden in the hand
    with_hand = tracked_fractions(motion_poses, known, gt, visible)  # (no ADD-S a second time: only this figure)
    ours["tracked_fraction_with_in_hand"] = float(with_hand["all"])
    for name, part in ours["per_part"].items():
        part["tracked_fraction_with_in_hand"] = float(with_hand["per_part"][name])
    ours["fps"] = res["fps"]
    ours["profile_s"] = res["profile_s"]
    T_icp, t_icp = icp_baseline(rec, rep.poses, inits, progress)
    icp = score(T_icp, np.all(np.isfinite(T_icp), axis=(2, 3)), gt, visible)
    icp["fps"] = len(rec) / max(t_icp, 1e-9)
    return {"demo": str(folder), "frames": len(rec), "boxes": boxes, "ours": ours, "icp_baseline": icp,
            "reinits": dict(per.reinits), "detector_calls": per.detector_calls}


def run(seed: int = 0, boxes: str | None = None, max_frames: int | None = None) -> dict:
    boxes = boxes or value("tracker", "boxes")
    if boxes not in ("detector", "gt"):
        raise UserError(f"--boxes must be 'detector' or 'gt', not {boxes!r}")
    detect = load_default_detector() if boxes == "detector" else None  # missing weights: fail before any work
    seeds = SEEDS if seed == 0 else (*SEEDS, seed)
    demos = [bench_demo(demo_folder(s), boxes, max_frames, detect=detect) for s in seeds]
    out = {"seeds": list(seeds), "boxes": boxes, "demos": demos}
    for method in ("ours", "icp_baseline"):
        keys = ("median_translation_error_mm", "median_rotation_error_deg", "adds_auc", "tracked_fraction", "fps")
        out[method] = {k: float(np.mean([d[method][k] for d in demos])) for k in keys}
    out["ours"]["tracked_fraction_with_in_hand"] = float(np.mean([d["ours"]["tracked_fraction_with_in_hand"]
                                                                 for d in demos]))
    o, b = out["ours"], out["icp_baseline"]
    out["accuracy_ratio_translation"] = b["median_translation_error_mm"] / max(o["median_translation_error_mm"], 1e-9)
    out["accuracy_ratio_rotation"] = b["median_rotation_error_deg"] / max(o["median_rotation_error_deg"], 1e-9)
    return out


def rows(result: dict) -> tuple[list[str], list[list]]:
    headers = ["method", "median t mm", "median rot deg", "ADD-S AUC", "tracked", "fps"]
    body = [[m, result[m]["median_translation_error_mm"], result[m]["median_rotation_error_deg"],
             result[m]["adds_auc"], result[m]["tracked_fraction"], result[m]["fps"]] for m in ("ours", "icp_baseline")]
    if "tracked_fraction_with_in_hand" in result["ours"]:
        body.insert(1, ["ours + in-hand prediction", "", "", "", result["ours"]["tracked_fraction_with_in_hand"], ""])
    return headers, body
