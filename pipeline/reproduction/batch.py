"""``python cli.py execute``: run a learned skill on N new seeded layouts and report.

    python cli.py execute runs/d0/skill --out runs/d0/exec --cases 3 --seed 100 --scenario clutter

    for each case:  build_case(seed + k) ──► Executor (camera → perception → Algorithm 2 on the UR5)
                      └─ after each procedure: 1 s settle ──► scoring (simulator ground truth, after the fact)
    ──► execute.json + summary.md (+ force plots of failed procedures, traces/ of every procedure),
        through a temp folder

The observer is the camera + perception stage (``CameraObserver``); tests pass their own factory.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from pathlib import Path

from tqdm import tqdm

from pipeline.errors import UserError
from pipeline.io.atomic import atomic_dir
from pipeline.io.execution_trace import TRACES_DIR, ProcedureTrace, trace_name
from pipeline.reproduction.executor import ExecConfig, Executor
from pipeline.reproduction.hardware import ProtectiveStop
from pipeline.reproduction.report import CaseResult, ExecutionReport, ProcedureRecord
from pipeline.reproduction.safety import plot_force_trace
from pipeline.reproduction.scenarios import SCENARIOS, build_case
from pipeline.scoring import score_procedure
from pipeline.sim.camera import CameraConfig
from pipeline.sim.realism import RealCell, calibration_error_size

log = logging.getLogger(__name__)


def camera_observer_factory(cell):
    """The real observer: the cell's calibrated camera and the perception stage (detector + tracker)."""
    from pipeline.io.recording import CameraInfo
    from pipeline.representation.perception import Perception
    from pipeline.reproduction.observer import CameraObserver

    info = CameraInfo.from_json(cell.camera_json())
    return CameraObserver(cell, info, Perception(info))


def run_case(skill, seed: int, scenario: str, cfg: ExecConfig, observer_factory: Callable = camera_observer_factory,
             camera: CameraConfig | None = None, plot_dir: Path | None = None, progress: bool = True,
             settle_s: float = 1.0, real: RealCell | None = None) -> CaseResult:
    """One seeded simulated layout in a cell with the imperfections of ``real`` (default ``RealCell()``): the chain
    run on it, each procedure scored from the simulator's ground truth after its settling."""
    t_wall = time.perf_counter()
    case = build_case(seed, scenario, camera, real=real)
    calibration = None
    if case.cell.cfg.calibration_error is not None:
        calibration = calibration_error_size(case.cell.camera_json()["T_base_cam"],
                                             case.cell.true_camera_json()["T_base_cam"])
    try:
        def absent(proc) -> str:
            missing = [k for k in (proc.target, proc.reference) if k not in case.cell.bodies]
            return f"not in the scene: {', '.join(missing)}" if missing else ""

        observer = observer_factory(case.cell)
        result = run_chain(skill, case.cell, observer, cfg, CaseResult(seed, scenario),
                           score=lambda proc: score_procedure(case.cell, proc.target, proc.reference),
                           absent=absent, events=case.events, plot_dir=plot_dir, progress=progress,
                           settle_s=settle_s, label=f"case seed {seed} ({scenario})")
        if case.events is not None:
            result.interference = getattr(case.events, "moved", None)
        result.calibration_error = calibration
        result.levelling = getattr(observer, "correction", None)  # what the table corrected of the calibration
    finally:
        case.cell.close()
    result.wall_s = time.perf_counter() - t_wall
    return result


