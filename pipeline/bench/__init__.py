"""Benchmarks (``python cli.py bench NAME --json OUT``): each prints a table and writes JSON.

Every bench module has ``run(seed) -> dict`` (the DESIGN.md fields) and ``rows(result)`` giving
the summary table; ``plot(result, out_dir)`` where a picture helps.
"""

from __future__ import annotations

import datetime
import importlib
import subprocess
import time
from pathlib import Path

from pipeline.bench.options import set_given
from pipeline.errors import NotImplementedYet
from pipeline.io.atomic import atomic_write_json
from pipeline.product import ROOT
from pipeline.report import table

IMPLEMENTED = {"dmp": "pipeline.bench.dmp", "segmentation": "pipeline.bench.segmentation",
               "tracker": "pipeline.bench.tracker", "detector": "pipeline.bench.detector",
               "execute": "pipeline.bench.execute", "pipeline": "pipeline.bench.pipeline",
               "safety": "pipeline.bench.safety", "people": "pipeline.bench.people",
               "speed": "pipeline.bench.speed", "calibrate": "pipeline.bench.calibrate"}
PENDING: dict[str, str] = {}


def provenance() -> dict:
    """The code a result was measured with: the commit (``+dirty`` with uncommitted changes) and the UTC date."""
    def git(*a: str) -> str:
        try:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, timeout=10,
                                  check=True).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    commit = git("rev-parse", "--short=7", "HEAD") or "unknown"
    if commit != "unknown" and git("status", "--porcelain", "--untracked-files=no", "--", "pipeline", "synth",
                                   "assets"):
        commit += "+dirty"
    return {"commit": commit, "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d")}


def run_bench(name: str, json_out: Path, seed: int = 0, options: dict | None = None) -> int:
    """Run bench ``name`` with the given options (pipeline/bench/options.py; None: not given, the environment or
    the default decides) and write its result, with the options in effect and the code's commit, to ``json_out``."""
    if name not in IMPLEMENTED:
        raise NotImplementedYet(f"bench {name} is not implemented yet ({PENDING.get(name, 'no issue')})")
    in_effect = set_given(name, options or {})
    mod = importlib.import_module(IMPLEMENTED[name])
    t0 = time.perf_counter()
    result = mod.run(seed=seed)
    result.setdefault("bench", name)
    result.setdefault("seed", seed)
    result["options"] = in_effect
    result.update(provenance())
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
    if hasattr(mod, "verdicts") and mod.verdicts(result):
        print(table(["target", "wanted", "measured", "met"], mod.verdicts(result)))
    print(f"wrote {json_out}")
    return 0
