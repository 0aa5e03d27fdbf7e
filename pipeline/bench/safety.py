"""Safety benchmark: an obstacle in each phase of a procedure, stopped by the force watch, and the run goes on.

    $ python cli.py bench safety --json runs/bench/safety.json            # 13 phases x 8 seeds
    $ python cli.py bench safety --seeds 3 --json runs/bench/safety_3.json   # 3 seeds per phase

Protocol: the default demonstration's learned skill (the execute bench's, cached), on general layouts of seeds
8000 + 10·phase + k (never used while developing); in its first procedure an obstacle appears in one phase
(``scenarios.ObstacleAt``: a fixed box ahead of the moving gripper, a person's fingertip pushing a finger
while the arm stands still or creeps, or a box ahead of the forearm in the transport, which only the arm's own
protective stop can stop). The camera observer makes every decision. Per case it records the stop
(phase, the reading that stopped the arm, latency, peak |Δf|), whether the gripper was opened where it held a
part, how far the arm backed off, whether the next procedure ran, the unwatched time and force (must be 0), and
whether a part that ended within the success tolerance was reported failed (must never be).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pipeline.reproduction.scenarios import SAFETY_PHASES

SEED0 = 8000
HARD_LIMIT_N = 15.0


def run_phase_case(skill, phase: str, seed: int, observer_factory: Callable | None = None,
                   procedures: int = 2, real=None) -> dict:
    """One case: ``skill``'s first ``procedures`` procedures on the general layout ``seed``, an obstacle in
    ``phase`` of the first one. Returns the case's record (see the module).

    ``real`` (pipeline/sim/realism.py): by default the real wrist sensor (noise, drift, the gripper's inertia) with
    a perfect calibration: this bench measures the watch, and a calibration's error changes which phases a case
    reaches at all (the obstacle of the release is never placed where the insertion before it fails)."""
    from pipeline.reproduction.batch import camera_observer_factory
    from pipeline.reproduction.executor import ExecConfig, Executor
    from pipeline.reproduction.grasp import part_shape
    from pipeline.reproduction.hardware import ProtectiveStop
    from pipeline.reproduction.scenarios import ObstacleAt, build_case
    from pipeline.scoring import score_procedure
    from pipeline.sim.realism import RealCell

    case = build_case(seed, "general", real=RealCell(calibration=None, image=None) if real is None else real)
    cell = case.cell
    try:
        obst = ObstacleAt(cell, phase, procedure=0, rng=np.random.default_rng(seed))
        ex = Executor(cell, (observer_factory or camera_observer_factory)(cell), skill, ExecConfig(), events=obst)
        procs = []
        for i in range(min(procedures, len(skill.procedures))):
            proc = skill.procedures[i]
            try:
                out = ex.run_procedure(i)
            except ProtectiveStop as e:  # stopped again in the reaction to the arm's own stop: it stays stopped
                stops = [st.to_json() for st in ex.monitor.stops]
                procs.append({"target": proc.target, "status": "failed", "success": False, "within_tolerance": False,
                              "reason": str(e), "handled": "", "retried": [], "reaction": "the arm stays stopped",
                              "reached_grasp": True, "peak_n": 0.0, "unwatched_s": 0.0, "unwatched_peak_n": 0.0,
                              "stops": stops, "protective_stop_unrecovered": True})
                break
            ex.settle(1.0, out)
            score = score_procedure(cell, proc.target, proc.reference)
            procs.append({"target": proc.target, "status": out.status, "success": bool(score.success and
                                                                                        out.status == "released"),
                          "within_tolerance": bool(score.success), "reason": out.reason, "handled": out.handled,
                          "retried": out.retried, "reaction": out.reaction, "reached_grasp": "grasp" in out.phases_s,
                          "peak_n": round(out.peak_force_n, 2), "unwatched_s": out.unwatched_s,
                          "unwatched_peak_n": out.unwatched_peak_n, "stops": [s.to_json() for s in out.stops]})
        first = procs[0]
        # an opening finger's contact can cross the threshold just as the retreat starts (the force-limited fingers
        # push on while the arm starts up): a stop there is the release's
        phases = (obst.watch_phase, "retreat") if obst.watch_phase == "release" else (obst.watch_phase,)
        stops = [s for s in first["stops"] if s["phase"] in phases]
        stop = stops[0] if stops else None
        # where it held a part (closing on it, or after the grasp until the release), the pads must let it go: a gap
        # 0.5 mm wider than the part each side
        holding = obst.watch_phase in ("close", "lift", "transport", "align", "insert")
        width_mm = 2e3 * part_shape(skill.procedures[0].target).radius_m
        opened = stop is not None and (not holding or (stop["gap_after_mm"] or 0.0) >= width_mm + 1.0)
        return {"phase": phase, "seed": seed, "obstacle": obst.placed, "stopped": stop is not None, "stop": stop,
                "opened": bool(opened),
                "backed_off": bool(stop is not None and (stop["backed_off_mm"] or 0.0) >= 5.0),
                "continued": bool(len(procs) < 2 or procs[1]["reached_grasp"]) and not ex.monitor.hit
                and not procs[-1].get("protective_stop_unrecovered", False),
                "seated_reported_failed": sum(p["within_tolerance"] and p["status"] != "released" for p in procs),
                "unwatched_s": sum(p["unwatched_s"] for p in procs),
                "unwatched_peak_n": max(p["unwatched_peak_n"] for p in procs), "procedures": procs}
    finally:
        cell.close()


def _job(job: tuple) -> dict:
    skill_dir, phase, seed = job
    from pipeline.imitation.skill import load_skill

    return run_phase_case(load_skill(skill_dir), phase, seed)


def run(seed: int = 0) -> dict:
    from pipeline.bench.execute import _skill, workers
    from pipeline.bench.options import value
    from pipeline.jobs import Engine

    skill_dir = _skill(seed)
    jobs = [(skill_dir, ph, SEED0 + 100 * seed + 10 * k + j) for k, ph in enumerate(SAFETY_PHASES)
            for j in range(value("safety", "seeds"))]
    cases = list(Engine(workers(), value("execute", "ray")).map(_job, jobs, desc="safety cases", unit="case",
                                                                  torch_threads=1))
    return summarise(cases, str(skill_dir))


def summarise(cases: list[dict], skill: str = "") -> dict:
    per_phase = {}
    for ph in dict.fromkeys(c["phase"] for c in cases):
        cs = [c for c in cases if c["phase"] == ph]
        st = [c["stop"] for c in cs if c["stop"]]
        per_phase[ph] = {
            "cases": len(cs), "placed": sum(c["obstacle"] is not None for c in cs),
            "stopped": sum(c["stopped"] for c in cs), "opened": sum(c["opened"] for c in cs),
            "backed_off": sum(c["backed_off"] for c in cs), "continued": sum(c["continued"] for c in cs),
            "trigger_max_n": max((s["trigger_n"] for s in st), default=None),
            "peak_median_n": float(np.median([s["peak_n"] for s in st])) if st else None,
            "peak_max_n": max((s["peak_n"] for s in st), default=None),
            "peak_le_15n": sum(s["peak_n"] <= HARD_LIMIT_N for s in st),
            "latency_max_s": max((s["latency_s"] for s in st), default=None),
            "seated_reported_failed": sum(c["seated_reported_failed"] for c in cs)}
    return {"skill": skill, "phases": per_phase, "cases": cases,
            "unwatched_s": sum(c["unwatched_s"] for c in cases),
            "unwatched_peak_n": max((c["unwatched_peak_n"] for c in cases), default=0.0),
            "seated_reported_failed": sum(c["seated_reported_failed"] for c in cases),
            "all_stopped_opened_backed_off_continued": all(c["stopped"] and c["opened"] and c["backed_off"]
                                                           and c["continued"] for c in cases)}


def rows(result: dict) -> tuple[list[str], list[list]]:
    f = lambda v, n=1: "-" if v is None else f"{v:.{n}f}"  # noqa: E731
    out = [[ph, r["cases"], r["stopped"], r["opened"], r["backed_off"], r["continued"], f(r["trigger_max_n"]),
            f(r["peak_median_n"]), f(r["peak_max_n"]), f"{r['peak_le_15n']}/{r['stopped']}",
            f(r["latency_max_s"], 3), r["seated_reported_failed"]] for ph, r in result["phases"].items()]
    return ["phase", "cases", "stopped", "opened", "backed off", "continued", "trigger max N", "peak med N",
            "peak max N", "peak ≤ 15 N", "latency max s", "seated but failed"], out
