"""Unit tests for pipeline.imitation.dmp: the Cartesian (position + unit-quaternion) DMP."""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline import geometry as G
from pipeline.imitation.dmp import CartesianDMP, DMPParams

DEG = np.pi / 180.0


def min_jerk(s):
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def reach_demo(n=201, duration=2.0, yaw_deg=40.0, start=(0.15, 0.05, 0.05), bow=(-0.01, 0.02, 0.03)):
    """A 2 s minimum-jerk reach with a bowed path, a yaw and a tilt bump: T (n,), Y (n, 7) pq."""
    T = np.linspace(0.0, duration, n)
    s = min_jerk(T / duration)
    P = np.outer(1.0 - s, start) + np.outer(np.sin(np.pi * s), bow)
    rotvec = np.outer(1.0 - s, [0.0, 0.0, yaw_deg * DEG]) + np.outer(np.sin(np.pi * s), [10 * DEG, 0.0, 0.0])
    return T, np.concatenate([P, G.R_to_quat(G.rotvec_to_R(rotvec))], axis=1)


def errors(Y, Y_ref):
    """Max position error (m) and max rotation angle (rad) between two (n, 7) pq trajectories."""
    return (np.linalg.norm(Y[:, :3] - Y_ref[:, :3], axis=1).max(),
            np.linalg.norm(G.quat_error(Y[:, 3:], Y_ref[:, 3:]), axis=1).max())


def pose(p, rotvec):
    return np.concatenate([p, G.R_to_quat(G.rotvec_to_R(np.asarray(rotvec, float)))])


@pytest.mark.parametrize("regression", ["lwr", "lstsq"])
def test_reproduces_demo_within_1mm_and_1deg(regression):
    T, Y = reach_demo()
    _, Y_out = CartesianDMP(regression=regression).imitate(T, Y).open_loop(T)
    pos, ang = errors(Y_out, Y)
    assert pos < 1e-3 and ang < 1 * DEG
    if regression == "lstsq":  # the global fit has no smoothing bias: an order of magnitude tighter
        assert pos < 1e-4 and ang < 0.1 * DEG


def test_converges_to_a_new_goal():
    T, Y = reach_demo()
    dmp = CartesianDMP().imitate(T, Y)
    goal = pose([0.02, 0.01, 0.0], [0.0, 0.0, 0.3])
    dmp.configure(start=pose([0.1, -0.1, 0.08], [0.0, 0.3, 1.0]), goal=goal)
    _, Y_out = dmp.open_loop(np.arange(0.0, 4.0 + 1e-9, 0.01))  # twice the demo's duration
    assert np.linalg.norm(Y_out[-1, :3] - goal[:3]) < 1e-4
    assert np.linalg.norm(G.quat_error(Y_out[-1, 3:], goal[3:])) < 0.01 * DEG
    assert np.all(np.isfinite(Y_out))


def test_step_by_step_equals_open_loop():
    T, Y = reach_demo()
    dmp = CartesianDMP().imitate(T, Y)
    _, Y_open = dmp.open_loop(T)
    dmp.reset()
    Y_step = np.array([dmp.y_.copy()] + [dmp.step()[0] for _ in range(len(T) - 1)])
    assert_allclose(Y_step, Y_open, atol=1e-12)


def test_quaternion_sign_flips_in_demo_do_not_matter():
    T, Y = reach_demo()
    flipped = Y.copy()
    signs = np.where(np.random.default_rng(0).random(len(T)) < 0.5, -1.0, 1.0)
    flipped[:, 3:] *= signs[:, None]
    a = CartesianDMP().imitate(T, Y)
    b = CartesianDMP().imitate(T, flipped)
    assert_allclose(b.weights_, a.weights_, atol=1e-9)


def test_antipodal_start_and_goal_signs_give_the_same_rotations():
    T, Y = reach_demo()
    dmp = CartesianDMP().imitate(T, Y)
    start, goal = pose([0.1, 0.1, 0.1], [0.0, 0.0, 1.2]), pose([0, 0, 0], [0.2, 0.0, -0.4])
    _, Y_a = dmp.configure(start=start, goal=goal).open_loop()
    start[3:] *= -1
    goal[3:] *= -1
    _, Y_b = dmp.configure(start=start, goal=goal).open_loop()
    pos, ang = errors(Y_b, Y_a)
    assert pos < 1e-12 and ang < 1e-9
    assert Y_b[0, 3:] @ start[3:] > 0  # the output keeps the start quaternion's sign ...
    assert np.all(np.sum(Y_b[1:, 3:] * Y_b[:-1, 3:], axis=1) > 0)  # ... and is continuous


