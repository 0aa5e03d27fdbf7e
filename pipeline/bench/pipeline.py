"""Pipeline benchmark (DESIGN.md ``pipeline``): wall time of every stage of the main job on this machine.

    $ python cli.py bench pipeline --json runs/bench/pipeline.json

One default demonstration (seed 401 + seed, never used while developing) is recorded, replayed, learned
and executed on ``--cases`` general layouts, each stage timed. ``learn_s`` is what ``learn`` costs from the
raw video (replay + learn, as ``learn`` runs replay when no representation exists); both parts are also
given alone. ``learn_realtime_factor`` = learn_s / demo_seconds.
"""

from __future__ import annotations

import time

from pipeline.bench.options import value
from pipeline.product import ROOT

OUT = ROOT / "runs" / "bench_cache" / "pipeline"


def run(seed: int = 0) -> dict:
    from pipeline.imitation.learn import learn
    from pipeline.representation.replay import replay
    from pipeline.reproduction.batch import run_execute
    from pipeline.sim.record import RecordConfig, record

    t = time.perf_counter()
    summary = record(OUT / "demo", RecordConfig(seed=401 + seed), force=True, progress=False)
    record_s = time.perf_counter() - t
    t = time.perf_counter()
    rep = replay(OUT / "demo", OUT / "repr", force=True, progress=False)
    replay_s = time.perf_counter() - t
    t = time.perf_counter()
    learn(OUT / "demo", OUT / "skill", force=True, repr_path=OUT / "repr" / "representation.npz", progress=False)
    learn_only_s = time.perf_counter() - t
    t = time.perf_counter()
    n_cases = max(1, value("pipeline", "cases"))
    report = run_execute(OUT / "skill", OUT / "exec", cases=n_cases, seed=5000 + seed, scenario="general",
                         open_loop=False, force=True)
    execute_s = time.perf_counter() - t
    demo_s = float(summary["duration_s"])
    return {
        "demo_seconds": demo_s,
        "frames": summary["frames"],
        "record_s": record_s,
        "record_realtime_factor": record_s / demo_s,
        "replay_s": replay_s,
        "replay_fps": rep["fps"],
        "learn_only_s": learn_only_s,
        "learn_s": replay_s + learn_only_s,
        "learn_realtime_factor": (replay_s + learn_only_s) / demo_s,
        "execute_s_per_case": execute_s / n_cases,
        "cases": n_cases,
        "success_rate": report.success_rate,
    }


def rows(result: dict) -> tuple[list[str], list[list]]:
    r = result
    return ["stage", "seconds", "note"], [
        ["record", f"{r['record_s']:.1f}", f"{r['record_realtime_factor']:.2f}x real time ({r['demo_seconds']:.1f} s)"],
        ["replay", f"{r['replay_s']:.1f}", f"{r['replay_fps']:.1f} frames/s, all parts"],
        ["learn (replay + learn)", f"{r['learn_s']:.1f}", f"{r['learn_realtime_factor']:.2f}x real time"],
        ["execute / case", f"{r['execute_s_per_case']:.1f}", f"success {r['success_rate']:.1%} over {r['cases']}"],
    ]
