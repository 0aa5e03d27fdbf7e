"""The force watch is never blind (safety issue): an obstacle injected in each phase of a procedure is stopped
by the watch within its debounce, the gripper is opened where it held a part, the arm backs off, and the run goes
on; what the camera then sees decides the outcome (a part seated is mounted). The camera observer (detector +
tracker on rendered RGB-D) makes every decision here, not ground truth. ``python cli.py bench safety`` runs the
same cases over 8 seeds each and writes the figures."""

import math

import numpy as np
import pytest
from gt_helpers import GroundTruthObserver, synthetic_skill

from pipeline import geometry as G
from pipeline.reproduction.executor import ExecConfig, Executor
from pipeline.reproduction.safety import ForceMonitor
from pipeline.reproduction.scenarios import SAFETY_PHASES, allow_sleep
from pipeline.sim.cell import Cell, CellConfig
from pipeline.sim.robot import RobotConfig

T_PLATE = G.make_T(G.rot_z(0.2), [0.52, 0.0, 0.0003])


def _tiny_cell() -> Cell:
    from pipeline.sim.camera import CameraConfig

    c = Cell(CellConfig(robot=RobotConfig(control_hz=120.0),
                        camera=CameraConfig(width=64, height=48, fx=60, fy=60, renderer="tiny", depth_noise=False)))
    c.add_part("baseplate", T_PLATE, fixed=True)
    allow_sleep(c, c.add_part("shaft1", G.make_T(G.rot_z(1.0), [0.40, 0.25, 0.0003])))
    c.step(60)
    return c


def test_the_watch_reads_every_control_period_whoever_steps_the_world():
    """Every control period is read, whether a motion, the fingers, or the cell's own stepping advances the world;
    no reading is unwatched and none is missing."""
    c = _tiny_cell()
    try:
        mon = ForceMonitor(c.robot, clock=lambda: c.t_s)
        c.step(24)  # the cell stepped directly: 12 control periods at 120 Hz
        c.robot.open(0.05)
        c.robot.close(20.0)
        n = len(mon.trace.t_s)
        assert n == round(c.t_s * 120) - round(60 / 2)  # every period since the watch was made (60 steps before)
        assert mon.trace.unwatched(c.robot.dt) == (0.0, 0.0)
        mon.armed = False
        c.step(4)
        seconds, _ = mon.trace.unwatched(c.robot.dt)
        assert seconds == pytest.approx(2 * c.robot.dt)  # a disarmed watch shows in the log
    finally:
        c.close()


def test_the_debounce_never_holds_a_reaction_past_15N():
    """Readings over 10 N stop after 3 in a row; a single reading over 15 N stops at once; a tare asked for
    while the change is over 10 N would hide the contact, so it stops instead."""
    c = _tiny_cell()
    try:
        mon = ForceMonitor(c.robot, clock=lambda: c.t_s)
        seq = iter([0.0, 11.0, 12.0, 0.0, 11.0, 12.0, 13.0, 16.0])
        mon.robot.add_control_hook(lambda: None)
        import pipeline.reproduction.safety as S

        real = S.external_force
        try:
            S.external_force = lambda robot: np.array([next(seq, 0.0), 0.0, 0.0])
            c.robot.step_control(4)
            assert not mon.hit  # 11, 12 then 0: an impulse, not a contact
            c.robot.step_control(3)
            assert mon.hit and mon.stops[-1].latency_s == pytest.approx(2 * c.robot.dt)
            assert mon.stops[-1].trigger_n == pytest.approx(13.0)
            mon.begin_reaction()
            mon.end_reaction("test")
            mon.hit = False
            mon.f_ref = np.zeros(3)
            seq = iter([16.0])
            c.robot.step_control(1)
            assert mon.hit and mon.stops[-1].latency_s == 0.0  # over 15 N: at that reading
            mon.hit, mon._reacting = False, False
            seq = iter([12.0])
            c.robot.step_control(1)
            assert not mon.hit
            assert not mon.rebase("transport") and mon.hit  # a tare would hide 12 N of contact
        finally:
            S.external_force = real
    finally:
        c.close()
