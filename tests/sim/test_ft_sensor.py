"""The wrist sensor model (pipeline/sim/ft_sensor.py) on the simulated UR5: a real sensor's rate, noise, drifting
zero, tool load and range — and the 10 N watch on it, without false stops in motion."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from pipeline import geometry as G
from pipeline.reproduction.motion import Servo
from pipeline.reproduction.safety import ForceMonitor
from pipeline.sim.camera import CameraConfig
from pipeline.sim.cell import Cell, CellConfig
from pipeline.sim.ft_sensor import FTSensor, FTSensorConfig
from pipeline.sim.robot import RobotConfig


def _cell(**ft) -> Cell:
    return Cell(CellConfig(robot=RobotConfig(ft_model=FTSensorConfig(**ft)),
                           camera=CameraConfig(width=64, height=48, fx=60, fy=60, renderer="tiny")))


def _readings(cell, seconds):
    out = []
    for _ in range(int(seconds / cell.robot.dt)):
        cell.robot.step_control()
        out.append(cell.robot.wrist_force())
    return np.asarray(out)


def test_at_rest_a_tared_sensor_reads_its_noise_at_its_own_rate():
    cell = _cell()
    try:
        cell.robot.step_control(10)
        cell.robot.tare()
        f = _readings(cell, 3.0)
        np.testing.assert_allclose(f.std(axis=0), [0.1, 0.1, 0.2], rtol=0.25)
        assert np.all(np.abs(f.mean(axis=0)) < 3 * np.array([0.1, 0.1, 0.2]))  # the zero is one sample's
        changes = np.count_nonzero(np.any(np.diff(f, axis=0) != 0, axis=1))
        assert changes == pytest.approx(3.0 * 100, abs=3)  # 100 samples/s, held between them
    finally:
        cell.close()


def test_the_zero_drifts_after_a_tare_and_a_new_tare_removes_it():
    cell = _cell(drift_n_per_sqrt_s=1.0, noise_n=(0.0, 0.0, 0.0))
    try:
        cell.robot.tare()
        drifted = _readings(cell, 4.0)[-1]
        assert np.linalg.norm(drifted) > 0.5  # ~1 N/√s over 4 s
        cell.robot.tare()
        assert np.linalg.norm(cell.robot.wrist_force()) < 1e-9
    finally:
        cell.close()


def test_the_tool_weighs_on_the_sensor_and_pushes_with_its_inertia():
    cell = _cell(noise_n=(0.0, 0.0, 0.0), drift_n_per_sqrt_s=0.0, offset_n=0.0)
    try:
        r = cell.robot
        r.step_control(5)
        raw = r.wrist_force()  # untared: the gripper's own weight, along the sensor's axes
        assert np.linalg.norm(raw) == pytest.approx(r._ft.mass * 9.81, rel=1e-3)
        r.tare()
        mon = ForceMonitor(r, 10.0)
        mon.rebase("transport")
        servo = Servo(r, mon)
        raw = []
        r.add_control_hook(lambda: raw.append(r.wrist_force()))
        T = r.fk() @ G.make_T(np.eye(3), [0.25, 0.0, 0.0])
        assert servo.joint_move(T) == "ok" and not mon.hit  # a fast move is no collision...
        raw_peak = np.linalg.norm(np.asarray(raw) - raw[0], axis=1).max()
        assert 0.3 < raw_peak < 5.0  # ...though the tool's inertia shows in the reading
        assert max(mon.trace.delta_n) < 0.5 * raw_peak  # and the watch takes it out
    finally:
        cell.close()


def _watched_without_noise():
    """A cell whose sensor has neither noise nor drift, its watch tared at rest: (cell, robot, watch, servo)."""
    cell = _cell(noise_n=(0.0, 0.0, 0.0), drift_n_per_sqrt_s=0.0)
    r = cell.robot
    r.step_control(5)
    mon = ForceMonitor(r, 10.0)
    mon.rebase("transport")
    return cell, r, mon, Servo(r, mon)


def _servo_at(servo, r, T0, v_m_s: float, seconds: float):
    """Targets along +x of the base at ``v_m_s``, one per control period, then held: an abrupt stop."""
    for k in range(int(seconds / r.dt)):
        T = T0.copy()
        T[0, 3] += v_m_s * r.dt * (k + 1)
        servo.tick(T)
    return T


def test_the_tools_inertia_is_no_contact_but_a_push_still_is():
    """An arm stopped dead from 0.4 m/s brakes at well over 10 m/s²: the 1 kg gripper's inertia alone reads more
    than the 10 N threshold, which the watch takes out; driven slowly into a box, the gripper still stops on it."""
    cell, r, mon, servo = _watched_without_noise()
    try:
        raw = []
        r.add_control_hook(lambda: raw.append(r.wrist_force()))
        T = _servo_at(servo, r, r.fk(), 0.4, 0.4)
        for _ in range(30):
            servo.tick(T)
        assert np.linalg.norm(np.asarray(raw) - raw[0], axis=1).max() > 10.0  # the reading as it comes
        assert not mon.hit and max(mon.trace.delta_n) < 5.0
        # a fixed wall ahead of the fingers, the arm driven into it at 5 cm/s: a contact all the same
        tip = r.fk()[:3, 3] + np.array([0.0, 0.0, -0.01])
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.01, 0.15, 0.05], physicsClientId=cell.client)
        p.createMultiBody(0, col, -1, (tip + [0.08, 0.0, 0.0]).tolist(), physicsClientId=cell.client)
        _servo_at(servo, r, T, 0.05, 2.0)
        assert mon.hit
    finally:
        cell.close()


def test_a_tilted_tools_weight_is_no_contact_but_a_push_still_is():
    """Tared upright, the tool tilted 12° (to hold a part seen leaning in the pads upright over its seat): the 1 kg
    gripper's weight now pulls 2 N along the sensor's side, which the watch takes out; a push on the fingers still
    reads as one."""
    cell, r, mon, servo = _watched_without_noise()
    try:
        raw0 = r.wrist_force()
        T0 = r.fk()
        R = G.axis_angle_to_R([1.0, 0.0, 0.0], math.radians(12.0))
        for k in range(1, 241):  # over 2 s, then held
            T = T0.copy()
            T[:3, :3] = G.axis_angle_to_R([1.0, 0.0, 0.0], math.radians(12.0) * min(1.0, k / 180)) @ T0[:3, :3]
            servo.tick(T)
        assert np.linalg.norm(r.wrist_force() - raw0) > 1.5  # the reading as it comes: the weight turned
        assert mon.last_delta_n < 0.3 and not mon.hit, mon.last_delta_n
        np.testing.assert_allclose(r.fk()[:3, :3], R @ T0[:3, :3], atol=0.01)
        # a fixed wall beside the fingers, the arm driven into it: a contact all the same
        tip = r.fk()[:3, 3]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.01, 0.15, 0.05], physicsClientId=cell.client)
        p.createMultiBody(0, col, -1, (tip + [0.08, 0.0, 0.0]).tolist(), physicsClientId=cell.client)
        _servo_at(servo, r, r.fk(), 0.05, 2.0)
        assert mon.hit
    finally:
        cell.close()


def test_each_axis_saturates_at_the_sensors_range():
    s = FTSensor(FTSensorConfig(noise_n=(0.0, 0.0, 0.0), offset_n=0.0, saturation_n=300.0), tool_mass_kg=0.0)
    f = s.read(0.0, np.array([500.0, -20.0, -900.0]), np.eye(3), np.zeros(3))
    np.testing.assert_allclose(f, [300.0, -20.0, -300.0])
    np.testing.assert_allclose(s.read(0.001, np.zeros(3), np.eye(3), np.zeros(3)), f)  # held until the next sample
