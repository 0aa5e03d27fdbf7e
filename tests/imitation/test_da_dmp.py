"""Unit tests for pipeline.imitation.da_dmp: DA-DMP (Eq. 17-20) and the path measures."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline import geometry as G
from pipeline.imitation.da_dmp import DADMP, path_length, rotate_demo, shape_error, signed_angle
from pipeline.imitation.dmp import CartesianDMP

DEG = np.pi / 180.0
Z = np.array([0.0, 0.0, 1.0])


def min_jerk(s):
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def place_demo(n=201, duration=2.0):
    """Lift, bowed transfer and descent onto a goal at (0.02, -0.01, 0): T (n,), Y (n, 7) pq."""
    T = np.linspace(0.0, duration, n)
    u = T / duration
    s = min_jerk(u)
    goal = np.array([0.02, -0.01, 0.0])
    start = goal + np.array([0.16, 0.05, -0.01])
    lateral = np.array([-0.05, 0.16, 0.0]) / np.hypot(0.05, 0.16)
    P = np.outer(1.0 - s, start) + np.outer(s, goal) + np.outer(np.sin(np.pi * s), 0.03 * lateral)
    P[:, 2] += 0.08 * np.sin(np.pi * min_jerk(u)) ** 2
    rotvec = np.outer(1.0 - s, [0.0, 0.0, 50 * DEG]) + np.outer(np.sin(np.pi * s), [8 * DEG, 0.0, 0.0])
    return T, np.concatenate([P, G.R_to_quat(G.rotvec_to_R(rotvec))], axis=1)


def test_signed_angle_is_correct_for_plus_and_minus_90_degrees():
    g = np.zeros(3)
    demo_start = np.array([0.2, 0.0, 0.1])
    assert signed_angle(demo_start, g, [0.0, 0.3, 0.0], g, Z) == pytest.approx(np.pi / 2)
    assert signed_angle(demo_start, g, [0.0, -0.3, 0.05], g, Z) == pytest.approx(-np.pi / 2)
    # The paper's arccos(N_z · N'_z) gives +90° for both: the sign is what atan2 adds.
    assert signed_angle(demo_start, g, [-0.1, 0.0, 0.0], g, Z) == pytest.approx(np.pi)
    # About a tilted axis, heights along the axis do not change the angle.
    n = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    R = G.axis_angle_to_R(n, 0.7)
    a = np.array([0.0, 0.2, 0.0]) + 0.3 * n
    assert signed_angle(a, g, R @ a + 0.1 * n, g, n) == pytest.approx(0.7)


def test_start_directly_above_the_goal_gives_angle_zero_and_the_plain_dmp():
    T, Y = place_demo()
    da = DADMP().fit(T, Y)
    goal = Y[-1]
    above = goal + np.array([0.0, 0.0, 0.12, 0, 0, 0, 0])
    assert da.angle(above, goal) == 0.0
    _, Y_da = da.plan(above, goal, T)
    assert da.angle_ == 0.0
    _, Y_plain = CartesianDMP().imitate(T, Y).configure(start=above, goal=goal).open_loop(T)
    assert_allclose(Y_da, Y_plain, atol=1e-12)
    # start == goal too (zero-length projection): no rotation defined, plain DMP, finite output
    _, Y_same = da.plan(goal, goal, T)
    assert da.angle_ == 0.0 and np.all(np.isfinite(Y_same))


def test_equals_plain_dmp_when_the_configuration_is_the_demos():
    T, Y = place_demo()
    da = DADMP().fit(T, Y)
    _, Y_da = da.plan(Y[0], Y[-1], T)
    _, Y_plain = CartesianDMP().imitate(T, Y).open_loop(T)
    assert da.angle_ == 0.0
    assert_allclose(Y_da, Y_plain, atol=1e-12)


@pytest.mark.parametrize("deg", [90.0, -120.0, 180.0])
def test_preserves_the_demo_shape_when_the_start_is_rotated(deg):
    T, Y = place_demo()
    goal = Y[-1]
    ref = rotate_demo(Y, deg * DEG, Z, goal[:3])
    da = DADMP().fit(T, Y)
    _, Y_da = da.plan(ref[0], goal, T)
    assert da.angle_ == pytest.approx(deg * DEG)
    _, Y_plain = CartesianDMP().imitate(T, Y).configure(start=ref[0], goal=goal).open_loop(T)
    err_da = shape_error(Y_da, ref)
    assert err_da < 1e-3  # what is left is the DMP's own reproduction error
    assert path_length(Y_da) == pytest.approx(path_length(CartesianDMP().imitate(T, Y).open_loop(T)[1]), rel=1e-6)
    if deg != 180.0:  # a 180° turn is a point reflection, which Eq. (7)'s per-axis scaling reproduces
        assert err_da < 0.2 * shape_error(Y_plain, ref)
    # With the goal orientation turned as well (the whole demo turned), orientations follow the turned demo.
    _, Y_all = da.plan(ref[0], ref[-1], T)
    assert np.linalg.norm(G.quat_error(Y_all[:, 3:], ref[:, 3:]), axis=1).max() < 1 * DEG
    assert_allclose(Y_all[:, :3], Y_da[:, :3], atol=1e-12)  # position and orientation systems are decoupled


def test_new_goal_elsewhere_is_reached_with_the_demos_heading():
    T, Y = place_demo()
    da = DADMP().fit(T, Y)
    goal = np.concatenate([[0.3, 0.2, 0.05], G.R_to_quat(G.rotvec_to_R([0, 0, 0.4]))])
    start = np.concatenate([[0.3, 0.4, 0.03], Y[0, 3:]])
    T_out, Y_out = da.plan(start, goal, np.arange(0.0, 4.0 + 1e-9, 0.01))
    assert da.angle_ == pytest.approx(signed_angle(Y[0], Y[-1], start, goal, Z))
    assert_allclose(Y_out[0], start, atol=1e-12)
    assert np.linalg.norm(Y_out[-1, :3] - goal[:3]) < 1e-4
    # the adapted demo starts in the new start's direction seen from the goal
    d_new = (start - goal)[:2] / np.linalg.norm((start - goal)[:2])
    d_adapted = (da.adapted_Y_[0] - da.adapted_Y_[-1])[:2]
    assert_allclose(d_adapted / np.linalg.norm(d_adapted), d_new, atol=1e-9)


def test_rotate_demo_turns_positions_about_the_goal_and_orientations_on_the_left():
    T, Y = place_demo()
    R = G.rot_z(0.6)
    out = rotate_demo(Y, 0.6, Z, Y[-1, :3])
    assert_allclose(out[-1, :3], Y[-1, :3], atol=1e-12)
    assert_allclose(out[:, :3] - Y[-1, :3], (Y[:, :3] - Y[-1, :3]) @ R.T, atol=1e-12)
    assert_allclose(G.quat_to_R(out[:, 3:]), R @ G.quat_to_R(Y[:, 3:]), atol=1e-12)


def test_axis_none_takes_the_goal_frames_z_axis():
    T, Y = place_demo()
    tilt = G.R_to_quat(G.rotvec_to_R([0.3, 0.0, 0.0]))
    Y[:, 3:] = G.quat_mul(tilt, Y[:, 3:])
    da = DADMP().fit(T, Y, axis=None)
    assert_allclose(da.axis_, G.quat_to_R(Y[-1, 3:])[:, 2], atol=1e-12)


def test_path_length_and_shape_error():
    line = np.stack([np.linspace(0, 0.3, 31), np.zeros(31), np.zeros(31)], axis=1)
    assert path_length(line) == pytest.approx(0.3)
    assert shape_error(line, line) == pytest.approx(0.0, abs=1e-15)
    # the same path sampled differently (and with another speed profile) has the same shape
    dense = np.stack([0.3 * min_jerk(np.linspace(0, 1, 97)), np.zeros(97), np.zeros(97)], axis=1)
    assert shape_error(dense, line) < 1e-6
    assert shape_error(line + [0.0, 0.01, 0.0], line) == pytest.approx(0.01)


def test_bad_axis_is_rejected():
    T, Y = place_demo()
    with pytest.raises(ValueError, match="axis"):
        DADMP().fit(T, Y, axis=(0.0, 0.0, 0.0))
    with pytest.raises(RuntimeError, match="not fitted"):
        DADMP().plan(Y[0], Y[-1])
