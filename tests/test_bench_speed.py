"""bench speed's profile of a stage and its table (the full bench runs the main job: `bench speed`, not a test)."""

import time

import numpy as np
import pytest

from pipeline.bench.speed import STAGES, _profiled, notes, robot_motion, rows, verdicts
from pipeline.io.execution_trace import ProcedureTrace


def _slow_part():
    time.sleep(0.05)
    return sum(i * i for i in range(20000))


def test_profile_names_the_function_that_took_the_time():
    out, wall, top = _profiled(lambda: [_slow_part() for _ in range(3)], top=10)
    assert len(out) == 3 and wall >= 0.15
    names = [t["function"] for t in top]
    assert any(n.startswith("_slow_part (test_bench_speed.py:") for n in names)
    slow = next(t for t in top if t["function"].startswith("_slow_part"))
    assert slow["calls"] == 3 and slow["cumulative_s"] >= 0.15
    assert [t["cumulative_s"] for t in top] == sorted((t["cumulative_s"] for t in top), reverse=True)


def test_table_gives_each_stage_its_ratio_and_the_heaviest_function_below_it():
    top = [{"function": "run (x.py:1)", "calls": 1, "cumulative_s": 99.0, "own_s": 0.0},
           {"function": "render (camera.py:9)", "calls": 900, "cumulative_s": 60.0, "own_s": 55.0}]
    stages = {s: {"wall_s": 100.0, "content_s": 50.0, "ratio": 2.0, "top": top, "frames": 1500, "fps": 20.0,
                  "cases": 3, "success_rate": 1.0} for s in STAGES}
    headers, table = rows({"stages": stages})
    assert [r[0] for r in table] == list(STAGES) and all(r[3] == "2.00" for r in table)
    assert all(r[-1].startswith("render (camera.py:9) 60 s") for r in table)


def test_the_targets_are_judged_from_the_measured_ratios_and_rate():
    def result(ratio, fps):
        return {"stages": {s: {"wall_s": 100.0 * ratio, "content_s": 100.0, "ratio": ratio, "fps": fps, "cases": 3,
                               "top": []} for s in STAGES}}
    assert [v[3] for v in verdicts(result(1.4, 31.0))] == ["yes", "yes", "yes"]
    assert [v[3] for v in verdicts(result(1.6, 29.0))] == ["no", "no", "no"]
    assert [v[0] for v in verdicts(result(1.0, 30.0))] == ["record", "replay", "execute"]


def test_the_robots_motion_is_its_tcp_path_against_a_ur5_at_tool_speed(tmp_path):
    """A procedure that goes 0.5 m out and back in 10 s, of which 4 s in transport: 1 m of path, 4 s at 0.25 m/s."""
    t = np.linspace(0.0, 10.0, 1001)
    x = np.where(t < 5.0, t / 5.0, 2.0 - t / 5.0) * 0.5
    tcp = np.stack([x, np.zeros_like(x), np.full_like(x, 0.3)], axis=1)
    phase = np.where((t >= 3.0) & (t < 7.0), "transport", "insert")
    ProcedureTrace(t, np.zeros_like(t), phase, 10.0, tcp_t_s=t, tcp_m=tcp).save(tmp_path / "seed1_1_gear0.npz")
    m = robot_motion([tmp_path / "seed1_1_gear0.npz"])
    assert m["path_m"] == pytest.approx(1.0, abs=1e-3) and m["ur5_s"] == pytest.approx(4.0, abs=0.01)
    assert m["sim_s"] == pytest.approx(10.0)
    assert m["phase_s"]["transport"] == pytest.approx(4.0, abs=0.02)
    assert m["phase_s"]["insert"] == pytest.approx(6.0, abs=0.02)
    result = {"stages": {"execute": {"motion": m, "top": [], "wall_s": 20.0}}}
    assert "1.0 m of TCP path" in notes(result)[0] and "in 4 s" in notes(result)[0]
