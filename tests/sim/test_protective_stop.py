"""The simulated UR5's own protective stop (pipeline/sim/protective_stop.py): a link pushing into something harder
than the safety force limit stops the arm, which is held, ignores targets until it is unlocked, and can be unlocked
only 5 s after the stop; what touches the tool is left to the wrist sensor's watch."""

import numpy as np
import pybullet as p
import pytest

from pipeline.reproduction.hardware import ProtectiveStop
from pipeline.sim.camera import CameraConfig
from pipeline.sim.cell import Cell, CellConfig
from pipeline.sim.protective_stop import largest_link_force


@pytest.fixture
def cell():
    c = Cell(CellConfig(camera=CameraConfig(width=64, height=48, fx=60, fy=60, renderer="tiny", depth_noise=False)))
    yield c
    c.close()


def _row(link: int, normal, force_n: float) -> tuple:
    """A contact row as ``p.getContactPoints`` gives it (only the fields the stop reads are filled)."""
    return (0, 0, 1, link, -1, (0, 0, 0), (0, 0, 0), tuple(normal), 0.0, force_n)


def test_a_contact_on_an_arm_link_counts_whole_and_the_tools_are_left_to_the_wrist():
    arm = {1: "upper_arm_link", 2: "forearm_link"}
    tool = [_row(7, (0, 1, 0), 300.0), _row(8, (0, -1, 0), 40.0)]  # the fingers' contacts (an impact, a squeeze)
    assert largest_link_force(tool, arm) == (0.0, "")
    f, where = largest_link_force([*tool, _row(2, (1, 0, 0), 160.0), _row(2, (0, 1, 0), 120.0),
                                   _row(1, (0, 0, 1), 150.0)], arm)
    assert where == "forearm_link" and f == pytest.approx(200.0)
    assert largest_link_force([], arm) == (0.0, "")


def test_a_forearm_swinging_into_a_fixture_is_stopped_held_and_unlocked_5s_later(cell):
    r = cell.robot
    q0 = r.joint_positions()
    forearm = np.asarray(p.getLinkState(r.body, r.arm_joints[2], physicsClientId=cell.client)[0])
    a = 0.6  # the fixture stands where the forearm comes after turning 0.6 rad about the base
    at = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]) @ forearm
    box = p.createMultiBody(0, p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.03] * 3,
                                                      physicsClientId=cell.client), -1, at.tolist(),
                            physicsClientId=cell.client)
    assert min(c[8] for c in p.getClosestPoints(box, r.body, 0.3, physicsClientId=cell.client)) > 0  # clear now
    q1 = q0.copy()
    q1[0] += 1.0
    with pytest.raises(ProtectiveStop, match="forearm_link") as e:
        r.move_joints(q1, duration_s=2.0)
    assert e.value.where == "forearm_link" and e.value.force_n > 150.0
    assert 0.0 < q1[0] - r.joint_positions()[0] < 1.0  # stopped on the way
    assert r.wrist_force() == pytest.approx(np.zeros(3))  # the wrist felt nothing
    t_stop, q_stop = r.protective["t_s"], np.asarray(r.protective["q"])
    r.command_joints(q0)  # ignored while stopped
    cell.step(120)
    assert np.abs(r.joint_positions() - q_stop).max() < 1e-3  # held one period back from the contact
    assert sum(c[9] for c in p.getContactPoints(r.body, box, physicsClientId=cell.client)) < 150.0  # relieved
    with pytest.raises(ProtectiveStop):
        r.step_control()
    waited = r.unlock_protective_stop()
    assert cell.t_s - t_stop == pytest.approx(5.0, abs=r.dt) and waited > 0
    r.move_joints(q0, duration_s=1.0)  # moves again once unlocked
    assert np.abs(r.joint_positions() - q0).max() < 1e-3 and r.protective is None
    assert r.unlock_protective_stop() == 0.0  # nothing to unlock


def test_grasping_and_lifting_a_part_is_no_protective_stop(cell):
    from pipeline import geometry as G

    T = G.make_T(np.eye(3), [0.45, 0.0, 0.0003])
    cell.add_part("shaft1", T)
    cell.step(60)
    r = cell.robot
    down = r.ik(r.fk() @ G.make_T(np.eye(3), [0, 0, 0.30 - 0.03]), r.joint_positions())
    r.move_joints(down, duration_s=1.5)
    assert r.close(40.0)
    r.move_joints(r.q_home, duration_s=1.5)
    assert r.protective is None