def run_chain(skill, cell, observer, cfg: ExecConfig, result: CaseResult, score: Callable | None = None,
              absent: Callable | None = None, events=None, plot_dir: Path | None = None, progress: bool = True,
              settle_s: float = 1.0, label: str = "") -> CaseResult:
    """The skill's procedures in order on ``cell`` (any ``hardware.ExecutionCell``). ``score(proc)`` judges a
    procedure after its settling (the simulator's ground truth); without it (a real cell) success is the
    executor's own: released where the camera and the forces said it seats. ``absent(proc)`` names what is
    missing from the scene, if anything, to skip a procedure."""
    ex = Executor(cell, observer, skill, cfg, events=events)
    stop = False
    bar = tqdm(range(len(skill.procedures)), desc=label or "procedures", unit="proc", disable=not progress,
               leave=True)
    seed = result.seed
    for i in bar:
        proc = skill.procedures[i]
        if stop:
            result.procedures.append(ProcedureRecord(proc.target, proc.reference, False, None, None, False, "",
                                                     0.0, reason="not attempted (stopped after a failure)"))
            continue
        why = absent(proc) if absent is not None else ""
        if why:
            result.procedures.append(ProcedureRecord(proc.target, proc.reference, False, None, None, False, "",
                                                     0.0, reason=why))
            continue
        try:
            out = ex.run_procedure(i)
        except UserError:  # the run cannot go on at all (no weights)
            raise
        except ProtectiveStop as e:  # stopped again while reacting to its own stop: the arm stays stopped
            print(f"stopped: {e}")
            for k, rest in enumerate(skill.procedures[i:]):
                result.procedures.append(ProcedureRecord(
                    rest.target, rest.reference, False, None, None, k == 0, "", 0.0,
                    reason=str(e) if k == 0 else "not attempted (the arm's protective stop)"))
            break
        except Exception as e:  # a bug must not lose the other cases' results: loud, recorded, go on
            log.exception("procedure %d (%s) of case seed %d raised", i + 1, proc.target, seed)
            print(f"ERROR in case seed {seed}, procedure {proc.target}: {type(e).__name__}: {e}")
            result.procedures.append(ProcedureRecord(proc.target, proc.reference, False, None, None, False, "",
                                                     0.0, reason=f"error: {type(e).__name__}: {e}"))
            stop = stop or cfg.stop_after_failure
            continue
        ex.settle(settle_s, out)  # release + 1 s of settling before scoring, watched
        common = dict(collision=out.collision, reaction=out.reaction, duration_s=out.duration_s, reason=out.reason,
                      insert_status=out.insert_status, peak_force_n=out.peak_force_n, slip_mm=out.slip_mm,
                      stops=[st.to_json() for st in out.stops], handled=out.handled, retried=list(out.retried),
                      unwatched_s=out.unwatched_s, unwatched_peak_n=out.unwatched_peak_n)
        if score is not None:
            sc = score(proc)
            rec = ProcedureRecord(proc.target, proc.reference, sc.success and out.status == "released",
                                  sc.position_error_mm, sc.tilt_deg, lateral_mm=sc.lateral_mm,
                                  height_mm=sc.height_mm, within_tolerance=sc.success, **common)
            if not rec.success and out.status == "released" and not rec.reason:
                rec.reason = (f"released but not seated ({sc.lateral_mm:.1f} mm lateral, "
                              f"{sc.height_mm:+.1f} mm height, {sc.tilt_deg:.1f}° tilt)")
        else:
            rec = ProcedureRecord(proc.target, proc.reference, out.status == "released", None, None, **common)
        if plot_dir is not None and out.force_trace is not None:
            _save_trace(out, Path(plot_dir) / TRACES_DIR / trace_name(seed, i + 1, proc.target),
                        cfg.collision_threshold_n)
        if (not rec.success or out.stops) and plot_dir is not None and out.force_trace is not None:
            name = f"seed{seed}_{i + 1}_{proc.target}_force.png"
            plot_force_trace(out.force_trace, Path(plot_dir) / name, cfg.collision_threshold_n, stops=out.stops,
                             title=f"seed {seed}, {proc.target} → {proc.reference}: "
                                   f"{rec.reason or out.handled or 'stopped, went on'}")
            rec.force_plot = name
        result.procedures.append(rec)
        bar.set_postfix_str(f"{proc.target}: {'ok' if rec.success else 'FAIL'}")
        if out.status == "failed" and cfg.stop_after_failure:
            stop = True
    bar.close()
    return result


