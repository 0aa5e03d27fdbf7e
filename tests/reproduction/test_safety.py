"""The force watch is never blind (safety issue): an obstacle injected in each phase of a procedure is stopped
by the watch within its debounce, the gripper is opened where it held a part, the arm backs off, and the run goes
on; what the camera then sees decides the outcome (a part seated is mounted). The camera observer (detector +
tracker on rendered RGB-D) makes every decision here, not ground truth. ``python cli.py bench safety`` runs the
same cases over 8 seeds each and writes the figures."""

import numpy as np
import pytest
from gt_helpers import GroundTruthObserver, synthetic_skill

from pipeline import geometry as G
from pipeline.reproduction.executor import ExecConfig, Executor
from pipeline.reproduction.safety import ForceMonitor
from pipeline.reproduction.scenarios import ARM_PHASES, SAFETY_PHASES, allow_sleep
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
        try:  # the robot's wrist reading, scripted (the watch reads nothing else)
            c.robot.wrist_force = lambda: np.array([next(seq, 0.0), 0.0, 0.0])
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
            del c.robot.wrist_force
    finally:
        c.close()


def _camera_case(phase: str, seed: int = 0) -> dict:
    from pipeline.bench.safety import run_phase_case

    return run_phase_case(synthetic_skill(["gear0"]), phase, seed, procedures=1)


FAST = ("close", "transport", "insert", "release")


@pytest.mark.parametrize("phase", [p if p in FAST else pytest.param(p, marks=pytest.mark.slow) for p in SAFETY_PHASES
                                   if p not in ("home", "press", *ARM_PHASES)])
def test_an_obstacle_in_each_phase_is_stopped_and_the_run_goes_on(phase):
    """A box ahead of the moving gripper, or a person's fingertip pushing a finger where the arm stands still (at the
    release: waiting where the opening finger goes): the watch stops the arm at the reading that confirms the contact
    (never a debounced reading past 15 N), the gripper lets go of a held part, the arm backs off, nothing stays
    latched, no control period goes unread, and a part the camera sees seated is not reported failed."""
    r = _camera_case(phase)
    assert r["obstacle"] is not None, r
    st = r["stop"]
    assert r["stopped"], r["procedures"]
    dt = 1.0 / 120.0
    assert st["latency_s"] <= 2 * dt + 1e-4  # three readings over 10 N at most (the log rounds to 0.1 ms)
    assert st["trigger_n"] <= 15.0 or st["latency_s"] == 0.0  # past 15 N only at the very first reading
    assert r["opened"] and r["backed_off"], st
    assert r["continued"], r["procedures"]
    assert r["unwatched_s"] == 0.0 and r["unwatched_peak_n"] == 0.0
    assert r["seated_reported_failed"] == 0, r["procedures"]


def test_a_forearm_contact_is_the_arms_protective_stop_and_the_run_goes_on():
    """A box ahead of the forearm in the transport: the wrist feels nothing, the arm's own protective stop stops it
    (over 150 N on the forearm or the upper arm beside it); 5 s later it is unlocked, the gripper lets the part go,
    the arm goes back the way it came, and the run is not left stopped."""
    r = _camera_case("forearm")
    assert r["obstacle"] is not None and r["obstacle"]["kind"] == "box at the forearm", r
    st = r["stop"]
    assert st is not None and st["by"] in ("protective stop (forearm_link)", "protective stop (upper_arm_link)"), r
    assert st["trigger_n"] > 150.0, st
    assert "protective stop unlocked after 5.0 s" in st["reaction"], st
    assert "went back 0.5 s along its way" in st["reaction"], st
    assert r["opened"] and r["backed_off"] and r["continued"], r
    assert r["unwatched_s"] == 0.0 and r["seated_reported_failed"] == 0, r["procedures"]


def test_opening_into_a_fingertip_at_the_release_leaves_the_seated_part_mounted():
    """The reported failure: the fingers opened into something at the release and the wrist force built up
    unobserved. Now the opening is force-limited and watched: it stops, the arm backs off along the approach axis
    without opening further, and the camera, seeing the part seated, has it mounted: "seated; contact during
    release, handled"."""
    r = _camera_case("release")
    (proc,) = r["procedures"]
    assert r["stop"] is not None and "back along the approach axis" in r["stop"]["reaction"]
    if proc["within_tolerance"]:
        # the contact crosses the threshold while the fingers open or as the retreat starts (test_safety's release)
        assert proc["status"] == "released" and proc["handled"] in (
            "seated; contact during release, handled", "seated; contact during retreat, handled"), proc


def test_a_new_executor_replaces_the_old_watch():
    c = _tiny_cell()
    try:
        a = Executor(c, GroundTruthObserver(c), synthetic_skill(["shaft1"]), ExecConfig())
        b = Executor(c, GroundTruthObserver(c), synthetic_skill(["shaft1"]), ExecConfig())
        c.step(2)
        assert len(b.monitor.trace.t_s) == 1 and len(a.monitor.trace.t_s) == 0
    finally:
        c.close()
