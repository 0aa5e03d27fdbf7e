"""The main job (``python cli.py demo`` / ``make demo``): record → learn → execute on defaults.

Runs every stage that exists and says plainly which ones do not exist yet.
"""

from __future__ import annotations

import time
from pathlib import Path

from pipeline.product import load_assembly
from pipeline.report import table


def _product_summary() -> str:
    spec = load_assembly()
    rows = []
    for i, name in enumerate(spec.default_order, 1):
        part = spec.parts[name]
        rows.append([i, name, part.reference, part.teeth or "-", part.meshes_with or "-"])
    return table(["#", "O+ (moved)", "O⊥ (reference)", "teeth", "meshes with"], rows)


def _record(out: Path) -> str:
    from pipeline.sim.record import RecordConfig, print_summary, record

    summary = record(out / "demo", RecordConfig(seed=0), force=True)
    print_summary(summary)
    return f"done: {summary['frames']} frames in {out / 'demo'} (contact_sheet.png shows a few)"


def run_demo(out: Path) -> int:
    t0 = time.perf_counter()
    print("== one-shot assembly demo ==")
    print("product: seven parts from assets/cad (assembly.json); default demonstrated order:")
    print(_product_summary())
    stages = [
        ("record", "simulated human demonstration, default order (issue 3)", _record),
        ("learn", "segmentation + procedure chain + DMP/DA-DMP (issue 6)", None),
        ("execute", "closed-loop UR5 execution, 3 general cases (issue 7)", None),
    ]
    rows = []
    for name, what, fn in stages:
        if fn is None:
            rows.append([name, what, "not implemented yet"])
        else:
            rows.append([name, what, fn(Path(out))])
    print()
    print(table(["stage", "what", "status"], rows))
    print(f"\nfinished in {time.perf_counter() - t0:.1f} s; outputs (when stages exist) go to {out}")
    return 0
