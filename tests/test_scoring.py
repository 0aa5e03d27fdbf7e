"""Success criterion of DESIGN.md (2 mm lateral, 2 mm height, 3° tilt) on synthetic poses."""

import math

import numpy as np
import pytest

from pipeline import geometry as G
from pipeline.product import load_assembly
from pipeline.scoring import score_pose

MOUNTED = load_assembly().parts["gear1"].T_ref_part


def _moved(dx=0.0, dy=0.0, dz=0.0, tilt_deg=0.0, yaw=0.0):
    R = G.axis_angle_to_R([1.0, 0.0, 0.0], math.radians(tilt_deg)) @ G.rot_z(yaw)
    return MOUNTED @ G.make_T(R, [dx, dy, dz])


def test_exact_pose_succeeds_and_yaw_is_free():
    s = score_pose(MOUNTED, MOUNTED)
    assert s.success and s.lateral_mm == pytest.approx(0) and s.tilt_deg == pytest.approx(0, abs=1e-6)
    assert score_pose(_moved(yaw=0.7), MOUNTED).success  # yaw is not part of the criterion


@pytest.mark.parametrize("kw, ok", [
    (dict(dx=0.0019), True), (dict(dx=0.0021), False), (dict(dx=0.0015, dy=0.0015), False),
    (dict(dz=0.0019), True), (dict(dz=-0.0021), False), (dict(dz=0.0035), False),
    (dict(tilt_deg=2.9), True), (dict(tilt_deg=3.1), False)])
def test_each_tolerance_is_applied(kw, ok):
    assert score_pose(_moved(**kw), MOUNTED).success is ok


def test_errors_are_reported_in_mm_and_degrees():
    s = score_pose(_moved(dx=0.003, dz=-0.004, tilt_deg=1.0), MOUNTED)
    assert s.lateral_mm == pytest.approx(3.0, abs=1e-6)
    assert s.height_mm == pytest.approx(-4.0, abs=1e-6)
    assert s.position_error_mm == pytest.approx(5.0, abs=1e-6)
    assert s.tilt_deg == pytest.approx(1.0, abs=1e-6)
    assert set(s.to_dict()) == {"success", "lateral_mm", "height_mm", "tilt_deg", "position_error_mm"}


def test_bad_input_is_refused():
    with pytest.raises(ValueError):
        score_pose(np.eye(3), MOUNTED)
    with pytest.raises(ValueError):
        score_pose(np.full((4, 4), np.nan), MOUNTED)
