"""Rigid-body geometry: SE(3), unit quaternions, SO(3) distances, pinhole camera.

    >>> import numpy as np
    >>> from pipeline import geometry as G
    >>> T_cam_part = G.make_T(G.rotvec_to_R([0, 0, np.pi / 2]), [0.1, 0.0, 0.8])
    >>> G.project(K, T_cam_part[:3, 3])          # Eq. (2) of the reference paper

Conventions (one place for the whole code base):

* Transforms are 4x4 homogeneous matrices named ``T_a_b``: the pose of frame *b* expressed in
  frame *a*, so ``p_a = T_a_b @ p_b`` and ``T_a_c = T_a_b @ T_b_c``.
* Quaternions are **scalar first**, ``q = (w, x, y, z)``, unit norm, as in pytransform3d and
  movement_primitives. scipy's ``Rotation`` uses scalar last; the conversion lives only here.
* A pose as a vector is ``pq = (x, y, z, qw, qx, qy, qz)``, shape (7,) or (n, 7).
* Every function accepts a single item or a leading batch dimension and is vectorised.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation, Slerp

_EPS = 1e-12
GRAVITY = np.array([0.0, 0.0, -9.81])  # m/s², in a frame with z up (the robot base, the world)


# --------------------------------------------------------------------------- SE(3)
def make_T(R: ArrayLike, t: ArrayLike) -> np.ndarray:
    """Homogeneous transform from rotation(s) ``R`` (..., 3, 3) and translation(s) ``t`` (..., 3)."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert(T: ArrayLike) -> np.ndarray:
    """Inverse of rigid transform(s) (..., 4, 4) using R^T, -R^T t (no general matrix inverse)."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def compose(*Ts: ArrayLike) -> np.ndarray:
    """Product ``T_1 @ T_2 @ ...`` of transforms (broadcast over leading dimensions)."""
    out = np.asarray(Ts[0], dtype=float)
    for T in Ts[1:]:
        out = out @ np.asarray(T, dtype=float)
    return out


def transform_points(T: ArrayLike, p: ArrayLike) -> np.ndarray:
    """Apply transform(s) (..., 4, 4) to points (..., n, 3) or (..., 3)."""
    T = np.asarray(T, dtype=float)
    p = np.asarray(p, dtype=float)
    if p.ndim == 1:
        return T[..., :3, :3] @ p + T[..., :3, 3]
    return p @ np.swapaxes(T[..., :3, :3], -1, -2) + T[..., None, :3, 3]


def rot_z(angle: ArrayLike) -> np.ndarray:
    """Rotation matrix (..., 3, 3) about +Z by ``angle`` radians (Eq. 18 of the reference paper)."""
    return axis_angle_to_R(np.array([0.0, 0.0, 1.0]), angle)


def axis_angle_to_R(axis: ArrayLike, angle: ArrayLike) -> np.ndarray:
    """Rotation about ``axis`` (3,) or (..., 3) by ``angle`` (...) radians, right-handed."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.asarray(angle, dtype=float)
    return rotvec_to_R(axis * angle[..., None])


def rotate_about_axis(T: ArrayLike, axis: ArrayLike, angle: float, point: ArrayLike) -> np.ndarray:
    """Rotate pose(s) ``T`` by ``angle`` about the line through ``point`` with direction ``axis``."""
    R = axis_angle_to_R(axis, angle)
    point = np.asarray(point, dtype=float)
    T_shift = make_T(R, point - R @ point)
    return T_shift @ np.asarray(T, dtype=float)


# --------------------------------------------------------------------------- SO(3)
def rotvec_to_R(rotvec: ArrayLike) -> np.ndarray:
    """Rotation vector(s) (..., 3) → rotation matrices (..., 3, 3); the SO(3) exponential."""
    rotvec = np.asarray(rotvec, dtype=float)
    flat = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix()
    return flat.reshape(rotvec.shape[:-1] + (3, 3))


def R_to_rotvec(R: ArrayLike) -> np.ndarray:
    """Rotation matrices (..., 3, 3) → rotation vectors (..., 3); the SO(3) logarithm."""
    R = np.asarray(R, dtype=float)
    flat = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec()
    return flat.reshape(R.shape[:-2] + (3,))


def rotation_distance(R_a: ArrayLike, R_b: ArrayLike) -> np.ndarray:
    """Geodesic angle (radians, in [0, π]) between rotations (..., 3, 3)."""
    R_a = np.asarray(R_a, dtype=float)
    R_b = np.asarray(R_b, dtype=float)
    R_rel = np.swapaxes(R_a, -1, -2) @ R_b
    return np.linalg.norm(R_to_rotvec(R_rel), axis=-1)


