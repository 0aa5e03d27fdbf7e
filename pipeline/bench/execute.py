"""Execution benchmark (DESIGN.md ``execute``): closed-loop vs open-loop success over the three scenarios.

    $ python cli.py bench execute --json runs/bench/execute.json
    $ python cli.py bench execute --cases 2 --json runs/bench/execute_small.json   # fewer cases
    $ python cli.py bench execute --workers 4 --json …   # cases in parallel (default: 2 processes)
    $ python cli.py bench execute --open-cases 2 --json …   # open loop on the first 2 per scenario

Protocol: one default demonstration (seed 501, never used while developing) is recorded, replayed and
learned once (cached under runs/bench_cache/execute/); the skill is then executed with perception in the
loop on ``--cases`` new layouts per scenario (general / clutter / interference, seeds 7000+ never used while
developing), once closed loop (re-observation after grasp, online goal updates) and once open loop (the
paper's ablation), on the same layouts. Success per procedure as in DESIGN.md, scored from the simulator
after the fact.

The cell is the real one by default (pipeline/sim/realism.py): the demo's and every case's camera.json come from
a calibration with error (each drawn from its seed, up to 5 mm and 1° about the work area) and the wrist F/T
sensor is noisy, drifts and feels the tool's load; ``--ideal-cell`` runs the perfect cell (its own demo cache).
The result holds each case's calibration error (scoring only) and the cell's model.
"""

from __future__ import annotations

import dataclasses

from pipeline.bench.options import value
from pipeline.product import ROOT

CACHE = ROOT / "runs" / "bench_cache" / "execute"
CASES = {"general": 8, "clutter": 6, "interference": 6}  # layouts per scenario unless --cases says otherwise
SEED0 = {"general": 7000, "clutter": 7100, "interference": 7200}


def cases() -> tuple[dict[str, int], dict[str, int]]:
    """Layouts per scenario closed loop, and open loop (the ablation, on the first of the same layouts)."""
    n = value("execute", "cases")
    closed = dict(CASES) if n is None else {k: n for k in CASES}
    m = value("execute", "open_cases")
    return closed, {k: n if m is None else min(n, m) for k, n in closed.items()}


def workers() -> int:
    return max(1, value("execute", "workers"))


def _skill(seed: int, ideal: bool = False):
    from pipeline.bench.versions import imitation_version, perception_version
    from pipeline.imitation.learn import learn
    from pipeline.representation.replay import replay
    from pipeline.sim.record import RecordConfig, record

    # the demo of this bench seed, its camera.json from a calibration with error unless the cell is ideal;
    # representation and skill cached per code version (a tracker or segmentation change relearns them)
    name = f"demo{501 + seed}" + ("_ideal" if ideal else "")
    demo = CACHE / name
    rep = CACHE / f"{name}_repr_{perception_version()}"
    skill = CACHE / f"{name}_skill_{imitation_version()}"
    if not (demo / "camera.json").is_file():
        cfg = RecordConfig(seed=501 + seed)
        record(demo, cfg if not ideal else dataclasses.replace(cfg, calibration=None, image=None), force=True,
               progress=False)
    if not (rep / "representation.npz").is_file():
        replay(demo, rep, force=True, progress=False)
    if not (skill / "skill.json").is_file():
        learn(demo, skill, force=True, repr_path=rep / "representation.npz", progress=False)
    return skill


def _case(job: tuple) -> dict:
    """One (mode, scenario, case seed) in a worker process: its own output folder."""
    from pipeline.reproduction.batch import run_execute
    from pipeline.sim.realism import RealCell

    skill, mode, scenario, case_seed, ideal = job
    cell = "ideal" if ideal else "real"
    rep = run_execute(skill, CACHE / f"exec_{mode}_{scenario}_{cell}" / f"seed{case_seed}", cases=1, seed=case_seed,
                      scenario=scenario, open_loop=(mode == "open_loop"), force=True,
                      real=RealCell.ideal() if ideal else RealCell())
    (c,) = rep.cases
    return {"mode": mode, "scenario": scenario, "seed": c.seed, "wall_s": round(c.wall_s, 1),
            "success": [p.success for p in c.procedures], "collision": [p.collision for p in c.procedures],
            "reasons": [f"{p.target}: {p.reason}" for p in c.procedures if not p.success],
            # the force watch (safety): unwatched time and force (must be 0), the peak of procedures without a stop
            # (must stay under the 15 N hard limit), every stop with its latency, parts seated but reported failed
            "unwatched_s": sum(p.unwatched_s for p in c.procedures),
            "unwatched_peak_n": max((p.unwatched_peak_n for p in c.procedures), default=0.0),
            "peak_without_stop_n": max((p.peak_force_n for p in c.procedures if not p.stops), default=0.0),
            "stops": [{"target": p.target, **st} for p in c.procedures for st in p.stops],
            "seated_reported_failed": sum(p.within_tolerance and not p.success for p in c.procedures),
            "calibration_error": c.calibration_error}


