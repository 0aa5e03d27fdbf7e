"""Property tests for pipeline.geometry (seeded random loops, round trips)."""

import numpy as np
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from pipeline import geometry as G

RNG = np.random.default_rng(0)


def random_T(n: int) -> np.ndarray:
    R = Rotation.random(n, random_state=1).as_matrix()
    return G.make_T(R, RNG.normal(size=(n, 3)))


def test_invert_and_compose_round_trip():
    T = random_T(50)
    assert_allclose(G.compose(T, G.invert(T)), np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    assert_allclose(G.invert(G.invert(T)), T, atol=1e-12)
    assert_allclose(G.invert(T), np.linalg.inv(T), atol=1e-10)


def test_transform_points_matches_matrix_product():
    T = random_T(1)[0]
    p = RNG.normal(size=(20, 3))
    ph = np.c_[p, np.ones(20)] @ T.T
    assert_allclose(G.transform_points(T, p), ph[:, :3], atol=1e-12)
    assert_allclose(G.transform_points(T, p[0]), ph[0, :3], atol=1e-12)


def test_quaternion_matrix_round_trip_scalar_first():
    q = G.quat_normalize(RNG.normal(size=(100, 4)))
    q = np.where(q[:, :1] < 0, -q, q)
    assert_allclose(G.R_to_quat(G.quat_to_R(q)), q, atol=1e-10)
    # scalar first: identity is (1, 0, 0, 0); 90° about z is (cos45, 0, 0, sin45)
    assert_allclose(G.R_to_quat(np.eye(3)), [1, 0, 0, 0], atol=1e-12)
    assert_allclose(G.R_to_quat(G.rot_z(np.pi / 2)), [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-12)


def test_R_to_quat_matches_scipy_including_half_turns():
    """Shepperd's pivoting: every branch (trace, x, y or z largest), half turns about each axis, w >= 0."""
    from scipy.spatial.transform import Rotation

    R = np.concatenate([Rotation.random(500, random_state=3).as_matrix(), np.diag([1.0, -1, -1])[None],
                        np.diag([-1.0, 1, -1])[None], np.diag([-1.0, -1, 1])[None], G.rot_z(np.pi)[None]])
    q = G.R_to_quat(R)
    ref = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    same = np.minimum(np.abs(q - ref).max(axis=1), np.abs(q + ref).max(axis=1))  # w = 0: either sign
    assert same.max() < 1e-12 and (q[:, 0] >= 0).all()
    assert G.R_to_quat(R.reshape(2, -1, 3, 3)).shape == (2, (len(R)) // 2, 4)


def test_quat_mul_matches_matrix_product():
    q1 = G.quat_normalize(RNG.normal(size=(30, 4)))
    q2 = G.quat_normalize(RNG.normal(size=(30, 4)))
    assert_allclose(G.quat_to_R(G.quat_mul(q1, q2)), G.quat_to_R(q1) @ G.quat_to_R(q2), atol=1e-10)


def test_quat_log_exp_round_trip_including_near_zero_and_near_pi():
    for angle in [0.0, 1e-12, 1e-8, 1e-4, 0.3, 1.5, np.pi - 1e-6, np.pi]:
        axis = RNG.normal(size=3)
        axis /= np.linalg.norm(axis)
        u = axis * angle / 2  # log of a rotation by `angle` has norm angle/2
        q = G.quat_exp(u)
        assert_allclose(np.linalg.norm(q), 1.0, atol=1e-12)
        assert_allclose(G.quat_exp(G.quat_log(q)), q, atol=1e-9)
        assert_allclose(G.quat_log(q), u, atol=1e-7)
        assert np.all(np.isfinite(G.quat_log(q)))


def test_quat_error_is_short_way_and_sign_invariant():
    q = G.quat_normalize(RNG.normal(size=(40, 4)))
    qg = G.quat_normalize(RNG.normal(size=(40, 4)))
    e = G.quat_error(qg, q)
    assert np.all(np.linalg.norm(e, axis=1) <= np.pi + 1e-9)
    assert_allclose(G.quat_error(-qg, q), e, atol=1e-9)
    # exp(e/2) * q == qg (up to sign)
    back = G.quat_mul(G.quat_exp(e / 2), q)
    dots = np.abs(np.sum(back * qg, axis=1))
    assert_allclose(dots, 1.0, atol=1e-9)
    assert_allclose(np.linalg.norm(e, axis=1), G.rotation_distance(G.quat_to_R(q), G.quat_to_R(qg)), atol=1e-7)


def test_slerp_endpoints_and_midpoint():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = G.R_to_quat(G.rot_z(1.0))
    out = G.slerp(q0, q1, [0.0, 0.5, 1.0])
    assert_allclose(np.abs(np.sum(out[0] * q0)), 1.0, atol=1e-12)
    assert_allclose(np.abs(np.sum(out[2] * q1)), 1.0, atol=1e-12)
    assert_allclose(G.rotation_distance(np.eye(3), G.quat_to_R(out[1])), 0.5, atol=1e-12)


def test_quat_make_continuous_removes_sign_flips():
    q = G.R_to_quat(G.rot_z(np.linspace(0, 6, 50)))
    q[::3] *= -1
    qc = G.quat_make_continuous(q)
    assert np.all(np.sum(qc[1:] * qc[:-1], axis=1) > 0)


def test_rotation_about_axis_and_tilt():
    T = G.make_T(np.eye(3), [1.0, 0, 0])
    Tr = G.rotate_about_axis(T, [0, 0, 1], np.pi / 2, [0, 0, 0])
    assert_allclose(Tr[:3, 3], [0, 1, 0], atol=1e-12)
    R_tilt = G.axis_angle_to_R([1, 0, 0], 0.1)
    assert_allclose(G.axis_tilt(np.eye(3), R_tilt @ G.rot_z(2.0)), 0.1, atol=1e-12)


def test_projection_round_trip_pi_inverse():
    K = G.intrinsics_matrix(600.0, 610.0, 320.0, 240.0)
    X = np.c_[RNG.uniform(-0.3, 0.3, (100, 2)), RNG.uniform(0.3, 2.0, 100)]
    uv = G.project(K, X)
    assert_allclose(G.backproject(K, uv, X[:, 2]), X, atol=1e-12)
    uv2 = RNG.uniform(0, 640, (10, 2))
    d = RNG.uniform(0.5, 1.5, 10)
    assert_allclose(G.project(K, G.backproject(K, uv2, d)), uv2, atol=1e-9)
    assert np.all(np.isnan(G.project(K, np.array([0.1, 0.1, -1.0]))))


def test_depth_to_points_plane():
    K = G.intrinsics_matrix(500.0, 500.0, 32.0, 24.0)
    pts = G.depth_to_points(K, np.full((48, 64), 0.8))
    assert pts.shape == (48, 64, 3)
    assert_allclose(pts[..., 2], 0.8)
    assert_allclose(pts[24, 32], [0, 0, 0.8])


def test_pose_vector_round_trip():
    T = random_T(10)
    assert_allclose(G.pq_to_T(G.T_to_pq(T)), T, atol=1e-10)


def test_align_axis_turns_the_least():
    R = G.axis_angle_to_R([1, 0, 0], np.radians(20)) @ G.rot_z(0.7)
    A = G.align_axis(R, [0, 0, 1])
    assert_allclose(A[:, 2], [0, 0, 1], atol=1e-12)
    assert np.isclose(G.rotation_distance(A, R), np.radians(20), atol=1e-9)  # only the tilt removed
    assert_allclose(G.align_axis(A, [0, 0, 1]), A, atol=1e-12)