def align_axis(R: ArrayLike, z: ArrayLike) -> np.ndarray:
    """The rotation nearest R (3, 3) whose +Z column is the unit vector ``z``: R turned by the smallest rotation
    taking its +Z onto ``z`` (its own turn about the axis kept)."""
    R = np.asarray(R, dtype=float)
    z = np.asarray(z, dtype=float) / np.linalg.norm(z)
    a = np.cross(R[:, 2], z)
    s, c = np.linalg.norm(a), float(np.clip(R[:, 2] @ z, -1.0, 1.0))
    if s < 1e-12:
        return R.copy() if c > 0 else axis_angle_to_R(R[:, 0], np.pi) @ R
    return axis_angle_to_R(a / s, float(np.arctan2(s, c))) @ R


def axis_tilt(R_a: ArrayLike, R_b: ArrayLike, axis: ArrayLike = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Angle (radians) between the ``axis`` of two rotations; ignores rotation about the axis."""
    axis = np.asarray(axis, dtype=float)
    za = np.asarray(R_a, dtype=float) @ axis
    zb = np.asarray(R_b, dtype=float) @ axis
    cos = np.sum(za * zb, axis=-1) / (np.linalg.norm(za, axis=-1) * np.linalg.norm(zb, axis=-1))
    return np.arccos(np.clip(cos, -1.0, 1.0))


# --------------------------------------------------------------------------- quaternions (w, x, y, z)
def _to_scipy(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def _from_scipy(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def R_to_quat(R: ArrayLike) -> np.ndarray:
    """Rotation matrices (..., 3, 3) → unit quaternions (..., 4), scalar first, w ≥ 0.

    Shepperd's method (1978): of the four expressions 4w², 4x², 4y², 4z² (from the trace and the diagonal),
    take the largest as the pivot, which keeps the division well conditioned for every rotation. Written out
    in NumPy because scipy's from_matrix costs ~140 µs per call and the simulator calls this every step.
    """
    R = np.asarray(R, dtype=float)
    shape = R.shape[:-2]
    m = R.reshape(-1, 3, 3)
    m00, m01, m02 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    m10, m11, m12 = m[:, 1, 0], m[:, 1, 1], m[:, 1, 2]
    m20, m21, m22 = m[:, 2, 0], m[:, 2, 1], m[:, 2, 2]
    cand = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=1)
    k = np.argmax(cand, axis=1)
    # each row: 4·(w, x, y, z)·(pivot component), for pivot w, x, y, z
    rows = np.stack([
        np.stack([cand[:, 0], m21 - m12, m02 - m20, m10 - m01], axis=1),
        np.stack([m21 - m12, cand[:, 1], m01 + m10, m02 + m20], axis=1),
        np.stack([m02 - m20, m01 + m10, cand[:, 2], m12 + m21], axis=1),
        np.stack([m10 - m01, m02 + m20, m12 + m21, cand[:, 3]], axis=1),
    ], axis=1)
    q = rows[np.arange(len(k)), k]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, :1] < 0, -q, q)
    return q.reshape(shape + (4,))


def quat_to_R(q: ArrayLike) -> np.ndarray:
    """Unit quaternions (..., 4), scalar first → rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    flat = Rotation.from_quat(_to_scipy(q.reshape(-1, 4))).as_matrix()
    return flat.reshape(q.shape[:-1] + (3, 3))


def quat_normalize(q: ArrayLike) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_conj(q: ArrayLike) -> np.ndarray:
    """Conjugate (= inverse for unit quaternions)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_mul(q1: ArrayLike, q2: ArrayLike) -> np.ndarray:
    """Hamilton product ``q1 * q2`` (rotation q2 first, then q1), scalar first, broadcast."""
    q1 = np.asarray(q1, dtype=float)
    q2 = np.asarray(q2, dtype=float)
    w1, x1, y1, z1 = np.moveaxis(q1, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(q2, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def quat_log(q: ArrayLike) -> np.ndarray:
    """Quaternion logarithm: unit q (..., 4) → 3-vector ``u`` with ``q = exp(u)``, ‖u‖ ≤ π/2.

    Ude et al. (2014) convention: ``log(q) = arccos(w) · v/‖v‖``, i.e. half the rotation vector.
    ``q`` and ``-q`` are the same rotation but give different logs; callers that want the short
    way pick the sign first (see :func:`quat_error`). Near the identity the series limit
    ``v`` is used, so the map is smooth at 0.
    """
    q = np.asarray(q, dtype=float)
    w = np.clip(q[..., 0], -1.0, 1.0)
    v = q[..., 1:]
    nv = np.linalg.norm(v, axis=-1)
    angle = np.arctan2(nv, w)  # = arccos(w) for unit q, but well conditioned near 0 and π
    scale = np.where(nv > _EPS, angle / np.maximum(nv, _EPS), 1.0)
    return v * scale[..., None]


def quat_exp(u: ArrayLike) -> np.ndarray:
    """Quaternion exponential: 3-vector(s) ``u`` (..., 3) → unit quaternion(s) (..., 4)."""
    u = np.asarray(u, dtype=float)
    n = np.linalg.norm(u, axis=-1)
    w = np.cos(n)
    # sin(n)/n → 1 at n → 0 (np.sinc(x) = sin(πx)/(πx)).
    s = np.sinc(n / np.pi)
    return np.concatenate([w[..., None], u * s[..., None]], axis=-1)


def quat_error(q_goal: ArrayLike, q: ArrayLike) -> np.ndarray:
    """Rotation vector (..., 3) taking ``q`` to ``q_goal``: ``2 log(q_goal * conj(q))``, short way.

    This is the quaternion "difference" used by the unit-quaternion DMP (Ude et al. 2014).
    """
    dq = quat_mul(q_goal, quat_conj(q))
    dq = np.where(dq[..., :1] < 0, -dq, dq)  # q and -q: take the rotation of angle ≤ π
    return 2.0 * quat_log(dq)


def quat_make_continuous(q: ArrayLike) -> np.ndarray:
    """Flip signs along a sequence (n, 4) so consecutive quaternions lie in the same hemisphere."""
    q = np.array(q, dtype=float, copy=True)
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0))
    q[1:] *= flips[:, None]
    return q


def slerp(q0: ArrayLike, q1: ArrayLike, s: ArrayLike) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions at fractions ``s`` (k,) → (k, 4)."""
    rots = Rotation.from_quat(_to_scipy(np.stack([np.asarray(q0, float), np.asarray(q1, float)])))
    out = _from_scipy(Slerp([0.0, 1.0], rots)(np.atleast_1d(np.asarray(s, float))).as_quat())
    return out


# --------------------------------------------------------------------------- pose vectors
def T_to_pq(T: ArrayLike) -> np.ndarray:
    """Transforms (..., 4, 4) → pose vectors (..., 7) = (x, y, z, qw, qx, qy, qz)."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[..., :3, 3], R_to_quat(T[..., :3, :3])], axis=-1)


def pq_to_T(pq: ArrayLike) -> np.ndarray:
    """Pose vectors (..., 7) → transforms (..., 4, 4)."""
    pq = np.asarray(pq, dtype=float)
    return make_T(quat_to_R(pq[..., 3:]), pq[..., :3])


# --------------------------------------------------------------------------- pinhole camera
def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Intrinsic matrix K of Eq. (1) of the reference paper."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def project(K: ArrayLike, X_cam: ArrayLike) -> np.ndarray:
    """π of Eq. (2): camera-frame points (..., 3) → pixel coordinates (..., 2) = (u, v).

    Points at or behind the camera (z ≤ 0) give NaN rather than a silently wrong pixel.
    """
    K = np.asarray(K, dtype=float)
    X = np.asarray(X_cam, dtype=float)
    z = X[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        zs = np.where(z > 0, z, np.nan)
        u = X[..., 0] / zs * K[0, 0] + K[0, 2]
        v = X[..., 1] / zs * K[1, 1] + K[1, 2]
    return np.stack([u, v], axis=-1)


def backproject(K: ArrayLike, pix_uv: ArrayLike, depth: ArrayLike) -> np.ndarray:
    """π⁻¹ of Eq. (3): pixels (..., 2) with metric z-depth (...) → camera-frame points (..., 3)."""
    K = np.asarray(K, dtype=float)
    pix = np.asarray(pix_uv, dtype=float)
    d = np.asarray(depth, dtype=float)
    x = (pix[..., 0] - K[0, 2]) * d / K[0, 0]
    y = (pix[..., 1] - K[1, 2]) * d / K[1, 1]
    return np.stack([x, y, d * np.ones_like(x)], axis=-1)


def depth_to_points(K: ArrayLike, depth_m: ArrayLike) -> np.ndarray:
    """A whole depth image (H, W) in metres → camera-frame points (H, W, 3); zero depth stays 0."""
    depth_m = np.asarray(depth_m, dtype=float)
    h, w = depth_m.shape
    v, u = np.mgrid[0:h, 0:w].astype(float)
    return backproject(K, np.stack([u, v], axis=-1), depth_m)
