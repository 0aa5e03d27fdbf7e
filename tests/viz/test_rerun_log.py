"""The rerun viewer's recordings: a tiny demo, representation, skill and execution written to .rrd and read back."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import rerun as rr

import cli
from pipeline import geometry as G
from pipeline.errors import UserError
from pipeline.imitation.dmp import CartesianDMP
from pipeline.imitation.skill import Skill, SkillProcedure
from pipeline.io.execution_trace import ProcedureTrace, trace_name
from pipeline.io.recording import CameraInfo, write_frame, write_index
from pipeline.io.representation import Representation
from pipeline.reproduction.report import CaseResult, ExecutionReport, ProcedureRecord
from pipeline.viz.rerun_log import _rrd_writer, check_rrd_path, log_execution, log_replay

W, H, FPS, N = 64, 48, 30.0, 6
CAM = CameraInfo(fx=60.0, fy=60.0, cx=32.0, cy=24.0, width=W, height=H, depth_scale=1e-4,
                 T_base_cam=G.make_T(G.rot_z(0.3), [0.4, 0.0, 0.6]), fps=FPS)
THUMB_RGB, INDEX_RGB = (255, 0, 255), (0, 255, 255)  # the fingertip marks' colours (pipeline/representation/hand.py)


def _summary(path) -> dict[str, str]:
    """Entity path → its chunk summary lines (rerun's own reader of the .rrd file)."""
    lines: dict[str, str] = {}
    for line in rr.chunk.RrdReader(path).store().summary().splitlines():
        entity = line.split()[0]
        lines[entity] = lines.get(entity, "") + line + "\n"
    return lines


def _rows(lines: str) -> int:
    """Rows logged on a timeline (static rows left out)."""
    return sum(int(line.split("rows=")[1].split()[0]) for line in lines.splitlines() if "static=False" in line)


def _demo(root):
    """runs/<name>/{demo,repr,skill}: N frames 64x48, gear0 moving and lost in frame 3, shaft1 at rest, the
    fingertip marks in every frame, and a one-procedure skill."""
    demo = root / "demo"
    (demo / "rgb").mkdir(parents=True)
    (demo / "depth").mkdir()
    (demo / "camera.json").write_text(json.dumps(CAM.to_json()))
    for i in range(N):
        rgb = np.full((H, W, 3), 90, np.uint8)
        rgb[5:9, 5 + i:9 + i] = THUMB_RGB
        rgb[5:9, 20 + i:24 + i] = INDEX_RGB
        write_frame(demo, i, rgb, np.full((H, W), 0.5, np.float32), CAM.depth_scale)
    write_index(demo, N, FPS)
    rep = Representation.empty(["gear0", "shaft1"], np.arange(N) / FPS)
    rep.valid[:] = True
    rep.valid[3, 0] = False
    for i in range(N):
        for j, x in enumerate((0.01 * i, -0.05)):
            rep.poses[i, j] = G.make_T(np.eye(3), [x, 0.0, 0.5])
            rep.pixels[i, j] = [CAM.cx + CAM.fx * x / 0.5, CAM.cy]
    rep = Representation(rep.labels, rep.t, rep.pixels, rep.poses, rep.valid)
    (root / "repr").mkdir()
    rep.save(root / "repr" / "representation.npz")
    T = np.linspace(0, 1, 31)
    Y = np.zeros((31, 7))
    Y[:, 0], Y[:, 3] = 0.1 * (1 - T), 1.0
    dmp = CartesianDMP(n_weights=10, regression="lstsq").imitate(T, Y)
    proc = SkillProcedure(target="gear0", reference="shaft1", t_start=1 / FPS, t_end=4 / FPS,
                          goal_pose=G.pq_to_T(Y[-1]), grasp_pose=G.make_T(np.diag([1.0, -1.0, -1.0]), [0, 0, 0.006]),
                          grasp_source="hand", demo_T=T, demo_Y=Y, dmp_params=dmp.to_params())
    Skill(procedures=[proc], fps=FPS, source=str(demo)).save(root / "skill" / "skill.json")
    return demo, root / "repr" / "representation.npz"


def test_replay_recording_holds_frames_camera_parts_meshes_fingertips_energy_and_procedures(tmp_path, capsys):
    demo, npz = _demo(tmp_path / "run")
    out = log_replay(demo, npz, tmp_path / "view" / "replay.rrd")
    assert out.is_file() and [p.name for p in out.parent.iterdir()] == ["replay.rrd"]  # no temp file left
    s = _summary(out)
    for entity in ("/world", "/world/camera", "/world/camera/image", "/world/camera/parts/gear0/mesh",
                   "/world/camera/parts/shaft1/mesh", "/kinetic_energy/gear0", "/kinetic_energy/shaft1",
                   "/procedures", "/procedures/active"):
        assert entity in s, (entity, sorted(s))
    for entity in ("/world/camera/image/rgb", "/world/camera/image/depth", "/world/camera/image/parts",
                   "/world/camera/hand/fingertips", "/kinetic_energy/shaft1", "/procedures/active"):
        assert _rows(s[entity]) == N and "'time'" in s[entity], (entity, s[entity])
    assert "Pinhole:image_from_camera" in s["/world/camera/image"]
    assert "Transform3D:translation" in s["/world/camera"] and "static=True" in s["/world/camera"]
    # gear0 is lost in frame 3: 5 poses and a recursive clear (the mesh under it goes too); its mesh is logged at
    # the first frame and again when it reappears
    assert "Transform3D:translation" in s["/world/camera/parts/gear0"] and "Clear" in s["/world/camera/parts/gear0"]
    assert _rows(s["/world/camera/parts/gear0"]) == N
    assert _rows(s["/world/camera/parts/gear0/mesh"]) == 2 and _rows(s["/world/camera/parts/shaft1/mesh"]) == 1
    assert _rows(s["/procedures"]) == 2  # start and end of the one procedure
    printed = capsys.readouterr().out
    assert f"fingertips in {N} frames" in printed and "skill.json" in printed and f"rerun {out}" in printed


def test_replay_of_missing_or_mismatched_input_is_a_user_error(tmp_path):
    demo, npz = _demo(tmp_path / "run")
    with pytest.raises(UserError, match="does not exist"):
        log_replay(tmp_path / "nowhere", npz, tmp_path / "a.rrd")
    with pytest.raises(UserError, match="not found"):
        log_replay(demo, tmp_path / "none.npz", tmp_path / "a.rrd")
    short = Representation.load(npz)
    Representation(short.labels, short.t[:3], short.pixels[:3], short.poses[:3], short.valid[:3]).save(
        tmp_path / "short.npz")
    with pytest.raises(UserError, match="3 frames but the recording"):
        log_replay(demo, tmp_path / "short.npz", tmp_path / "a.rrd")
    assert not list(tmp_path.glob("*.rrd"))


def _execution(exec_dir):
    """execute.json of one case (seed 100): gear0 seated and traced, shaft1 stopped by the force watch and failed,
    with its force plot and no trace."""
    report = ExecutionReport("skill", True, "general", config={"collision_threshold_n": 10.0})
    case = CaseResult(100, "general")
    case.procedures.append(ProcedureRecord("gear0", "baseplate", True, 0.4, 0.2, False, "", 6.0, peak_force_n=4.0))
    stop = {"phase": "insert", "t_s": 9.5, "latency_s": 0.0, "trigger_n": 12.0, "peak_n": 14.0, "reaction": "back off"}
    case.procedures.append(ProcedureRecord("shaft1", "baseplate", False, None, None, True, "back off", 5.0,
                                           reason="contact", peak_force_n=14.0, stops=[stop],
                                           force_plot="seed100_2_shaft1_force.png"))
    report.add_case(case)
    report.write(exec_dir)
    cv2.imwrite(str(exec_dir / "seed100_2_shaft1_force.png"), np.zeros((20, 30, 3), np.uint8))
    t = np.arange(0, 6, 0.5)
    path = np.stack([0.3 + 0.01 * t, np.zeros_like(t), 0.2 - 0.01 * t], axis=1)
    ProcedureTrace(t, np.abs(np.sin(t)), ["transport"] * 6 + ["insert"] * 6, 10.0, tcp_t_s=t, tcp_m=path,
                   plan_t_s=t, plan_m=path + 0.001).save(exec_dir / "traces" / trace_name(100, 1, "gear0"))


def test_execution_recording_holds_tcp_plan_force_threshold_phases_and_outcomes(tmp_path, capsys):
    exec_dir = tmp_path / "exec"
    _execution(exec_dir)
    out = log_execution(exec_dir, tmp_path / "exec.rrd")
    s = _summary(out)
    base, world = "/cases/seed_100", "/world/seed_100"
    for entity in (f"{world}/tcp", f"{world}/tcp_path/1_gear0", f"{world}/plan/1_gear0", f"{base}/force/delta_f",
                   f"{base}/force/threshold", f"{base}/phase", f"{base}/stops", f"{base}/outcome",
                   f"{base}/peak_force/delta_f", f"{base}/peak_force/threshold", f"{base}/force_plots/2_shaft1",
                   "/summary"):
        assert entity in s, (entity, sorted(s))
    assert "Scalars:scalars" in s[f"{base}/force/delta_f"] and _rows(s[f"{base}/force/threshold"]) == 12
    assert _rows(s[f"{base}/phase"]) == 2  # transport, insert
    assert _rows(s[f"{base}/outcome"]) == 2 and "'procedure'" in s[f"{base}/outcome"]
    assert "'time'" in s[f"{base}/stops"]
    assert "1 of 2 procedures have no trace" in capsys.readouterr().out


def test_rrd_output_is_checked_and_written_whole_or_not_at_all(tmp_path):
    with pytest.raises(UserError, match="must end in .rrd"):
        check_rrd_path(tmp_path / "x.txt")
    (tmp_path / "old.rrd").write_text("x")
    with pytest.raises(UserError, match="--force"):
        check_rrd_path(tmp_path / "old.rrd")
    assert check_rrd_path(tmp_path / "old.rrd", force=True) == tmp_path / "old.rrd"
    with pytest.raises(RuntimeError), _rrd_writer(tmp_path / "broken.rrd", "a failing stage") as rec:
        rec.log("x", rr.Scalars(1.0))
        raise RuntimeError("failed half way")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.rrd"]
    with pytest.raises(UserError, match="no execute.json"):
        log_execution(tmp_path, tmp_path / "e.rrd")


def test_cli_rerun_flag_is_checked_before_the_stage_runs(tmp_path, capsys):
    assert cli.main(["replay", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r"), "--rerun",
                     str(tmp_path / "v.txt")]) == 2
    err = capsys.readouterr().err
    assert "must end in .rrd" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()
