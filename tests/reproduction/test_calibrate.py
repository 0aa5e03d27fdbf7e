"""Hand–eye calibration (pipeline/reproduction/calibrate.py): the solver on exact and noisy synthetic views, and
the whole procedure in the simulated cell (the board on the gripper, the camera's frames, the robot's motions),
scored against the simulator's true camera pose."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pipeline import geometry as G
from pipeline.errors import UserError
from pipeline.reproduction.calibrate import CalibrationConfig, plan_views, run_calibrate, solve
from pipeline.sim.camera import DEFAULT_EYE, DEFAULT_TARGET, look_at
from pipeline.sim.marker import board_T_tcp

T_BASE_CAM = look_at(DEFAULT_EYE, DEFAULT_TARGET)


def _views(noise_deg=0.0, noise_m=0.0, seed=0):
    rng = np.random.default_rng(seed)
    T_tcp = plan_views(CalibrationConfig(), T_BASE_CAM, rng)
    X = board_T_tcp()
    T_board = [G.invert(T_BASE_CAM) @ T @ X @ G.make_T(G.rotvec_to_R(rng.normal(0, math.radians(noise_deg), 3)),
                                                          rng.normal(0, noise_m, 3)) for T in T_tcp]
    return T_tcp, T_board


def test_the_solver_finds_the_camera_from_exact_views_with_no_residual():
    T, res_mm, res_deg = solve(*_views())
    np.testing.assert_allclose(T, T_BASE_CAM, atol=1e-6)
    assert res_mm < 1e-3 and res_deg < 1e-4


def test_the_solver_averages_noisy_views_and_reports_their_spread():
    T, res_mm, res_deg = solve(*_views(noise_deg=0.1, noise_m=0.0005, seed=2))
    assert 1000 * np.linalg.norm(T[:3, 3] - T_BASE_CAM[:3, 3]) < 2.0
    assert math.degrees(G.rotation_distance(T[:3, :3], T_BASE_CAM[:3, :3])) < 0.2
    assert 0.2 < res_mm < 3.0 and 0.02 < res_deg < 0.5  # the noise shows in the residual


def test_the_views_turn_the_board_to_the_camera_and_tilt_it():
    views = plan_views(CalibrationConfig(), T_BASE_CAM, np.random.default_rng(0))
    n = np.asarray(CalibrationConfig().board_normal_tcp) / np.linalg.norm(CalibrationConfig().board_normal_tcp)
    for T in views:
        to_cam = T_BASE_CAM[:3, 3] - T[:3, 3]
        assert (T[:3, :3] @ n) @ to_cam / np.linalg.norm(to_cam) > math.cos(math.radians(70))  # faces it
    tilts = [math.degrees(G.rotation_distance(views[0][:3, :3], T[:3, :3])) for T in views]
    assert max(tilts) > 20  # rotations about more than one axis, large enough to be informative


def test_calibration_in_the_simulated_cell_finds_the_true_camera(tmp_path):
    r = run_calibrate(tmp_path / "cal", seed=11, poses=10, progress=False)
    assert r["views"] == 10 and not r["skipped"]
    assert r["prior_off_mm"] > 5  # it started from a tape-measured guess...
    assert r["error_mm"] < 2.0 and r["error_deg"] < 0.25  # ...and ended at the truth
    cam = json.loads((tmp_path / "cal" / "camera.json").read_text())
    assert np.asarray(cam["T_base_cam"]).shape == (4, 4) and cam["fx"] > 0
    assert json.loads((tmp_path / "cal" / "calibration.json").read_text())["error_mm"] == r["error_mm"]


def test_too_few_poses_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="at least 3"):
        run_calibrate(tmp_path / "cal", poses=2, progress=False)
    assert not (tmp_path / "cal").exists()


def test_the_table_seen_with_a_tilted_calibration_is_levelled_back():
    """A calibration 0.8° off and 4 mm high shows the table tilted and lifted; its plane (Open3D RANSAC on the
    depth camera's points) turns and moves the camera pose back to within 0.05° of level and 0.5 mm of the table's
    height; a turn about the vertical is left as it was (the table looks the same under it)."""
    from pipeline.reproduction.calibrate import table_correction
    from pipeline.sim.camera import CameraConfig
    from pipeline.sim.cell import Cell, CellConfig
    from pipeline.sim.realism import WORK_AREA_CENTRE_M

    tilt = G.axis_angle_to_R(np.array([1.0, 1.0, 0.0]) / math.sqrt(2), math.radians(0.8))
    yaw = G.axis_angle_to_R(np.array([0.0, 0.0, 1.0]), math.radians(0.5))
    c = np.asarray(WORK_AREA_CENTRE_M)
    E = G.make_T(yaw @ tilt, c - yaw @ tilt @ c + [0.002, -0.001, 0.004])
    with Cell(CellConfig(camera=CameraConfig(width=320, height=240, fx=300, fy=300), calibration_error=E,
                         with_robot=False)) as cell:
        told = np.asarray(cell.camera_json()["T_base_cam"], float)
        true = np.asarray(cell.true_camera_json()["T_base_cam"], float)
        frame = cell.render()
    K = G.intrinsics_matrix(300, 300, 159.5, 119.5)
    pts = G.transform_points(told, G.depth_to_points(K, frame.depth_m)[frame.depth_m > 0])
    T_fix, info = table_correction(pts)
    assert T_fix is not None and 0.6 < info["tilt_deg"] < 1.0
    fixed = T_fix @ told
    # level again: the camera's view of "up" agrees with the truth's within 0.05°
    up_err = math.degrees(math.acos(np.clip((fixed[:3, :3].T @ [0, 0, 1]) @ (true[:3, :3].T @ [0, 0, 1]), -1, 1)))
    assert up_err < 0.05
    p_table = np.array([0.55, 0.08, 0.0])  # a table point under the work area, seen with the fixed pose
    seen = G.transform_points(fixed @ G.invert(true), p_table)
    assert abs(seen[2]) < 0.0005
    # the yaw stays: the whole error's rotation is not undone
    assert math.degrees(float(G.rotation_distance(fixed[:3, :3], true[:3, :3]))) == pytest.approx(0.5, abs=0.1)
    none, why = table_correction(pts[:100])
    assert none is None and "points" in why["reason"]
