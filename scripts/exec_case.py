"""Developer diagnostic: run one execution case and print, per procedure, what happened and where the part
ended up, with a ground-truth trace of the target around the insertion.

    .venv/bin/python scripts/exec_case.py SKILL_DIR SEED [--scenario clutter] [--open-loop] [--only gear1,gear2]
                                          [--trace OUT.npz]

Ground truth is read here for *diagnosis only* (printed next to what the executor believed); nothing in
learn or execute reads it. The same (skill, seed, scenario, mode) reproduces a bench execute case
(``pipeline/bench/execute.py`` runs each case as ``run_execute(..., cases=1, seed=case_seed)``).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np
import pybullet as p

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline import geometry as G  # noqa: E402
from pipeline.imitation.skill import load_skill  # noqa: E402
from pipeline.reproduction.batch import camera_observer_factory  # noqa: E402
from pipeline.reproduction.executor import ExecConfig, Executor  # noqa: E402
from pipeline.reproduction.grasp import part_shape  # noqa: E402
from pipeline.reproduction.scenarios import build_case  # noqa: E402
from pipeline.scoring import score_procedure  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("skill_dir", type=Path)
    ap.add_argument("seed", type=int)
    ap.add_argument("--scenario", default="general")
    ap.add_argument("--open-loop", action="store_true")
    ap.add_argument("--only", default="", help="comma-separated targets to trace in detail (default: all)")
    ap.add_argument("--trace", type=Path, help="write the per-tick ground-truth trace of each procedure here")
    ap.add_argument("--debug", action="store_true", help="executor debug logging")
    ap.add_argument("--watch", default="", help="comma-separated mounted parts: print at every phase how far each "
                    "is (ground truth) from its CAD mounted place on the baseplate")
    a = ap.parse_args()
    logging.basicConfig(level=logging.DEBUG if a.debug else logging.INFO, format="%(name)s: %(message)s")
    for noisy in ("matplotlib", "PIL"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    import torch

    torch.set_num_threads(1)
    skill = load_skill(a.skill_dir)
    case = build_case(a.seed, a.scenario)
    cell = case.cell
    ex = Executor(cell, camera_observer_factory(cell), skill, ExecConfig(closed_loop=not a.open_loop),
                  events=case.events)
    only = set(filter(None, a.only.split(",")))
    traces: dict[str, np.ndarray] = {}
    reported: set = set()
    rows: list = []
    tick0 = ex.servo.tick

    def tick(T_cmd=None):  # ground truth of the target (in its reference's frame) each tick, for diagnosis
        st = tick0(T_cmd)
        proc = skill.procedures[ex.current]
        if (not only or proc.target in only) and ex.monitor.phase in ("align", "insert", "release", "retreat"):
            T = G.invert(cell.T_world(proc.reference)) @ cell.T_world(proc.target)
            f = ex.monitor.force_base()
            rows.append([cell.t_s, *T[:3, 3], G.axis_tilt(T[:3, :3], np.eye(3)), *f])
        if ex.monitor.last_delta_n > ex.monitor.threshold_n and proc.target not in reported:
            reported.add(proc.target)  # the first force over the threshold: what the robot touches
            names = {b: n for n, b in cell.bodies.items()}
            for c in p.getContactPoints(bodyA=ex.robot.body, physicsClientId=cell.client):
                if c[2] != ex.robot.body and c[9] > 0.5:
                    link = p.getJointInfo(ex.robot.body, c[3], physicsClientId=cell.client)[12].decode() if c[3] >= 0 \
                        else "base"
                    print(f"    contact in {ex.monitor.phase}: {link} on {names.get(c[2], f'body {c[2]}')} "
                          f"{c[9]:.1f} N at {np.round(np.asarray(c[5]) * 1e3, 0)} mm", flush=True)
        return st

    ex.servo.tick = tick

    class Diag:  # the scenario's hooks, plus at the insertion: what the executor believes vs ground truth
        def at(self, phase, executor):
            if case.events is not None:
                case.events.at(phase, executor)
            for name in filter(None, a.watch.split(",")):
                if name in executor.mounted:
                    T_mount = cell.T_world("baseplate") @ executor.spec.T_base_part_mounted(name)
                    T = G.invert(T_mount) @ cell.T_world(name)
                    tilt = np.degrees(G.axis_tilt(T[:3, :3], np.eye(3)))
                    print(f"    {phase:9s} {name} off its CAD place: {np.round(T[:3, 3] * 1e3, 1)} mm, "
                          f"tilt {tilt:.1f}°", flush=True)
            if phase != "insert":
                return
            proc = skill.procedures[executor.current]
            b = executor.belief
            T_wb = ex.robot.T_world_base
            T_b_ref = G.invert(T_wb) @ cell.T_world(proc.reference)
            T_tcp_part = G.invert(ex.robot.T_world_tcp()) @ cell.T_world(proc.target)
            e_ref = 1e3 * (b.T_base_ref[:3, 3] - T_b_ref[:3, 3])
            e_hand = 1e3 * (G.invert(b.T_part_tcp)[:3, 3] - T_tcp_part[:3, 3])
            top = np.array([0.0, 0.0, part_shape(proc.reference).height_m, 1.0])  # the reference's top on its axis
            e_top = 1e3 * (b.T_base_ref @ top - T_b_ref @ top)[:3]
            tilt = np.degrees(G.axis_tilt(b.T_base_ref[:3, :3], T_b_ref[:3, :3]))
            lean = np.degrees(G.axis_tilt(T_b_ref[:3, :3], (G.invert(T_wb) @ cell.T_world("baseplate"))[:3, :3]))
            print(f"    at insert: reference error (base) {np.round(e_ref, 1)} mm, at its top {np.round(e_top, 1)} mm, "
                  f"tilt {tilt:.1f}° (true lean {lean:.1f}°); part in hand error (tcp) {np.round(e_hand, 1)} mm",
                  flush=True)
            if b.T_base_plate is not None and proc.reference != "baseplate":
                T_b_plate = G.invert(T_wb) @ cell.T_world("baseplate")
                M = executor.spec.T_base_part_mounted(proc.reference)
                e_place = 1e3 * (b.T_base_plate @ M - T_b_plate @ M)[:3, 3]
                R = b.T_base_plate[:3, :3].T @ T_b_plate[:3, :3]
                print(f"    baseplate belief: error at {proc.reference}'s CAD place {np.round(e_place, 1)} mm, "
                      f"yaw {np.degrees(np.arctan2(R[1, 0], R[0, 0])):+.2f}°, "
                      f"tilt {np.degrees(G.axis_tilt(b.T_base_plate[:3, :3], T_b_plate[:3, :3])):.2f}°", flush=True)

    ex.events = Diag()
    for i, proc in enumerate(skill.procedures):
        rows.clear()
        t = time.perf_counter()
        out = ex.run_procedure(i)
        ex.settle(1.0, out)
        s = score_procedure(cell, proc.target, proc.reference)
        ok = "OK  " if s.success and out.status == "released" else "FAIL"
        print(f"[{i + 1}] {proc.target:7s} -> {proc.reference:9s} {ok}"
              f" status={out.status} insert={out.insert_status!r} lat={s.lateral_mm:.1f} mm h={s.height_mm:+.1f} mm"
              f" tilt={s.tilt_deg:.1f}° peak={out.peak_force_n:.1f} N slip={out.slip_mm} reason={out.reason!r}"
              f" ({time.perf_counter() - t:.0f} s)", flush=True)
        if rows:
            traces[proc.target] = np.asarray(rows)
    if a.trace:
        np.savez(a.trace, **traces)
    cell.close()


if __name__ == "__main__":
    main()
