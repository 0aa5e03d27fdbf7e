"""The real cell's imperfections (pipeline/sim/realism.py): a calibration error drawn within its bounds about the
work area, told to the pipeline but not to the renderer; a real F/T sensor per case; the ideal cell without them."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pipeline import geometry as G
from pipeline.reproduction.scenarios import build_case
from pipeline.sim.camera import CameraConfig
from pipeline.sim.cell import Cell, CellConfig
from pipeline.sim.realism import WORK_AREA_CENTRE_M, CalibrationError, ImageModel, RealCell, calibration_error_size

T_TRUE = np.asarray(CameraConfig().to_json_dict()["T_base_cam"], float)
TINY = CameraConfig(width=64, height=48, fx=60, fy=60, renderer="tiny")


def test_a_drawn_error_stays_within_its_bounds_at_the_work_area_and_is_the_seeds_own():
    cal = CalibrationError(max_shift_mm=5.0, max_rotation_deg=1.0)
    sizes = [calibration_error_size(cal.draw(s) @ T_TRUE, T_TRUE) for s in range(200)]
    assert max(e["work_area_mm"] for e in sizes) <= 5.0 + 1e-6  # the shift, where the board was shown
    assert max(e["rotation_deg"] for e in sizes) <= 1.0 + 1e-6
    # magnitudes uniform: the bounds are reached, not only approached by the tail
    assert max(e["rotation_deg"] for e in sizes) > 0.95 and max(e["work_area_mm"] for e in sizes) > 4.75
    # a turn about the work area moves the camera, 0.9 m away, by ~16 mm per degree
    big = max(sizes, key=lambda e: e["rotation_deg"])
    assert big["camera_centre_mm"] > 10.0
    np.testing.assert_array_equal(cal.draw(7), cal.draw(7))
    assert not np.allclose(cal.draw(7), cal.draw(8))


def test_a_turn_about_the_camera_centre_keeps_the_camera_within_the_shift():
    cal = CalibrationError(max_shift_mm=5.0, max_rotation_deg=1.0, pivot_base_m=None)
    for s in range(50):
        e = calibration_error_size(cal.draw(s, T_TRUE) @ T_TRUE, T_TRUE)
        assert e["camera_centre_mm"] <= 5.0 + 1e-6
    with pytest.raises(ValueError, match="needs the true"):
        cal.draw(0)


def test_the_pipeline_is_told_the_calibrated_pose_and_the_camera_renders_from_the_true_one():
    E = CalibrationError().draw(3)
    with Cell(CellConfig(camera=TINY, calibration_error=E, with_robot=False)) as cell, \
            Cell(CellConfig(camera=TINY, with_robot=False)) as ideal:
        told = np.asarray(cell.camera_json()["T_base_cam"], float)
        true = np.asarray(cell.true_camera_json()["T_base_cam"], float)
        np.testing.assert_allclose(true, np.asarray(ideal.camera_json()["T_base_cam"], float))
        np.testing.assert_allclose(told, E @ true)
        # a point at the work area's centre, seen by the camera and placed in the base frame with the told pose
        p = np.asarray(WORK_AREA_CENTRE_M)
        p_cam = G.transform_points(G.invert(true), p)
        off = np.linalg.norm(G.transform_points(told, p_cam) - p)
        assert 0 < off <= 0.005 + 1e-9
        np.testing.assert_array_equal(cell.render().rgb, ideal.render().rgb)


def test_a_case_in_the_real_cell_has_its_own_calibration_error_and_wrist_sensor():
    a, b = build_case(7000, settle_s=0.0), build_case(7001, settle_s=0.0)
    ideal = build_case(7000, settle_s=0.0, real=RealCell.ideal())
    try:
        for case in (a, b):
            assert case.cell.cfg.calibration_error is not None
            assert case.cell.cfg.robot.ft_model is not None and case.cell.cfg.robot.ft_model.seed == case.seed
            assert case.cell.cfg.image == ImageModel()
        assert not np.allclose(a.cell.camera_json()["T_base_cam"], b.cell.camera_json()["T_base_cam"])
        assert ideal.cell.cfg.calibration_error is None and ideal.cell.cfg.robot.ft_model is None
        assert ideal.cell.cfg.image is None
        np.testing.assert_allclose(ideal.cell.camera_json()["T_base_cam"], a.cell.true_camera_json()["T_base_cam"])
        # the same layout whichever cell it is in
        for name in ("gear0", "shaft1"):
            np.testing.assert_allclose(a.cell.T_world(name), ideal.cell.T_world(name), atol=1e-4)
    finally:
        for case in (a, b, ideal):
            case.cell.close()


def test_the_real_cell_says_what_it_models_and_the_ideal_one_that_it_is_ideal():
    real, ideal = RealCell().to_json(), RealCell.ideal().to_json()
    assert real["ideal"] is False and real["calibration"]["max_rotation_deg"] == 1.0 and "seed" not in real["ft"]
    assert ideal == {"ideal": True, "calibration": None, "ft": None, "image": None}
    assert real["image"]["dark_r"] == ImageModel().dark_r
    json.dumps(real)
    assert math.isclose(RealCell().ft_model(42).seed, 42)


def test_the_real_camera_loses_depth_on_dark_surfaces_and_its_exposure_drifts():
    """A black finger (0.1 bright) loses about half its depth pixels, a mid-grey part (0.5) and the table none; the
    colour's gain stays within its bound, changes over a few seconds and is the seed's own; the same seed and time
    give the same frame."""
    m = ImageModel()
    rgb = np.zeros((100, 200, 3), np.uint8)
    rgb[:, :100] = 26  # 0.10 of full scale
    rgb[:, 100:] = 128
    depth = np.full((100, 200), 0.9, np.float32)
    out_rgb, out_depth = m.apply(rgb, depth, 0.0, 7, np.random.default_rng(0))
    lost_dark, lost_grey = (out_depth[:, :100] == 0).mean(), (out_depth[:, 100:] == 0).mean()
    expected = m.dark_dropout * (1 - 0.102 / m.dark_r)
    assert abs(lost_dark - expected) < 0.03 and lost_grey == 0.0, (lost_dark, expected)
    np.testing.assert_array_equal(out_depth[out_depth > 0], np.float32(0.9))  # what is kept is not changed
    gains = [m.apply(rgb, depth, t, 7, np.random.default_rng(1))[0][:, 100:].mean() / 128 for t in np.arange(0, 6, 0.5)]
    assert max(gains) - min(gains) > m.exposure_gain and all(abs(g - 1) <= m.exposure_gain + 0.01 for g in gains)
    assert abs(m.apply(rgb, depth, 1.0, 8, np.random.default_rng(1))[0].mean()
               - m.apply(rgb, depth, 1.0, 7, np.random.default_rng(1))[0].mean()) > 0.5  # another cell, its own phase
    a = m.apply(rgb, depth, 2.0, 7, np.random.default_rng(3))
    b = m.apply(rgb, depth, 2.0, 7, np.random.default_rng(3))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    with pytest.raises(ValueError):
        ImageModel(dark_dropout=1.5)


def test_a_cell_with_the_image_model_renders_the_real_cameras_frame():
    with Cell(CellConfig(camera=TINY, image=ImageModel(), with_robot=False, seed=4)) as real, \
            Cell(CellConfig(camera=TINY, with_robot=False, seed=4)) as ideal:
        a, b = real.render(), ideal.render()
        assert a.rgb.shape == b.rgb.shape and not np.array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.seg, b.seg)