def run(seed: int = 0) -> dict:
    from pipeline.jobs import Engine

    ideal = bool(value("execute", "ideal_cell"))
    skill = _skill(seed, ideal)
    closed, open_ = cases()
    jobs = [(skill, mode, scenario, SEED0[scenario] + 10 * seed + k, ideal)
            for mode, per in (("closed_loop", closed), ("open_loop", open_))
            for scenario, n in per.items() for k in range(n)]
    # Cases are independent (a fresh seeded cell each); --workers processes (or Ray workers, --ray) run them side by
    # side, one core each
    engine = Engine(workers(), value("execute", "ray"))
    per_case = list(engine.map(_case, jobs, desc="execute cases", unit="case", torch_threads=1))
    from pipeline.sim.realism import RealCell

    cell = (RealCell.ideal() if ideal else RealCell()).to_json()
    result: dict = {"skill": str(skill), "workers": workers(), "cell": cell, "scenarios": {}, "per_case": per_case}
    for mode in ("closed_loop", "open_loop"):
        tot = {"cases": 0, "procedures": 0, "successes": 0, "collisions_detected": 0}
        for scenario in CASES:
            cs = [c for c in per_case if c["mode"] == mode and c["scenario"] == scenario]
            r = {"cases": len(cs), "procedures": sum(len(c["success"]) for c in cs),
                 "successes": sum(sum(c["success"]) for c in cs),
                 "collisions_detected": sum(sum(c["collision"]) for c in cs)}
            r["success_rate"] = r["successes"] / r["procedures"] if r["procedures"] else 0.0
            result["scenarios"].setdefault(scenario, {})[mode] = r
            tot = {k: tot[k] + r[k] for k in tot}
        result[mode] = {**tot, "success_rate": tot["successes"] / tot["procedures"] if tot["procedures"] else 0.0}
    for k in ("cases", "procedures", "success_rate", "collisions_detected"):
        result[k] = result["closed_loop"][k]
    result["safety"] = safety_summary(per_case)
    return result


def safety_summary(per_case: list[dict]) -> dict:
    """The force watch over all cases: unwatched time and force (must be 0), the largest |Δf| of a procedure
    without a stop (must be under 15 N), every stop's latency, and parts seated but reported failed (must be 0)."""
    stops = [st for c in per_case for st in c.get("stops", [])]
    return {"unwatched_s": sum(c.get("unwatched_s", 0.0) for c in per_case),
            "unwatched_peak_n": max((c.get("unwatched_peak_n", 0.0) for c in per_case), default=0.0),
            "peak_without_stop_n": max((c.get("peak_without_stop_n", 0.0) for c in per_case), default=0.0),
            "stops": len(stops), "stop_latency_max_s": max((st["latency_s"] for st in stops), default=None),
            "stop_latencies_s": [st["latency_s"] for st in stops],
            "seated_reported_failed": sum(c.get("seated_reported_failed", 0) for c in per_case)}


def rows(result: dict) -> tuple[list[str], list[list]]:
    rate = lambda m: f"{m['success_rate']:.1%}" if m["procedures"] else "-"  # noqa: E731  (no cases run: no rate)
    out = []
    for scenario, modes in result["scenarios"].items():
        c, o = modes["closed_loop"], modes["open_loop"]
        out.append([scenario, c["cases"], f"{c['successes']}/{c['procedures']}", rate(c),
                    f"{o['successes']}/{o['procedures']}", rate(o), c["collisions_detected"]])
    c, o = result["closed_loop"], result["open_loop"]
    out.append(["all", c["cases"], f"{c['successes']}/{c['procedures']}", rate(c),
                f"{o['successes']}/{o['procedures']}", rate(o), c["collisions_detected"]])
    return ["scenario", "cases", "closed ok", "closed %", "open ok", "open %", "collisions (closed)"], out
