"""The learned skill: the procedure chain with goal, grasp and DMP per procedure (``skill.json``, DESIGN.md).

    >>> from pipeline.imitation.skill import load_skill
    >>> skill = load_skill("runs/demo/skill")              # a folder holding skill.json, or the file
    >>> p = skill.procedures[0]                            # SkillProcedure
    >>> p.target, p.reference, p.goal_pose, p.grasp_pose   # "gear0", "baseplate", T_ref_target, T_target_tcp
    >>> T, Y = p.dmp.plan(start=pq_now, goal=p.goal_pq)    # DA-DMP in the reference frame, Y (m, 7) pq

Frames: ``goal_pose`` = T_ref_target (O+ in O⊥'s frame at the end of the demonstrated procedure);
``grasp_pose`` = T_target_tcp (the gripper's TCP in O+'s frame: +Z the approach direction, fingers
along ±Y). A parallel gripper is symmetric, so T_target_tcp · R_z(π) is the same grasp. ``demo_Y`` rows
are pq = (x, y, z, qw, qx, qy, qz) of O+ in O⊥'s frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline import geometry as G
from pipeline.errors import UserError
from pipeline.imitation.da_dmp import DADMP
from pipeline.imitation.dmp import CartesianDMP, DMPParams
from pipeline.io.atomic import atomic_write_json
from pipeline.io.jsonfile import read_json
from pipeline.product import PART_NAMES

SKILL_VERSION = 1
GRASP_SOURCES = ("hand", "cad")


@dataclass
class SkillProcedure:
    """One procedure of the chain (O+ = ``target`` onto O⊥ = ``reference``)."""

    target: str
    reference: str
    t_start: float  # s, in the demonstration
    t_end: float
    goal_pose: np.ndarray  # (4, 4) T_ref_target
    grasp_pose: np.ndarray  # (4, 4) T_target_tcp
    grasp_source: str  # "hand" (from the demonstrator's fingertips) or "cad" (fallback)
    demo_T: np.ndarray  # (N,) s, from 0
    demo_Y: np.ndarray  # (N, 7) pq of target in reference
    dmp_params: DMPParams  # the plain Cartesian DMP learned on the demo (reference frame)
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))  # assembly axis in O⊥'s frame
    grasp_detail: dict = field(default_factory=dict)  # where the grasp came from (fingertips in O+'s frame, …)

    def __post_init__(self) -> None:
        for name in ("goal_pose", "grasp_pose"):
            T = np.asarray(getattr(self, name), float)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError(f"{name} must be a finite 4x4 matrix, got shape {T.shape}")
            setattr(self, name, T)
        self.demo_T = np.asarray(self.demo_T, float).reshape(-1)
        self.demo_Y = np.asarray(self.demo_Y, float).reshape(len(self.demo_T), 7)
        self.axis = np.asarray(self.axis, float).reshape(3)
        if self.grasp_source not in GRASP_SOURCES:
            raise ValueError(f"grasp_source must be one of {GRASP_SOURCES}, got {self.grasp_source!r}")
        self._dmp: DADMP | None = None

    @property
    def goal_pq(self) -> np.ndarray:
        """The learned goal as pq (7,)."""
        return G.T_to_pq(self.goal_pose)

    @property
    def dmp(self) -> DADMP:
        """The DA-DMP of this procedure (built lazily from the stored demo and DMP settings)."""
        if self._dmp is None:
            self._dmp = DADMP(**self.dmp_params.settings).fit(self.demo_T, self.demo_Y, axis=self.axis)
        return self._dmp

    def plain_dmp(self) -> CartesianDMP:
        """The plain Cartesian DMP exactly as learned (stored weights)."""
        return CartesianDMP.from_params(self.dmp_params)

    def to_dict(self) -> dict:
        return {
            "target": self.target,
            "reference": self.reference,
            "t_start": float(self.t_start),
            "t_end": float(self.t_end),
            "goal_pose": self.goal_pose.tolist(),
            "grasp_pose": self.grasp_pose.tolist(),
            "grasp_source": self.grasp_source,
            "grasp_detail": self.grasp_detail,
            "axis": self.axis.tolist(),
            "dmp": self.dmp_params.to_dict(),  # holds demo_T / demo_Y (the demo in the reference frame)
        }

    @classmethod
    def from_dict(cls, d: dict) -> SkillProcedure:
        params = DMPParams.from_dict(d["dmp"])
        return cls(target=d["target"], reference=d["reference"], t_start=d["t_start"], t_end=d["t_end"],
                   goal_pose=np.array(d["goal_pose"]), grasp_pose=np.array(d["grasp_pose"]),
                   grasp_source=d["grasp_source"], demo_T=params.demo_T, demo_Y=params.demo_Y,
                   dmp_params=params, axis=np.array(d.get("axis", [0.0, 0.0, 1.0])),
                   grasp_detail=d.get("grasp_detail", {}))


@dataclass
class Skill:
    """The whole learned task: procedures in demonstrated order plus provenance."""

    procedures: list[SkillProcedure]
    fps: float
    source: str = ""  # the demonstration it was learned from
    segmentation: dict = field(default_factory=dict)  # threshold, intervals (for plots and reports)
    version: int = SKILL_VERSION

    @property
    def order(self) -> list[str]:
        return [p.target for p in self.procedures]

    def to_dict(self) -> dict:
        return {"version": self.version, "fps": self.fps, "source": self.source,
                "segmentation": self.segmentation, "procedures": [p.to_dict() for p in self.procedures]}

    def save(self, path: Path) -> None:
        atomic_write_json(Path(path), self.to_dict())


def load_skill(path: str | Path) -> Skill:
    """Read ``skill.json`` (or a folder holding it); UserError with one line on anything wrong."""
    path = Path(path)
    if path.is_dir():
        path = path / "skill.json"
    if not path.is_file():
        raise UserError(f"no skill file at {path} (run `python cli.py learn DEMO_DIR --out DIR` first)")
    d = read_json(path, what="a readable skill file")
    if not isinstance(d, dict) or d.get("version") != SKILL_VERSION:
        got = d.get("version") if isinstance(d, dict) else None
        raise UserError(f"{path}: skill version {got!r}, this code reads version {SKILL_VERSION}")
    try:
        procs = [SkillProcedure.from_dict(p) for p in d["procedures"]]
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"{path}: malformed procedure entry ({type(e).__name__}: {e})") from None
    unknown = sorted({x for p in procs for x in (p.target, p.reference)} - set(PART_NAMES))
    if unknown:
        raise UserError(f"{path}: skill names parts not in this product: {', '.join(unknown)}")
    if not procs:
        raise UserError(f"{path}: the skill has no procedures")
    return Skill(procedures=procs, fps=float(d.get("fps", 30.0)), source=str(d.get("source", "")),
                 segmentation=d.get("segmentation", {}), version=SKILL_VERSION)
