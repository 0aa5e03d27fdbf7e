"""execute.json (DESIGN.md schema) and summary.md for a batch of executed cases.

    >>> rep = ExecutionReport(skill_dir="runs/d/skill", closed_loop=True, scenario="general")
    >>> rep.add_case(CaseResult(...)); rep.write(out_dir)     # atomic, always a complete valid file
    >>> print(rep.table())                                    # per procedure × case, like Table 3

``execute.json`` = ``{"cases": [{"seed", "scenario", "procedures": [{"target", "reference", "success",
"position_error_mm", "tilt_error_deg", "collision", "reaction", "duration_s", …}]}], "success_rate"}``;
extra fields (reason, lateral/height error, insertion status, peak force, force plot, the force watch's
stops with their latency, what a stop led to, retries, and the time and largest force the watch did not
see) follow the required ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from pipeline.io.atomic import atomic_write_json, atomic_write_text
from pipeline.report import table


@dataclass
class ProcedureRecord:
    target: str
    reference: str
    success: bool
    position_error_mm: float | None
    tilt_error_deg: float | None
    collision: bool
    reaction: str
    duration_s: float
    reason: str = ""
    lateral_mm: float | None = None
    height_mm: float | None = None
    insert_status: str = ""
    peak_force_n: float = 0.0
    slip_mm: float | None = None
    force_plot: str | None = None
    stops: list = field(default_factory=list)  # every stop of the force watch: phase, latency, trigger, peak, reaction
    handled: str = ""  # how a stop was resolved ("seated; contact during release, handled")
    retried: list = field(default_factory=list)  # why the procedure was started again
    unwatched_s: float = 0.0  # time the force watch did not see (0 by construction; the log proves it)
    unwatched_peak_n: float = 0.0
    within_tolerance: bool = False  # the part ended within the success tolerance (scoring), whatever was reported

    def to_json(self) -> dict:
        r = lambda v, n=3: None if v is None else round(float(v), n)  # noqa: E731
        return {"target": self.target, "reference": self.reference, "success": bool(self.success),
                "position_error_mm": r(self.position_error_mm), "tilt_error_deg": r(self.tilt_error_deg),
                "collision": bool(self.collision), "reaction": self.reaction, "duration_s": r(self.duration_s, 2),
                "reason": self.reason, "lateral_mm": r(self.lateral_mm), "height_mm": r(self.height_mm),
                "insert_status": self.insert_status, "peak_force_n": r(self.peak_force_n, 2),
                "in_hand_shift_mm": r(self.slip_mm, 2), "force_plot": self.force_plot,
                "stops": list(self.stops), "handled": self.handled, "retried": list(self.retried),
                "unwatched_s": r(self.unwatched_s, 4), "unwatched_peak_n": r(self.unwatched_peak_n, 2),
                "within_tolerance": bool(self.within_tolerance)}


@dataclass
class CaseResult:
    seed: int
    scenario: str
    procedures: list[ProcedureRecord] = field(default_factory=list)
    wall_s: float = 0.0
    interference: dict | None = None
    # how wrong this cell's camera.json was (scoring only; realism.calibration_error_size), None: a perfect one
    calibration_error: dict | None = None
    levelling: dict | None = None  # the camera's table levelling of its calibration (CameraObserver.correction)

    def to_json(self) -> dict:
        d = {"seed": int(self.seed), "scenario": self.scenario, "procedures": [p.to_json() for p in self.procedures],
             "success_rate": round(sum(p.success for p in self.procedures) / max(1, len(self.procedures)), 4),
             "wall_s": round(self.wall_s, 1)}
        if self.interference is not None:
            d["interference"] = self.interference
        if self.calibration_error is not None:
            d["calibration_error"] = self.calibration_error
        if self.levelling is not None:
            d["levelling"] = self.levelling
        return d


@dataclass
class ExecutionReport:
    skill_dir: str
    closed_loop: bool
    scenario: str
    config: dict = field(default_factory=dict)
    cases: list[CaseResult] = field(default_factory=list)
    cell: dict = field(default_factory=dict)  # the simulated cell's imperfections (RealCell.to_json())

    def add_case(self, case: CaseResult) -> None:
        self.cases.append(case)

    @property
    def procedures(self) -> list[ProcedureRecord]:
        return [p for c in self.cases for p in c.procedures]

    @property
    def success_rate(self) -> float:
        procs = self.procedures
        return sum(p.success for p in procs) / len(procs) if procs else 0.0

    def to_json(self) -> dict:
        procs = self.procedures
        return {"cases": [c.to_json() for c in self.cases], "success_rate": round(self.success_rate, 4),
                "procedures": len(procs), "successes": int(sum(p.success for p in procs)),
                "collisions_detected": int(sum(p.collision for p in procs)), "closed_loop": self.closed_loop,
                "scenario": self.scenario, "skill": self.skill_dir, "config": self.config, "cell": self.cell}

    def write(self, out: Path) -> None:
        out = Path(out)
        atomic_write_json(out / "execute.json", self.to_json())
        atomic_write_text(out / "summary.md", self.markdown())

    # ------------------------------------------------------------------ tables
    def table(self, markdown: bool = False) -> str:
        """Procedures (rows, in skill order) × cases (columns), ✓/✗ as the paper's Table 3."""
        if not self.cases:
            return "(no cases)"
        names = [p.target for p in self.cases[0].procedures]
        headers = ["Procedure", *[f"Case {i + 1}" for i in range(len(self.cases))]]
        rows = []
        for k, name in enumerate(names):
            row = [name]
            for c in self.cases:
                p = c.procedures[k] if k < len(c.procedures) else None
                row.append("-" if p is None else ("✓" if p.success else ("✗ collision" if p.collision else "✗")))
            rows.append(row)
        rows.append(["success", *[f"{sum(p.success for p in c.procedures)}/{len(c.procedures)}" for c in self.cases]])
        return table(headers, rows, markdown=markdown)

    def detail_table(self, markdown: bool = False) -> str:
        rows = []
        for i, c in enumerate(self.cases):
            for p in c.procedures:
                rows.append([i + 1, c.seed, p.target, p.reference, p.success,
                             "-" if p.position_error_mm is None else f"{p.position_error_mm:.2f}",
                             "-" if p.tilt_error_deg is None else f"{p.tilt_error_deg:.2f}",
                             f"{p.peak_force_n:.1f}", p.collision, f"{p.duration_s:.1f}", p.insert_status or "-",
                             p.reason or "-"])
        return table(["case", "seed", "O+", "O⊥", "success", "pos err mm", "tilt °", "peak |Δf| N", "collision",
                      "time s", "insertion", "reason"], rows, markdown=markdown)

    def markdown(self) -> str:
        mode = "closed loop (visual feedback after grasp)" if self.closed_loop else "open loop (paper's ablation)"
        return "\n".join([
            "# Execution summary", "",
            f"Skill: `{self.skill_dir}` · scenario: {self.scenario} · {mode} · "
            f"{len(self.cases)} cases, {len(self.procedures)} procedures, success rate "
            f"{100 * self.success_rate:.1f} %", "",
            "Success (DESIGN.md): after release and 1 s of settling, O+ relative to O⊥ within 2 mm "
            "laterally, 2 mm in height and 3° of axis tilt of its mounted pose.", "",
            self.cell_line(), "",
            self.table(markdown=True), "", "## Per procedure", "", self.detail_table(markdown=True), ""])

    def cell_line(self) -> str:
        """What the simulated cell got wrong on purpose (pipeline/sim/realism.py), and by how much per case."""
        if not self.cell or self.cell.get("ideal", True):
            return "Cell: ideal (the true camera pose in camera.json, the exact wrist force)."
        parts = []
        if self.cell.get("calibration"):
            errs = [c.calibration_error for c in self.cases if c.calibration_error]
            seen = ", ".join(f"{e['work_area_mm']:.1f} mm / {e['rotation_deg']:.2f}°" for e in errs)
            parts.append(f"camera.json off by a calibration error (at the work area's centre, per case: {seen})")
        if self.cell.get("ft"):
            parts.append("a real wrist F/T sensor (noise, drifting zero, tool weight and inertia)")
        return "Cell: " + "; ".join(parts) + "."
