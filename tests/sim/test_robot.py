"""UR5 + gripper: URDF generator, DH kinematics, IK, motion limits, gripper, wrist F/T, cell timing."""

import filecmp
import importlib.util
import json
import math
import sys

import numpy as np
import pybullet as p
import pytest
from numpy.testing import assert_allclose

from pipeline import geometry as G
from pipeline.sim.camera import CameraConfig
from pipeline.sim.cell import Cell, CellConfig
from pipeline.sim.robot import ROBOT_DIR, dh_fk, load_spec

RNG = np.random.default_rng(0)
R_DOWN = np.diag([1.0, -1.0, -1.0])  # TCP z pointing down (world -z), fingers closing along world y


def tcp_down(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    return G.make_T(G.rot_z(yaw) @ R_DOWN, [x, y, z])


@pytest.fixture
def cell():
    c = Cell(CellConfig(camera=CameraConfig(width=64, height=48, fx=60, fy=60, renderer="tiny", depth_noise=False)))
    yield c
    c.close()


def test_generator_is_deterministic_and_matches_committed_files(tmp_path):
    spec = importlib.util.spec_from_file_location("robot_generate", ROBOT_DIR / "generate.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["robot_generate"] = mod
    spec.loader.exec_module(mod)
    mod.generate(tmp_path)
    for name in ("ur5_2f140.urdf", "ur5_2f140.json"):
        assert filecmp.cmp(tmp_path / name, ROBOT_DIR / name, shallow=False), f"{name} is stale: run generate.py"


def test_dh_model_gives_the_published_ur5_zero_pose():
    # UR5 at q = 0: the arm stretched along -x, flange at (a2 + a3, -(d4 + d6), d1 - d5).
    T = dh_fk(np.zeros(6), load_spec())
    assert_allclose(T[:3, 3], [-0.81725, -0.19145, -0.005491], atol=1e-9)
    assert_allclose(T[:3, :3], G.axis_angle_to_R([1, 0, 0], math.pi / 2), atol=1e-12)  # Σα = π/2 about x


def test_urdf_forward_kinematics_matches_the_dh_model(cell):
    robot = cell.robot
    errs = []
    for q in RNG.uniform(-math.pi, math.pi, size=(100, 6)):
        for j, qi in zip(robot.arm_joints, q):
            p.resetJointState(robot.body, j, qi, physicsClientId=cell.client)
        errs.append(np.abs(robot.link_T_world(robot.tcp_link) - robot.fk(q)).max())
        assert np.abs(robot.link_T_world(robot.ft_joint) - dh_fk(q, robot.spec)).max() < 1e-6
    assert max(errs) < 1e-6, max(errs)  # URDF origins are printed with 9 decimals


def test_ik_round_trip_returns_every_branch_exactly(cell):
    robot = cell.robot
    n = 0
    for q in RNG.uniform(-math.pi, math.pi, size=(200, 6)):
        T = robot.fk(q)
        sols = robot.ik_all(T)
        assert len(sols) >= 1
        for s in sols:
            assert_allclose(robot.fk(s), T, atol=1e-9)
        if abs(math.sin(q[2])) < 0.2 or abs(math.sin(q[4])) < 0.2:
            continue  # near the elbow or wrist singularity another branch can be nearer the seed
        q_back = robot.ik(T, q_seed=q + RNG.normal(0, 0.02, 6))  # a near seed picks the same branch
        assert_allclose(q_back, q, atol=1e-7)
        n += 1
    assert n > 100


def test_work_area_is_reachable_pointing_down_without_touching_the_table(cell):
    robot = cell.robot
    q_home = np.asarray(robot.cfg.q_home)
    ok = total = 0
    for x in np.linspace(0.3, 0.7, 5):
        for y in np.linspace(-0.35, 0.35, 5):
            for z in (0.02, 0.10, 0.25):
                for yaw in (-math.pi / 2, 0.0, math.pi / 2, math.pi):
                    total += 1
                    T = tcp_down(x, y, z, yaw)
                    q = robot.ik(T, q_home)
                    if q is None:
                        continue
                    assert_allclose(robot.fk(q), T, atol=1e-9)
                    assert np.sign(q[2]) == np.sign(q_home[2])  # stays elbow up
                    robot.reset_joints(q)
                    p.performCollisionDetection(physicsClientId=cell.client)
                    touching = p.getContactPoints(bodyA=robot.body, bodyB=cell.table, physicsClientId=cell.client)
                    ok += not touching
    assert ok == total, f"{ok}/{total} poses reachable"


def test_move_joints_respects_velocity_and_joint_limits(cell):
    robot = cell.robot
    q_target = robot.ik(tcp_down(0.65, -0.3, 0.1, 1.0))
    speeds = []
    res = robot.move_joints(q_target, duration_s=0.2, stop_if=lambda: speeds.append(robot.joint_velocities()) and False)
    assert res.completed and res.reason == "done"
    assert res.duration_s >= 1.875 * np.max(np.abs(q_target - robot.cfg.q_home)) / math.pi - 1e-9  # stretched
    assert np.max(np.abs(speeds)) <= math.pi * 1.02
    robot.step_control(30)
    assert np.max(np.abs(robot.joint_positions() - q_target)) < 1e-3
    with pytest.raises(ValueError, match="outside the limits"):
        robot.move_joints(np.array([0, 0, 3.5, 0, 0, 0]))


def test_track_cartesian_follows_a_straight_line(cell):
    robot = cell.robot
    start = tcp_down(0.5, 0.1, 0.25)
    assert robot.move_to_pose(start, 1.0).completed
    path = [tcp_down(0.5, 0.1, z) for z in np.linspace(0.25, 0.15, 101)]  # 10 cm at 5 cm/s
    errors = []
    res = robot.track_cartesian(path, dt=0.02, stop_if=lambda: errors.append(robot.fk()[:2, 3] - [0.5, 0.1]) and False)
    assert res.completed
    assert np.max(np.abs(errors)) < 0.5e-3  # lateral deviation from the line
    robot.step_control(30)
    assert_allclose(robot.fk(), path[-1], atol=2e-4)


def test_track_cartesian_refuses_unreachable_or_jumping_paths_without_moving(cell):
    robot = cell.robot
    q0 = robot.joint_positions()
    res = robot.track_cartesian([tcp_down(0.45, 0.0, 0.3), tcp_down(1.5, 0.0, 0.3)], dt=0.1)
    assert not res.completed and res.reason == "ik_failed" and res.failed_index == 1
    res = robot.track_cartesian([tcp_down(0.45, 0.0, 0.3), tcp_down(0.45, 0.0, 0.3, yaw=2.0)], dt=0.1)
    assert not res.completed and res.reason == "ik_jump" and res.failed_index == 1  # wrist 3 would turn 2 rad
    assert_allclose(robot.joint_positions(), q0, atol=1e-12)


def _add_box(cell, mass=0.2, half=0.02, xy=(0.5, 0.0)) -> int:
    c = cell.client
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=c)
    body = p.createMultiBody(mass, col, -1, [xy[0], xy[1], half], physicsClientId=c)
    p.changeDynamics(body, -1, lateralFriction=0.3, physicsClientId=c)
    return body


def test_gripper_grasps_and_ft_reads_the_payload(cell):
    robot = cell.robot
    box = _add_box(cell)
    robot.step_control(20)
    robot.tare()  # empty gripper
    assert robot.move_to_pose(tcp_down(0.5, 0.0, 0.10), 1.0).completed
    assert robot.move_to_pose(tcp_down(0.5, 0.0, 0.024), 1.0).completed
    assert robot.close()
    assert robot.finger_gap_m() == pytest.approx(0.04, abs=2e-4)
    assert robot.move_to_pose(tcp_down(0.5, 0.0, 0.20), 1.0).completed
    robot.step_control(60)
    assert p.getBasePositionAndOrientation(box, physicsClientId=cell.client)[0][2] > 0.15  # lifted
    force, torque = robot.ft_reading()
    weight = 0.2 * 9.81
    assert_allclose(force, [0.0, 0.0, weight], atol=0.5)  # sensor z points down: the load pulls along +z
    assert np.linalg.norm(torque) < 0.05
    # Tilted by 0.5 rad the same weight shows up rotated into the sensor frame.
    tilt = G.make_T(G.axis_angle_to_R([1.0, 0.0, 0.0], 0.5), [0.0, 0.0, 0.0])  # about X_tcp
    assert robot.move_to_pose(tcp_down(0.5, 0.0, 0.20) @ tilt, 1.0).completed
    robot.step_control(60)
    force, _ = robot.ft_reading()
    R_world_sensor = robot.link_T_world(robot.ft_joint)[:3, :3]
    assert_allclose(force, R_world_sensor.T @ [0, 0, -weight], atol=0.5)
    # Tare with the part in hand: the reading returns to zero, also after turning back.
    robot.tare()
    assert robot.move_to_pose(tcp_down(0.5, 0.0, 0.20), 1.0).completed
    robot.step_control(60)
    force, torque = robot.ft_reading()
    assert np.linalg.norm(force) < 0.5 and np.linalg.norm(torque) < 0.05


def test_close_on_nothing_reports_empty(cell):
    robot = cell.robot
    assert not robot.close()
    assert robot.finger_gap_m() < 1e-3
    assert robot.open() == pytest.approx(0.14, abs=1e-3)


def test_pressing_down_on_the_table_gives_a_rising_force(cell):
    robot = cell.robot
    robot.close()
    tip = robot.spec.fingertip_below_tcp_m
    assert robot.move_to_pose(tcp_down(0.5, 0.0, tip + 0.01), 1.0).completed
    robot.tare()
    fz = []
    for depth in (-0.002, -0.0005, 0.0002, 0.0004, 0.0008):  # fingertip below the table top, m
        robot.move_to_pose(tcp_down(0.5, 0.0, tip - depth), 0.3)
        robot.step_control(30)
        fz.append(robot.ft_reading()[0][2])
    assert abs(fz[0]) < 0.1 and abs(fz[1]) < 0.1  # not touching yet
    assert fz[2] < -5.0  # the table pushes the tool back along -Z_sensor (up)
    assert fz[2] > fz[3] > fz[4]  # and harder the deeper the command


def test_stop_if_halts_a_motion_into_the_table(cell):
    robot = cell.robot
    robot.close()
    assert robot.move_to_pose(tcp_down(0.5, 0.0, 0.05), 1.0).completed
    robot.tare()
    res = robot.move_to_pose(tcp_down(0.5, 0.0, 0.0), 2.0, stop_if=lambda: np.linalg.norm(robot.ft_reading()[0]) > 20)
    assert not res.completed and res.reason == "stopped"
    robot.step_control(30)
    tip_z = robot.T_world_tcp()[2, 3] - robot.spec.fingertip_below_tcp_m
    assert -1e-3 < tip_z < 2e-3  # stopped at the table surface


def test_cell_calls_frame_hooks_at_the_camera_rate_during_robot_motions(cell):
    times = []
    cell.add_frame_hook(lambda c: times.append(c.t_s))
    cell.step_seconds(0.5)
    cell.robot.move_joints(cell.robot.ik(tcp_down(0.6, 0.2, 0.2)), duration_s=0.5)
    assert len(times) == 30
    assert_allclose(np.diff(times), 1 / 30, atol=1e-9)


def test_cell_without_robot_and_config_validation():
    with Cell(CellConfig(with_robot=False, camera=CameraConfig(renderer="tiny"))) as c:
        assert c.robot is None
        body = c.add_part("gear0", G.make_T(np.eye(3), [0.5, 0.0, 0.0]))
        c.step_seconds(0.5)
        assert_allclose(c.T_world("gear0")[:3, 3], [0.5, 0.0, 0.0], atol=1e-3)
        assert c.bodies["gear0"] == body
        json.dumps(c.cfg.to_json_dict())  # the resolved config can be saved beside outputs
    with pytest.raises(ValueError, match="must divide"):
        CellConfig(camera=CameraConfig(fps=25.0))


@pytest.mark.parametrize("part, z_grasp", [("gear1", 0.017), ("shaft1", 0.03)])
def test_a_grasped_part_is_centred_and_does_not_creep_in_the_hand(cell, part, z_grasp):
    # Regression: with 20 solver iterations or 40 N the fingers closed asymmetrically and the part
    # shifted 1-2 mm between the pads while lifting.
    robot = cell.robot
    cell.add_part(part, G.make_T(np.eye(3), [0.5, 0.003, 0.0]))  # 3 mm off the TCP across the jaws
    assert robot.move_to_pose(tcp_down(0.5, 0.0, z_grasp + 0.1), 1.0).completed
    assert robot.move_to_pose(tcp_down(0.5, 0.0, z_grasp), 1.0).completed
    assert robot.close()
    T_tcp_part = G.invert(robot.T_world_tcp()) @ cell.T_world(part)
    assert abs(T_tcp_part[1, 3]) < 3e-4  # pushed to the centre line by the symmetric jaws (chamfered shaft: 0.24 mm)
    assert robot.move_to_pose(tcp_down(0.5, 0.0, 0.2), 1.0).completed
    robot.step_control(120)
    T_after = G.invert(robot.T_world_tcp()) @ cell.T_world(part)
    assert np.linalg.norm(T_after[:3, 3] - T_tcp_part[:3, 3]) < 3e-4  # shaft1 finishes centring: 0.25 mm
    assert G.rotation_distance(T_after[:3, :3], T_tcp_part[:3, :3]) < math.radians(0.6)  # shaft1 straightens 0.44°
