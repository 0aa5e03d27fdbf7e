"""Success and error of executed procedures, from simulator ground truth (after the fact only).

    >>> from pipeline.scoring import score_pose, score_procedure
    >>> s = score_procedure(cell, "gear1", "shaft1")   # after release and 1 s of settling
    >>> s.success, s.lateral_mm, s.height_mm, s.tilt_deg

DESIGN.md's criterion: O+ relative to O⊥ within 2 mm laterally, 2 mm in height and 3° of axis tilt
of its mounted pose in assembly.json (lateral and height in O⊥'s frame, along its assembly axis).
Nothing that makes a decision during execution may call this module.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from pipeline import geometry as G
from pipeline.product import load_assembly

LATERAL_TOL_MM = 2.0
HEIGHT_TOL_MM = 2.0
TILT_TOL_DEG = 3.0


@dataclass(frozen=True)
class PoseScore:
    success: bool
    lateral_mm: float
    height_mm: float  # signed: + above the mounted pose
    tilt_deg: float
    position_error_mm: float  # full 3-D distance

    def to_dict(self) -> dict:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in asdict(self).items()}


def score_pose(T_ref_target: np.ndarray, T_ref_mounted: np.ndarray, axis=(0.0, 0.0, 1.0)) -> PoseScore:
    """Compare an achieved pose of O+ in O⊥ (4, 4) with the mounted one (4, 4)."""
    T, M = np.asarray(T_ref_target, float), np.asarray(T_ref_mounted, float)
    if T.shape != (4, 4) or M.shape != (4, 4) or not (np.all(np.isfinite(T)) and np.all(np.isfinite(M))):
        raise ValueError("score_pose needs two finite 4x4 poses")
    n = np.asarray(axis, float) / np.linalg.norm(axis)
    d = T[:3, 3] - M[:3, 3]
    h = float(d @ n)
    lat = float(np.linalg.norm(d - h * n))
    tilt = math.degrees(float(G.axis_tilt(T[:3, :3], M[:3, :3], n)))
    ok = lat * 1e3 <= LATERAL_TOL_MM and abs(h) * 1e3 <= HEIGHT_TOL_MM and tilt <= TILT_TOL_DEG
    return PoseScore(bool(ok), 1e3 * lat, 1e3 * h, tilt, 1e3 * float(np.linalg.norm(d)))


def score_procedure(cell, target: str, reference: str) -> PoseScore:
    """Ground-truth score of ``target`` on ``reference`` in a :class:`~pipeline.sim.cell.Cell` now."""
    spec = load_assembly()
    part = spec.parts[target]
    if reference == part.reference:
        M = part.T_ref_part
    else:  # the skill mounts it on another part of the chain: compare through the baseplate
        M = G.invert(spec.T_base_part_mounted(reference)) @ spec.T_base_part_mounted(target)
    return score_pose(G.invert(cell.T_world(reference)) @ cell.T_world(target), M)
