"""execute.json / summary.md from run_execute (one short case with a test-only observer), the camera
observer's frame conversion, and the report's table."""

import json
from types import SimpleNamespace

import numpy as np
import pytest
from gt_helpers import GroundTruthObserver, synthetic_skill

from pipeline import geometry as G
from pipeline.io.execution_trace import ProcedureTrace, trace_name
from pipeline.io.recording import CameraInfo
from pipeline.reproduction.batch import run_execute
from pipeline.reproduction.observer import CameraObserver, mean_pose, snap_upright
from pipeline.reproduction.report import CaseResult, ExecutionReport, ProcedureRecord
from pipeline.sim.camera import CameraConfig
from pipeline.sim.cell import Cell, CellConfig

FIELDS = {"target", "reference", "success", "position_error_mm", "tilt_error_deg", "collision", "reaction",
          "duration_s"}


def test_run_execute_writes_a_complete_execute_json(tmp_path):
    skill = synthetic_skill(["shaft1"])
    skill.save(tmp_path / "skill" / "skill.json")
    cam = CameraConfig(width=64, height=48, fx=60, fy=60, renderer="tiny", depth_noise=False)
    rep = run_execute(tmp_path / "skill", tmp_path / "exec", cases=1, seed=7, camera=cam,
                      observer_factory=lambda cell: GroundTruthObserver(cell, 0.0005, 0.005, seed=7))
    js = json.loads((tmp_path / "exec" / "execute.json").read_text())
    assert set(js) >= {"cases", "success_rate"} and len(js["cases"]) == 1
    case = js["cases"][0]
    assert case["seed"] == 7 and case["scenario"] == "general"
    # the real cell by default: what it got wrong on purpose, and by how much (scoring only)
    assert js["cell"]["ideal"] is False and js["cell"]["calibration"]["max_shift_mm"] == 5.0
    assert 0 < case["calibration_error"]["work_area_mm"] <= 5.0
    assert "calibration error" in (tmp_path / "exec" / "summary.md").read_text()
    (proc,) = case["procedures"]
    assert FIELDS <= set(proc) and proc["target"] == "shaft1" and proc["reference"] == "baseplate"
    assert proc["success"] is True and js["success_rate"] == 1.0, proc
    assert "| shaft1" in (tmp_path / "exec" / "summary.md").read_text()
    assert rep.success_rate == 1.0
    # every procedure leaves its trace: F/T readings with the TCP at each, and the planned transport
    tr = ProcedureTrace.load(tmp_path / "exec" / "traces" / trace_name(7, 1, "shaft1"))
    assert len(tr.t_s) > 100 and np.all(np.diff(tr.t_s) > 0) and tr.threshold_n == 10.0
    assert {"transport", "insert"} <= set(tr.phase) and tr.tcp_m.shape == (len(tr.t_s), 3)
    assert tr.plan_m is not None and len(tr.plan_m) > 10
    # the TCP followed the plan: at the end of the planned transport it is within 2 cm of the plan's end
    k = np.searchsorted(tr.tcp_t_s, tr.plan_t_s[-1])
    assert np.linalg.norm(tr.tcp_m[min(k, len(tr.tcp_m) - 1)] - tr.plan_m[-1]) < 0.02


def test_report_table_marks_failures_and_collisions():
    rec = lambda ok, col=False: ProcedureRecord("gear1", "shaft1", ok, 0.3, 0.1, col, "", 12.0)  # noqa: E731
    rep = ExecutionReport("s", True, "general", cases=[CaseResult(0, "general", [rec(True)]),
                                                        CaseResult(1, "general", [rec(False, True)])])
    t = rep.table()
    assert "✓" in t and "✗ collision" in t and "1/1" in t and "0/1" in t
    assert rep.to_json()["success_rate"] == 0.5 and rep.to_json()["collisions_detected"] == 1


def test_camera_observer_maps_camera_poses_to_the_base_frame():
    with Cell(CellConfig(camera=CameraConfig(width=32, height=24, fx=30, fy=30, renderer="tiny",
                                             depth_noise=False))) as cell:
        T_world_gear = G.make_T(G.rot_z(0.4), [0.5, 0.1, 0.0])
        cell.add_part("gear0", T_world_gear)
        info = CameraInfo.from_json(cell.camera_json())
        T_cam_gear = G.invert(info.T_base_cam) @ T_world_gear  # what a perfect tracker would return

        class FakePerception:
            def observe(self, rgb, depth_m, labels, hints=None):
                self.hints = hints
                return {"gear0": SimpleNamespace(T_cam_part=T_cam_gear, quality=0.9, pixel_uv=np.zeros(2))}

        per = FakePerception()
        obs = CameraObserver(cell, info, per).observe(["gear0", "gear1"], hints={"gear0": T_world_gear})
        assert set(obs) == {"gear0"}
        np.testing.assert_allclose(obs["gear0"].T_base_part, T_world_gear, atol=1e-9)
        np.testing.assert_allclose(per.hints["gear0"], T_cam_gear, atol=1e-9)  # hints go to the camera frame


def test_upright_prior_and_pose_mean():
    T = G.make_T(G.axis_angle_to_R([1, 0, 0], np.radians(2.0)) @ G.rot_z(0.3), [0.1, 0.2, 0.3])
    S = snap_upright(T, np.array([0, 0, 1.0]))
    assert G.axis_tilt(S[:3, :3], np.eye(3)) < 1e-9 and np.allclose(S[:3, 3], T[:3, 3])
    assert np.allclose(snap_upright(G.make_T(G.axis_angle_to_R([1, 0, 0], 0.2), [0, 0, 0]), [0, 0, 1.0])[:3, :3],
                       G.axis_angle_to_R([1, 0, 0], 0.2))  # a real tilt (11°) is kept
    M = mean_pose([G.make_T(G.rot_z(0.1), [0, 0, 0]), G.make_T(G.rot_z(-0.1), [0.002, 0, 0])])
    assert np.allclose(M[:3, :3], np.eye(3), atol=1e-9) and M[0, 3] == pytest.approx(0.001)