def _save_trace(out, path: Path, threshold_n: float) -> None:
    """The procedure's F/T readings, TCP path and planned path as an execution trace (the viewer's input)."""
    tr = out.force_trace
    tcp = tr.tcp_m if len(tr.tcp_m) == len(tr.t_s) and len(tr.t_s) else None
    ProcedureTrace(tr.t_s, tr.delta_n, tr.phase, threshold_n, tcp_t_s=tr.t_s if tcp else None, tcp_m=tcp,
                   plan_t_s=out.plan_t_s, plan_m=out.plan_m).save(path)


def run_execute(skill_dir: Path, out: Path, cases: int = 3, seed: int = 0, scenario: str = "general",
                open_loop: bool = False, force: bool = False, observer_factory: Callable = camera_observer_factory,
                camera: CameraConfig | None = None, cfg: ExecConfig | None = None,
                real: RealCell | None = None) -> ExecutionReport:
    """The skill on ``cases`` seeded layouts, each in a cell with the imperfections of ``real`` (default
    ``RealCell()``; ``RealCell.ideal()``: ``--ideal-cell``)."""
    from pipeline.imitation.skill import load_skill

    if cases < 1:
        raise UserError(f"--cases must be at least 1, got {cases}")
    if scenario not in SCENARIOS:
        raise UserError(f"unknown scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
    skill = load_skill(skill_dir)
    cfg = cfg or ExecConfig()
    cfg = dataclasses.replace(cfg, closed_loop=not open_loop)
    real = RealCell() if real is None else real
    report = ExecutionReport(str(skill_dir), cfg.closed_loop, scenario, config=_plain(dataclasses.asdict(cfg)),
                             cell=real.to_json())
    with atomic_dir(Path(out), force=force) as tmp:
        for k in range(cases):
            report.add_case(run_case(skill, seed + k, scenario, cfg, observer_factory, camera, plot_dir=tmp,
                                     real=real))
            report.write(tmp)  # complete and valid after every case
    return report


def _plain(d):
    if isinstance(d, dict):
        return {k: _plain(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_plain(v) for v in d]
    return d


def print_summary(report: ExecutionReport, out: Path) -> None:
    print()
    print(report.table())
    print()
    print(f"success rate {100 * report.success_rate:.1f} % of {len(report.procedures)} procedures "
          f"({'closed' if report.closed_loop else 'open'} loop, {report.scenario}); "
          f"collisions detected: {sum(p.collision for p in report.procedures)}")
    print(f"wrote {Path(out) / 'execute.json'} and {Path(out) / 'summary.md'}")


def run_real(skill_dir: Path, out: Path, robot: str, camera_json: Path | None, open_loop: bool = False,
             force: bool = False, cfg: ExecConfig | None = None, connect: Callable | None = None,
             observer_factory: Callable = camera_observer_factory) -> ExecutionReport:
    """``execute SKILL --robot ur:HOST --camera-json FILE``: the chain once on a real cell, on whatever layout
    is in front of the camera. No ground truth: a procedure's success is the executor's own judgement, and the
    arm's protective stop is unlocked and reacted to as in simulation; one it cannot recover from ends the run with
    what ran so far reported."""
    from pipeline.imitation.skill import load_skill

    skill = load_skill(skill_dir)
    if camera_json is None:
        raise UserError("--robot needs --camera-json FILE: the camera.json a hand-eye calibration of this cell wrote")
    cfg = dataclasses.replace(cfg or ExecConfig(), closed_loop=not open_loop)
    if connect is None:
        from pipeline.reproduction.ur import connect
    report = ExecutionReport(str(skill_dir), cfg.closed_loop, f"real {robot}", config=_plain(dataclasses.asdict(cfg)))
    t_wall = time.perf_counter()
    cell = connect(robot, Path(camera_json))
    try:
        with atomic_dir(Path(out), force=force) as tmp:
            result = CaseResult(0, "real")
            run_chain(skill, cell, observer_factory(cell), cfg, result, plot_dir=tmp, label=robot)
            result.wall_s = time.perf_counter() - t_wall
            report.add_case(result)
            report.write(tmp)
    finally:
        cell.close()
    return report
