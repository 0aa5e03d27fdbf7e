"""record → replay → learn → execute, end to end with perception in the loop (one short procedure).

The demonstration is a quick person doing the first procedure of the default order (gear0 onto the
baseplate) at full camera resolution (the committed detector is trained at 640×480); the skill is then
executed on one new layout. Only camera data reaches learn and execute; the success is scored from the
simulator after the fact.
"""

import json

import pytest

from pipeline.imitation.learn import learn
from pipeline.imitation.skill import load_skill
from pipeline.representation.detector import DEFAULT_WEIGHTS
from pipeline.sim.demonstrator import DemonstratorConfig
from pipeline.sim.record import RecordConfig, record

FAST = DemonstratorConfig(reach_s=(0.8, 0.9), descend_s=(0.5, 0.5), lift_s=(0.4, 0.4), transport_s=(1.2, 1.3),
                          align_s=(0.3, 0.3), insert_s=(0.7, 0.7), retreat_s=(0.6, 0.7), pause_s=(0.6, 0.7),
                          lead_in_s=0.5, lead_out_s=0.8)


@pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="detector weights not built yet")
def test_one_procedure_end_to_end(tmp_path):
    from pipeline.representation.replay import replay
    from pipeline.reproduction.batch import run_execute

    demo = tmp_path / "demo"
    summary = record(demo, RecordConfig(seed=7), progress=False, demo_config=FAST, stop_after_procedures=1)
    assert summary["procedures"][0]["target"] == "gear0"
    replay(demo, tmp_path / "repr", progress=False)
    skill = learn(demo, tmp_path / "skill", repr_path=tmp_path / "repr" / "representation.npz", progress=False)
    assert [(p.target, p.reference) for p in skill.procedures] == [("gear0", "baseplate")]
    assert load_skill(tmp_path / "skill").procedures[0].grasp_source in ("hand", "cad")
    report = run_execute(tmp_path / "skill", tmp_path / "exec", cases=1, seed=11, scenario="general",
                         open_loop=False, force=False)
    saved = json.loads((tmp_path / "exec" / "execute.json").read_text())
    procs = saved["cases"][0]["procedures"]
    assert len(procs) == 1 and procs[0]["target"] == "gear0"
    assert procs[0]["success"], f"gear0 not assembled: {procs[0]}"
    assert report.success_rate == 1.0