@pytest.mark.parametrize("turn_deg, nudge_deg", [(180.0, 0.0), (180.0, 1e-5), (180.0, -1e-5), (200.0, 0.0)])
@pytest.mark.parametrize("goal_sign", [1.0, -1.0])
def test_half_turns_and_more_are_reproduced_in_the_demo_sense(turn_deg, nudge_deg, goal_sign):
    """At 180° both ways round are equally short, and a nudge of 1e-5° makes the other way the short
    one: the DMP must still turn as the demo did (and keep turning a 200° demo the long way)."""
    T, Y = reach_demo()
    yaw = -turn_deg * DEG * (1.0 - min_jerk(T / T[-1]))  # −turn → 0, turning in the +z sense
    Y[:, 3:] = G.R_to_quat(G.rotvec_to_R(np.outer(yaw, [0, 0, 1.0])))
    dmp = CartesianDMP().imitate(T, Y)
    start, goal = Y[0].copy(), Y[-1].copy()
    start[3:] = G.quat_mul(G.quat_exp([0, 0, 0.5 * nudge_deg * DEG]), start[3:])
    goal[3:] *= goal_sign
    _, Y_out = dmp.configure(start=start, goal=goal).open_loop(T)
    pos, ang = errors(Y_out, Y)
    assert pos < 1e-3 and ang < 1 * DEG
    mid = len(T) // 2
    assert_allclose(G.R_to_rotvec(G.quat_to_R(Y_out[mid, 3:])), [0, 0, yaw[mid]], atol=1 * DEG)


def test_start_equal_to_goal_along_an_axis_falls_back_to_unscaled_forcing():
    T = np.linspace(0.0, 2.0, 201)
    s = min_jerk(T / 2.0)
    bump = np.sin(np.pi * s) ** 2
    P = np.stack([0.2 * (1.0 - s), 0.03 * bump, 0.1 * bump], axis=1)  # y and z: out and back (g = y0)
    Y = np.concatenate([P, np.tile([1.0, 0, 0, 0], (len(T), 1))], axis=1)
    # lstsq so that the check is on the fallback, not on Eq. (9)'s smoothing of this sharp 10 cm lift.
    dmp = CartesianDMP(regression="lstsq").imitate(T, Y)
    assert list(dmp.scaled_) == [True, False, False, False, False, False]
    assert np.all(np.isfinite(dmp.weights_)) and np.abs(dmp.weights_).max() < 1e4
    _, Y_out = dmp.open_loop(T)
    assert errors(Y_out, Y)[0] < 0.5e-3
    # A new start: the unscaled z forcing keeps the demo's 10 cm lift instead of vanishing.
    _, Y_new = dmp.configure(start=[0.2, 0.05, 0.0, 1, 0, 0, 0], goal=[0, 0, 0, 1, 0, 0, 0]).open_loop(T)
    assert 0.09 < Y_new[:, 2].max() < 0.11


def test_goal_filtering_has_no_acceleration_jump():
    T, Y = reach_demo()
    new_goal = Y[-1] + np.array([0.05, -0.03, 0.02, 0, 0, 0, 0])

    def accelerations(alpha_g):
        dmp = CartesianDMP(alpha_g=alpha_g).imitate(T, Y)
        traj = [dmp.y_.copy()]
        for k in range(400):
            if k == 80:
                dmp.set_goal(new_goal)
            traj.append(dmp.step()[0])
        P = np.array(traj)[:, :3]
        return np.diff(P, 2, axis=0) / dmp.dt**2, P, dmp

    a_f, P_f, dmp = accelerations(12.5)
    a_j, _, _ = accelerations(None)
    jump_f = np.linalg.norm(np.diff(a_f, axis=0), axis=1)[75:85].max()
    jump_j = np.linalg.norm(np.diff(a_j, axis=0), axis=1)[75:85].max()
    # Unfiltered, the spring term α_y β_y (g − y) / τ² jumps with the goal; filtered, the goal moves only
    # a fraction 1 − exp(−α_g dt / τ) ≈ 6 % of the way in the first step, so the acceleration stays continuous.
    assert jump_f < 0.15 * jump_j
    assert jump_f < 3.0 * np.linalg.norm(np.diff(a_f, axis=0), axis=1)[65:78].max()  # like the steps before
    assert_allclose(dmp.goal_, new_goal, atol=1e-6)
    assert np.linalg.norm(P_f[-1] - new_goal[:3]) < 1e-3


