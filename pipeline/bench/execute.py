"""Execution benchmark (DESIGN.md ``execute``): closed-loop vs open-loop success over the three scenarios.

    $ python cli.py bench execute --json runs/bench/execute.json
    $ EXEC_BENCH_CASES=2 python cli.py bench execute --json runs/bench/execute_small.json   # fewer cases

Protocol: one default demonstration (seed 501, never used while developing) is recorded, replayed and
learned once (cached under runs/bench_cache/execute/); the skill is then executed with perception in the
loop on ``CASES`` new layouts per scenario (general / clutter / interference, seeds 7000+ never used while
developing), once closed loop (re-observation after grasp, online goal updates) and once open loop (the
paper's ablation), on the same layouts. Success per procedure as in DESIGN.md, scored from the simulator
after the fact.
"""

from __future__ import annotations

import os

from pipeline.product import ROOT

CACHE = ROOT / "runs" / "bench_cache" / "execute"
CASES = {"general": 8, "clutter": 6, "interference": 6}
if os.environ.get("EXEC_BENCH_CASES"):
    CASES = {k: int(os.environ["EXEC_BENCH_CASES"]) for k in CASES}
SEED0 = {"general": 7000, "clutter": 7100, "interference": 7200}


def _skill(seed: int):
    from pipeline.imitation.learn import learn
    from pipeline.representation.replay import replay
    from pipeline.sim.record import RecordConfig, record

    demo, rep, skill = CACHE / "demo", CACHE / "repr", CACHE / "skill"
    if not (demo / "camera.json").is_file():
        record(demo, RecordConfig(seed=501 + seed), force=True, progress=False)
    if not (rep / "representation.npz").is_file():
        replay(demo, rep, force=True, progress=False)
    if not (skill / "skill.json").is_file():
        learn(demo, skill, force=True, repr_path=rep / "representation.npz", progress=False)
    return skill


def run(seed: int = 0) -> dict:
    from pipeline.reproduction.batch import run_execute

    skill = _skill(seed)
    result: dict = {"skill": str(skill), "scenarios": {}, "per_case": []}
    for mode, open_loop in (("closed_loop", False), ("open_loop", True)):
        n_proc = n_ok = n_cases = n_coll = 0
        for scenario, n in CASES.items():
            rep = run_execute(skill, CACHE / f"exec_{mode}_{scenario}", cases=n, seed=SEED0[scenario] + 10 * seed,
                              scenario=scenario, open_loop=open_loop, force=True)
            procs = rep.procedures
            ok = sum(p.success for p in procs)
            coll = sum(p.collision for p in procs)
            result["scenarios"].setdefault(scenario, {})[mode] = {
                "cases": n, "procedures": len(procs), "successes": ok,
                "success_rate": ok / len(procs) if procs else 0.0, "collisions_detected": coll}
            for c in rep.cases:
                result["per_case"].append({"mode": mode, "scenario": scenario, "seed": c.seed,
                                           "success": [p.success for p in c.procedures],
                                           "reasons": [p.reason for p in c.procedures if not p.success]})
            n_proc, n_ok, n_cases, n_coll = n_proc + len(procs), n_ok + ok, n_cases + n, n_coll + coll
        result[mode] = {"cases": n_cases, "procedures": n_proc, "success_rate": n_ok / n_proc if n_proc else 0.0,
                        "collisions_detected": n_coll}
    result["cases"] = result["closed_loop"]["cases"]
    result["procedures"] = result["closed_loop"]["procedures"]
    result["success_rate"] = result["closed_loop"]["success_rate"]
    result["collisions_detected"] = result["closed_loop"]["collisions_detected"]
    return result


def rows(result: dict) -> tuple[list[str], list[list]]:
    out = []
    for scenario, modes in result["scenarios"].items():
        c, o = modes["closed_loop"], modes["open_loop"]
        out.append([scenario, c["cases"], f"{c['successes']}/{c['procedures']}", f"{c['success_rate']:.1%}",
                    f"{o['successes']}/{o['procedures']}", f"{o['success_rate']:.1%}", c["collisions_detected"]])
    c, o = result["closed_loop"], result["open_loop"]
    out.append(["all", c["cases"], "", f"{c['success_rate']:.1%}", "", f"{o['success_rate']:.1%}",
                c["collisions_detected"]])
    return ["scenario", "cases", "closed ok", "closed %", "open ok", "open %", "collisions (closed)"], out
