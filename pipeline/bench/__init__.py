"""Benchmarks (``python cli.py bench NAME --json OUT``): each prints a table and writes JSON.

Every bench module has ``run(seed) -> dict`` (the DESIGN.md fields) and ``rows(result)`` giving
the summary table; ``plot(result, out_dir)`` where a picture helps.
"""

from __future__ import annotations

import importlib
import time
from pathlib import Path

from pipeline.errors import NotImplementedYet
from pipeline.io.atomic import atomic_write_json
from pipeline.report import table

IMPLEMENTED = {"dmp": "pipeline.bench.dmp", "segmentation": "pipeline.bench.segmentation",
               "tracker": "pipeline.bench.tracker", "detector": "pipeline.bench.detector",
               "execute": "pipeline.bench.execute", "pipeline": "pipeline.bench.pipeline",
               "safety": "pipeline.bench.safety", "people": "pipeline.bench.people"}
PENDING: dict[str, str] = {}


def run_bench(name: str, json_out: Path, seed: int = 0) -> int:
    if name not in IMPLEMENTED:
        raise NotImplementedYet(f"bench {name} is not implemented yet ({PENDING.get(name, 'no issue')})")
    mod = importlib.import_module(IMPLEMENTED[name])
    t0 = time.perf_counter()
    result = mod.run(seed=seed)
    result.setdefault("bench", name)
    result.setdefault("seed", seed)
    result["wall_s"] = round(time.perf_counter() - t0, 3)
    atomic_write_json(Path(json_out), result)
    if hasattr(mod, "plot"):
        plot_dir = Path(json_out).with_suffix("")
        plot_dir = plot_dir.parent / f"{plot_dir.name}_plots"
        plot_dir.mkdir(parents=True, exist_ok=True)
        mod.plot(result, plot_dir)
        print(f"plots: {plot_dir}")
    if hasattr(mod, "rows"):
        headers, rows = mod.rows(result)
        print(table(headers, rows))
    print(f"wrote {json_out}")
    return 0