def test_phase_stopping_slows_the_phase():
    T, Y = reach_demo()
    free = CartesianDMP(alpha_e=100.0).imitate(T, Y)
    held = CartesianDMP(alpha_e=100.0).imitate(T, Y)
    for _ in range(50):
        free.step(y_measured=free.y_)  # tracking perfectly: phase runs as open loop
        stuck = held.y_.copy()
        held.step(y_measured=stuck - np.array([0.05, 0, 0, 0, 0, 0, 0]))  # robot 5 cm behind
    x_open = np.exp(-free.alpha_x * 50 * free.dt / free.tau_)
    assert_allclose(free.x_, x_open, rtol=1e-12)
    assert held.x_ > x_open ** (1.0 / 5.0)  # 1 + α_e ε = 6: the phase runs ~6x slower


def test_params_round_trip_through_json():
    T, Y = reach_demo()
    dmp = CartesianDMP(n_weights=12, alpha_g=None, regression="lstsq").imitate(T, Y)
    d = json.loads(json.dumps(dmp.to_params().to_dict()))
    again = CartesianDMP.from_params(DMPParams.from_dict(d))
    assert again.settings() == dmp.settings()
    assert_allclose(again.weights_, dmp.weights_, rtol=0, atol=0)
    start, goal = pose([0.1, 0.0, 0.1], [0, 0, 0.5]), pose([0, 0.02, 0], [0, 0, 0])
    assert_allclose(again.configure(start, goal).open_loop()[1], dmp.configure(start, goal).open_loop()[1], atol=0)
    with pytest.raises(ValueError):
        DMPParams.from_dict({**d, "version": 2})


def test_bad_input_is_rejected_with_a_clear_error():
    T, Y = reach_demo()
    with pytest.raises(ValueError, match="n, 7"):
        CartesianDMP().imitate(T, Y[:, :6])
    with pytest.raises(ValueError, match="increasing"):
        CartesianDMP().imitate(T[::-1], Y)
    with pytest.raises(RuntimeError, match="not fitted"):
        CartesianDMP().open_loop()
    with pytest.raises(ValueError, match="regression"):
        CartesianDMP(regression="ridge")


def test_matches_movement_primitives_cartesian_dmp():
    """Same demo, gains, N_bf = 25, phase (x(τ) = 0.01) and dt as movement_primitives' CartesianDMP.

    The reference uses its Euler position step (its RK4 step runs one dt ahead of the demo, see
    pipeline/bench/dmp.py) and reproduces this demo to ~0.2 mm / 0.05°. Measured differences: our
    least-squares fit 0.18 mm / 0.05° (the two integrators), our Eq. (9) fit 0.65 mm / 0.16°
    (the smoothing bias of locally weighted regression with 25 bases). Tolerances: ~1.5x those.
    """
    from movement_primitives.dmp import CartesianDMP as MPCartesianDMP

    T, Y = reach_demo()
    ref = MPCartesianDMP(execution_time=T[-1], dt=0.01, n_weights_per_dim=25, alpha_y=25.0, beta_y=6.25)
    ref.imitate(T, Y)
    Y_ref = ref.open_loop(step_function="euler-cython")[1][: len(T)]
    for regression, tol_m, tol_deg in [("lstsq", 0.3e-3, 0.08), ("lwr", 1.0e-3, 0.25)]:
        ours = CartesianDMP(n_weights=25, alpha_y=25.0, beta_y=6.25, regression=regression).imitate(T, Y)
        pos, ang = errors(ours.open_loop(T)[1], Y_ref)
        assert pos < tol_m and ang < tol_deg * DEG, (regression, pos, ang / DEG)
