"""Boxes from the segmentation mask, and the visible fraction of every target.

    >>> anns = annotate(client, scene, frame.seg, cfg)   # list[Annotation], occluded ones dropped

Box: the tight box around the target's *visible* pixels in the main render, COCO [x, y, w, h]
with pixel edges (pixel column u covers [u, u + 1)), so w = u_max + 1 - u_min.

Visible fraction = visible pixels / pixels of the same target rendered *alone* (every other body
parked out of view, the table kept: it occludes nothing above it) in the same camera, so the
image border's crop counts as hidden too. To keep it cheap the alone render covers only the
targets' region of interest (bounding boxes projected, clipped to the image) at ≤ 400 px on
the longer side, pixel counts scaled back by the area ratio, and targets whose projected
bounding boxes do not overlap (so cannot occlude each other) share one render: 2-4 renders an
image instead of one per target (each costs ~8 ms of fixed overhead on Mesa's EGL). Targets
with fewer visible pixels than the minimum are dropped without the alone render.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from pipeline import geometry as G
from pipeline.sim.camera import CameraConfig, render
from synth.config import SynthConfig
from synth.scene import PARK, Scene, Target

ROI_MAX_PX = 400


@dataclass
class Annotation:
    name: str
    bbox_xywh: tuple[int, int, int, int]
    visible_px: int
    visible_fraction: float
    T_cam: np.ndarray | None = None  # part pose in the camera frame (OpenCV), metres


def visible_masks(seg: np.ndarray, targets: list[Target]) -> tuple[list[tuple | None], np.ndarray]:
    """Per target the box (u0, v0, u1, v1) exclusive of its visible pixels (None if none) and the counts."""
    uid = seg & ((1 << 24) - 1)
    lut = np.zeros(int(uid.max()) + 2 if uid.size else 2, np.int32)
    for k, t in enumerate(targets):
        for b in t.bodies:
            if b + 1 < lut.size:
                lut[b + 1] = k + 1
    lab = np.where(seg < 0, 0, lut[np.clip(uid + 1, 0, lut.size - 1)])
    counts = np.bincount(lab.ravel(), minlength=len(targets) + 1)[1:]
    boxes: list[tuple | None] = []
    for k in range(len(targets)):
        if counts[k] == 0:
            boxes.append(None)
            continue
        rows = np.flatnonzero((lab == k + 1).any(axis=1))
        cols = np.flatnonzero((lab == k + 1).any(axis=0))
        boxes.append((int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1))
    return boxes, counts


def roi_of(points_world: np.ndarray, cam: CameraConfig, margin_px: int = 2) -> tuple[int, int, int, int] | None:
    """Pixel box (u0, v0, u1, v1), exclusive, of world points, clipped to the image; None if outside."""
    uv = G.project(cam.K, G.transform_points(G.invert(cam.T_world_cam), points_world))
    if np.isnan(uv).any():  # a point behind the camera: take the whole image
        return (0, 0, cam.width, cam.height)
    u0 = max(0, math.floor(uv[:, 0].min() + 0.5) - margin_px)
    v0 = max(0, math.floor(uv[:, 1].min() + 0.5) - margin_px)
    u1 = min(cam.width, math.ceil(uv[:, 0].max() + 0.5) + margin_px)
    v1 = min(cam.height, math.ceil(uv[:, 1].max() + 0.5) + margin_px)
    return (u0, v0, u1, v1) if u1 > u0 and v1 > v0 else None


def _disjoint(a: tuple, b: tuple) -> bool:
    return a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1]


def group_disjoint(rois: list[tuple]) -> list[list[int]]:
    """Indices grouped so that no two ROIs of a group overlap (greedy, largest first): targets whose
    projected bounding boxes do not overlap cannot occlude each other, so a group renders in one go."""
    order = sorted(range(len(rois)), key=lambda k: -(rois[k][2] - rois[k][0]) * (rois[k][3] - rois[k][1]))
    groups: list[list[int]] = []
    for k in order:
        for g in groups:
            if all(_disjoint(rois[k], rois[j]) for j in g):
                g.append(k)
                break
        else:
            groups.append([k])
    return groups


def alone_pixels(client: int, cam: CameraConfig, targets: list[Target], roi: tuple[int, int, int, int]) -> list[float]:
    """Pixels each target would cover in the full image with nothing in front, rendering ``roi``
    (u0, v0, u1, v1) of the image at ≤ ROI_MAX_PX (the caller shows only these targets and the table)."""
    u0, v0, u1, v1 = roi
    w, h = u1 - u0, v1 - v0
    s = min(1.0, ROI_MAX_PX / max(w, h))
    rw, rh = max(1, round(w * s)), max(1, round(h * s))
    sx, sy = rw / w, rh / h
    # The ROI as its own pinhole camera: pixel u of the crop (scaled) ↔ u0 + (u + 0.5) / sx - 0.5 of the image.
    sub = CameraConfig(width=rw, height=rh, fx=cam.fx * sx, fy=cam.fy * sy, cx=(cam.cx - u0 + 0.5) * sx - 0.5,
                       cy=(cam.cy - v0 + 0.5) * sy - 0.5, T_world_cam=cam.T_world_cam, near=cam.near, far=cam.far,
                       depth_noise=False)
    seg = render(client, sub, shadow=False).seg
    return [float(np.isin(seg, t.bodies).sum()) / (sx * sy) for t in targets]


def _park(client: int, body: int) -> None:
    p.resetBasePositionAndOrientation(body, PARK, [0, 0, 0, 1], physicsClientId=client)


def annotate(client: int, scene: Scene, seg: np.ndarray, cfg: SynthConfig) -> tuple[list[Annotation], int]:
    """Annotations of the targets visible enough in ``seg`` (the main render); also the number dropped.

    Changes the scene (occluders removed, targets parked): call it after the main render."""
    cam = scene.camera
    boxes, counts = visible_masks(seg, scene.targets)
    poses = {b: p.getBasePositionAndOrientation(b, physicsClientId=client)
             for t in scene.targets for b in t.bodies}
    for b in scene.others:  # removed, not parked: parked bodies still cost the renderer their triangles
        p.removeBody(b, physicsClientId=client)
    for b in poses:
        _park(client, b)
    candidates = [k for k, n in enumerate(counts) if n >= cfg.min_px]
    dropped = sum(1 for n in counts if 0 < n < cfg.min_px)
    rois = {k: roi_of(scene.targets[k].bound_world, cam) for k in candidates}
    alone = {k: 0.0 for k in candidates}
    valid = [k for k in candidates if rois[k] is not None]
    for group in group_disjoint([rois[k] for k in valid]):
        ks = [valid[j] for j in group]
        for k in ks:
            for b in scene.targets[k].bodies:
                p.resetBasePositionAndOrientation(b, *poses[b], physicsClientId=client)
        union = (min(rois[k][0] for k in ks), min(rois[k][1] for k in ks),
                 max(rois[k][2] for k in ks), max(rois[k][3] for k in ks))
        for k, n_alone in zip(ks, alone_pixels(client, cam, [scene.targets[k] for k in ks], union)):
            alone[k] = n_alone
        for k in ks:
            for b in scene.targets[k].bodies:
                _park(client, b)
    T_cam_world = G.invert(cam.T_world_cam)
    out = []
    for k in candidates:
        t = scene.targets[k]
        frac = float(min(1.0, counts[k] / alone[k])) if alone[k] > 0 else 1.0
        if frac < cfg.min_visible_fraction:
            dropped += 1
            continue
        u0, v0, u1, v1 = boxes[k]
        out.append(Annotation(t.name, (u0, v0, u1 - u0, v1 - v0), int(counts[k]), round(frac, 4),
                              None if t.T_world is None else T_cam_world @ t.T_world))
    return out, dropped
