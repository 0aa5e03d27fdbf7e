"""The main job (``python cli.py demo`` / ``make demo``): record → learn → execute on built-in defaults.

    python cli.py demo --out runs/demo

    runs/demo/demo/    the recorded human demonstration (record, seed 0, default order)
    runs/demo/repr/    its object-centric representation (replay: detector + CAD tracker)
    runs/demo/skill/   the learned skill (learn: segmentation, chain, grasps, DMPs) + plots/
    runs/demo/exec/    three closed-loop executions on new general layouts (execute) + summary.md

Every stage reads only what the previous one wrote; ground truth is used by the scoring alone.
"""

from __future__ import annotations

import time
from pathlib import Path

from pipeline.product import load_assembly
from pipeline.report import table

DEMO_SEED = 0
CASES = 3
EXEC_SEED = 1000  # layouts never used while developing


def _product_summary() -> str:
    spec = load_assembly()
    rows = []
    for i, name in enumerate(spec.default_order, 1):
        part = spec.parts[name]
        rows.append([i, name, part.reference, part.teeth or "-", part.meshes_with or "-"])
    return table(["#", "O+ (moved)", "O⊥ (reference)", "teeth", "meshes with"], rows)


def run_demo(out: Path, cases: int = CASES) -> int:
    from pipeline.imitation.learn import learn
    from pipeline.representation.replay import print_summary as print_replay_summary
    from pipeline.representation.replay import replay
    from pipeline.reproduction.batch import print_summary as print_exec_summary
    from pipeline.reproduction.batch import run_execute
    from pipeline.sim.record import RecordConfig, print_summary, record

    out = Path(out)
    t0 = time.perf_counter()
    print("== one-shot assembly demo ==")
    print("product: seven parts from assets/cad (assembly.json); default demonstrated order:")
    print(_product_summary())
    times = {}

    print("\n== 1/4 record: a person assembles the product once in front of the camera ==")
    t = time.perf_counter()
    print_summary(record(out / "demo", RecordConfig(seed=DEMO_SEED), force=True))
    times["record"] = time.perf_counter() - t

    print("\n== 2/4 replay: detector + 6-DoF tracker over the video ==")
    t = time.perf_counter()
    print_replay_summary(replay(out / "demo", out / "repr", force=True))
    times["replay"] = time.perf_counter() - t

    print("\n== 3/4 learn: procedures, chain, grasps, DMPs ==")
    t = time.perf_counter()
    skill = learn(out / "demo", out / "skill", force=True, repr_path=out / "repr" / "representation.npz")
    times["learn"] = time.perf_counter() - t

    print(f"\n== 4/4 execute: {cases} new general layouts, closed loop ==")
    t = time.perf_counter()
    report = run_execute(out / "skill", out / "exec", cases=cases, seed=EXEC_SEED, scenario="general",
                         open_loop=False, force=True)
    print_exec_summary(report, out / "exec")
    times["execute"] = time.perf_counter() - t

    print()
    rows = [["record", f"{times['record']:.0f}", str(out / "demo" / "contact_sheet.png")],
            ["replay", f"{times['replay']:.0f}", str(out / "repr")],
            ["learn", f"{times['learn']:.0f}", str(out / "skill" / "plots")],
            ["execute", f"{times['execute']:.0f}", str(out / "exec" / "summary.md")]]
    print(table(["stage", "seconds", "look at"], rows))
    print(f"chain learned: {' → '.join(f'{p.target}@{p.reference}' for p in skill.procedures)}")
    print(f"procedure success: {report.success_rate:.1%} over {cases} cases; "
          f"finished in {time.perf_counter() - t0:.0f} s → {out}")
    return 0
