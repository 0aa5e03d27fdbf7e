"""The executor's outcomes on fixed cases do not change when its code is reorganised (issue 22, item 2).

    .venv/bin/python tests/reproduction/test_refactor_keeps_outcomes.py --write    # record the fixture again

``refactor_outcomes.json`` beside this file holds, per case and procedure, what ``run_execute`` reported
(success, errors, peak force, duration, insertion status, the trace's length and the planned transport's end)
with the executor as it was before the phases of Algorithm 2 were split out of ``Executor._run`` (commit
4d4a5be). The simulation is deterministic on one machine, so there a pure reorganisation gives the same
numbers to the last digit: with ``REFACTOR_EXACT=1``, run on the machine the fixture was recorded on (its
``_machine`` entry: CPU model, SIMD flags, numpy and pybullet versions), the test allows 1e-6 (mm, °, N, s).
Elsewhere the contact solver rounds differently and the simulation drifts apart: the same fixture
recorded on two machines differed by up to 0.23 mm in position, 0.14° in tilt,
2.7 N in peak force and 1.7 s in duration, with every success, reason, status and reaction the same. So by
default the floats are held to ``ACROSS_MACHINES`` and the strings and booleans stay exact. A change of
behaviour that is meant must record the fixture again and say why in
its commit.

The first case runs in ``make test`` (about 35 s); all of them under ``-m slow`` (3.5 min):

    REFACTOR_EXACT=1 .venv/bin/python -m pytest -m "slow or not slow" tests/reproduction/test_refactor_keeps_outcomes.py
"""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from gt_helpers import GroundTruthObserver, synthetic_skill  # noqa: E402

from pipeline.io.execution_trace import ProcedureTrace, trace_name  # noqa: E402
from pipeline.reproduction.batch import run_execute  # noqa: E402
from pipeline.sim.camera import CameraConfig  # noqa: E402
from pipeline.sim.realism import RealCell  # noqa: E402

FIXTURE = Path(__file__).with_name("refactor_outcomes.json")
# name: (parts in order, seed, scenario, open loop)
CASES = {
    "shaft1_gear1_seed7": (["shaft1", "gear1"], 7, "general", False),
    "three_parts_seed8": (["gear0", "shaft1", "gear1"], 8, "general", False),
    "three_parts_seed9_open_loop": (["gear0", "shaft1", "gear1"], 9, "general", True),
    "three_parts_seed10_clutter": (["gear0", "shaft1", "gear1"], 10, "clutter", False),
}
FLOATS = ("position_error_mm", "tilt_error_deg", "lateral_mm", "height_mm", "peak_force_n", "duration_s",
          "slip_mm", "n_readings", "plan_end_m")
# cross-machine tolerance per float: about twice the drift between two machines (see the module docstring)
ACROSS_MACHINES = {"position_error_mm": 0.5, "tilt_error_deg": 0.3, "lateral_mm": 0.5, "height_mm": 0.1,
                   "peak_force_n": 6.0, "duration_s": 4.0, "slip_mm": 0.2, "n_readings": 500, "plan_end_m": 1e-3}
EXACT = ("target", "reference", "success", "collision", "reason", "insert_status", "reaction", "handled",
         "n_stops")


def run_outcomes(name: str) -> list[dict]:
    """Execute case ``name`` of CASES (tiny camera, ground-truth observer with 0.5 mm / 0.005 rad noise)."""
    parts, seed, scenario, open_loop = CASES[name]
    cam = CameraConfig(width=64, height=48, fx=60, fy=60, renderer="tiny", depth_noise=False)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        synthetic_skill(parts).save(tmp / "skill" / "skill.json")
        rep = run_execute(tmp / "skill", tmp / "exec", cases=1, seed=seed, scenario=scenario, open_loop=open_loop,
                          camera=cam, real=RealCell.ideal(),  # the fixture is the ideal cell's
                          observer_factory=lambda cell: GroundTruthObserver(cell, 0.0005, 0.005, seed=seed))
        rows = []
        for k, p in enumerate(rep.cases[0].procedures):
            path = tmp / "exec" / "traces" / trace_name(seed, k + 1, p.target)
            tr = ProcedureTrace.load(path) if path.exists() else None
            plan_end = None if tr is None or tr.plan_m is None else [float(v) for v in tr.plan_m[-1]]
            rows.append({"target": p.target, "reference": p.reference, "success": bool(p.success),
                         "collision": bool(p.collision), "reason": p.reason, "insert_status": p.insert_status,
                         "reaction": p.reaction, "handled": p.handled, "n_stops": len(p.stops),
                         "position_error_mm": p.position_error_mm, "tilt_error_deg": p.tilt_error_deg,
                         "lateral_mm": p.lateral_mm, "height_mm": p.height_mm, "peak_force_n": p.peak_force_n,
                         "duration_s": p.duration_s, "slip_mm": p.slip_mm,
                         "n_readings": None if tr is None else len(tr.t_s), "plan_end_m": plan_end})
        return rows


def machine() -> dict:
    """What decides floating-point rounding in the simulation: CPU model and SIMD flags, numpy, pybullet."""
    import numpy
    import pybullet

    cpu, flags = platform.processor(), ""
    try:
        info = Path("/proc/cpuinfo").read_text()
        cpu = next(ln.split(":", 1)[1].strip() for ln in info.splitlines() if ln.startswith("model name"))
        have = next(ln.split(":", 1)[1].split() for ln in info.splitlines() if ln.startswith("flags"))
        flags = " ".join(f for f in ("sse4_2", "avx", "avx2", "fma", "avx512f") if f in have)
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "simd": flags, "machine": platform.machine(), "numpy": numpy.__version__,
            "pybullet": getattr(pybullet, "__version__", "") or str(pybullet.getAPIVersion())}


def _assert_same(name: str, got: list[dict], want: list[dict], same_machine: bool = True) -> None:
    assert len(got) == len(want), name
    for g, w in zip(got, want):
        where = f"{name}, {w['target']}"
        for key in EXACT:
            assert g[key] == w[key], f"{where}: {key} {g[key]!r} != {w[key]!r}"
        for key in FLOATS:
            if w[key] is None:
                assert g[key] is None, f"{where}: {key} {g[key]!r}, recorded None"
            else:
                atol = 1e-6 if same_machine else ACROSS_MACHINES[key]
                np.testing.assert_allclose(g[key], w[key], rtol=0, atol=atol, err_msg=f"{where}: {key}")


@pytest.mark.parametrize("name", [pytest.param(n, marks=() if k == 0 else pytest.mark.slow)
                                  for k, n in enumerate(CASES)])
def test_execute_outcomes_match_the_recorded_ones(name):
    fixture = json.loads(FIXTURE.read_text())
    _assert_same(name, run_outcomes(name), fixture[name], same_machine=os.environ.get("REFACTOR_EXACT") == "1")


if __name__ == "__main__":
    if "--write" not in sys.argv:
        sys.exit("usage: test_refactor_keeps_outcomes.py --write   (records refactor_outcomes.json again)")
    FIXTURE.write_text(json.dumps({"_machine": machine(), **{n: run_outcomes(n) for n in CASES}}, indent=1) + "\n")
    print(f"wrote {FIXTURE}")
