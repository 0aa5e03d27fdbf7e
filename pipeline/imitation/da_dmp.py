"""Demonstration-adapted DMP (DA-DMP, Eq. 17-20 of the reference paper) and trajectory-shape measures.

    >>> from pipeline.imitation.da_dmp import DADMP
    >>> da = DADMP(n_weights=25).fit(T_demo, Y_demo, axis=(0, 0, 1))   # Y_demo: (n, 7) pq
    >>> T, Y = da.plan(start=pq_start, goal=pq_goal)                    # Y: (m, 7) pq
    >>> da.angle_                                                       # φ_rz used, radians

A plain DMP generalises to a new start by scaling each axis of the forcing term by (g − y0) (Eq. 7),
which stretches and mirrors the demonstrated shape axis by axis. DA-DMP first rotates the demo about
the assembly axis through the goal so that its start direction matches the new one, then learns the
DMP on that adapted demo: the shape is carried over rigidly and only the remaining difference is left
to the DMP's scaling. Poses are pq = (x, y, z, qw, qx, qy, qz) in the reference part's frame.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from pipeline.geometry import axis_angle_to_R, quat_exp, quat_mul, quat_to_R
from pipeline.imitation.dmp import CartesianDMP

# Below this lateral offset (m) of the start from the goal, "the direction of the start seen from the
# goal" in the plane normal to the assembly axis is noise (start directly above the goal, or start ==
# goal): no rotation is defined and DA-DMP falls back to the plain DMP (φ = 0).
MIN_LATERAL_M = 1e-3


def planar_offset(start: ArrayLike, goal: ArrayLike, axis: ArrayLike) -> np.ndarray:
    """(start − goal) of the positions, projected onto the plane normal to the unit ``axis`` (3,)."""
    d = np.asarray(start, float)[:3] - np.asarray(goal, float)[:3]
    n = np.asarray(axis, float)
    return d - (n @ d) * n


def signed_angle(start_demo: ArrayLike, goal_demo: ArrayLike, start: ArrayLike, goal: ArrayLike,
                 axis: ArrayLike = (0.0, 0.0, 1.0), min_lateral_m: float = MIN_LATERAL_M) -> float:
    """φ_rz of Eq. (17)-(18): the rotation about ``axis`` taking the demo's start direction to the new one.

    Eq. (17) as printed, N_z = N − n_zᵀN, lacks the factor n_z and the normalisation; we project
    properly, N_z = N − (n_zᵀN) n_z, then normalise. The paper's φ = arccos(N_z · N'_z) is only the
    magnitude: a start rotated by −90° would be treated as +90° and the demo turned the wrong way. The
    signed angle is atan2(n_z · (N_z × N'_z), N_z · N'_z), in (−π, π]. Returns 0 (plain DMP) when
    either lateral offset is below ``min_lateral_m``.
    """
    n = np.asarray(axis, float)
    n = n / np.linalg.norm(n)
    a = planar_offset(start_demo, goal_demo, n)
    b = planar_offset(start, goal, n)
    if np.linalg.norm(a) < min_lateral_m or np.linalg.norm(b) < min_lateral_m:
        return 0.0
    return float(np.arctan2(n @ np.cross(a, b), a @ b))


def rotate_demo(Y: ArrayLike, angle: float, axis: ArrayLike, point: ArrayLike) -> np.ndarray:
    """Eq. (19): the demo (n, 7) pq rotated by ``angle`` about the line through ``point`` (3,) along ``axis``.

    Positions turn about the point; orientations are left-multiplied by the same rotation (it acts
    in the reference frame the demo is expressed in).
    """
    Y = np.asarray(Y, float)
    n = np.asarray(axis, float)
    n = n / np.linalg.norm(n)
    point = np.asarray(point, float)[:3]
    R = axis_angle_to_R(n, angle)
    q_rot = quat_exp(0.5 * angle * n)  # unit quaternion of the rotation (Ude's exp takes half the rotation vector)
    return np.concatenate([(Y[:, :3] - point) @ R.T + point, quat_mul(q_rot, Y[:, 3:])], axis=1)


def path_length(Y: ArrayLike) -> float:
    """Length (m) of the position path of ``Y`` (n, 3) or (n, 7)."""
    P = np.asarray(Y, float)[:, :3]
    return float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum())


def resample_by_arclength(Y: ArrayLike, n: int) -> np.ndarray:
    """``n`` positions (n, 3) evenly spaced along the path of ``Y`` (m, 3 or 7); by index if it has no length."""
    P = np.asarray(Y, float)[:, :3]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    if s[-1] <= 1e-12:
        s = np.linspace(0.0, 1.0, len(P))
    u = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(u, s, P[:, k]) for k in range(3)], axis=1)


def shape_error(Y: ArrayLike, Y_ref: ArrayLike) -> float:
    """Mean distance (m) between two position paths after resampling both, by arc length, to one length.

    Arc length rather than time, so that this measures the geometric shape and not the speed profile.
    """
    n = max(len(Y), len(Y_ref))
    return float(np.linalg.norm(resample_by_arclength(Y, n) - resample_by_arclength(Y_ref, n), axis=1).mean())


class DADMP:
    """DA-DMP: adapt the demo by a rotation about the assembly axis (Eq. 17-19), then a plain DMP (Eq. 20).

    ``dmp_kwargs`` go to :class:`~pipeline.imitation.dmp.CartesianDMP`. After :meth:`plan`: ``angle_``
    (rad) the rotation used, ``adapted_Y_`` (n, 7) the adapted demo, ``dmp_`` the DMP learned on it.
    """

    def __init__(self, min_lateral_m: float = MIN_LATERAL_M, **dmp_kwargs):
        self.min_lateral_m = float(min_lateral_m)
        self.dmp_kwargs = dmp_kwargs

    def fit(self, T: ArrayLike, Y: ArrayLike, axis: ArrayLike | None = (0.0, 0.0, 1.0)) -> DADMP:
        """Store the demo: ``T`` (n,) s, ``Y`` (n, 7) pq; ``axis`` (3,) the assembly axis n_z in the demo's
        frame, or ``None`` for the z-axis of the demo's goal orientation."""
        T = np.asarray(T, float)
        Y = np.asarray(Y, float)
        # Learning the un-adapted demo once validates the input and gives the plain DMP (φ = 0).
        self.plain_dmp_ = CartesianDMP(**self.dmp_kwargs).imitate(T, Y)
        n = quat_to_R(Y[-1, 3:])[:, 2] if axis is None else np.asarray(axis, float)
        if n.shape != (3,) or np.linalg.norm(n) < 1e-9:
            raise ValueError(f"axis must be a non-zero 3-vector, got {axis!r}")
        self.axis_ = n / np.linalg.norm(n)
        self.demo_T_, self.demo_Y_ = T.copy(), self.plain_dmp_.demo_Y_.copy()
        return self

    def angle(self, start: ArrayLike, goal: ArrayLike) -> float:
        """φ_rz (rad) that :meth:`plan` would use for this start and goal (7,) pq."""
        self._check_fitted()
        return signed_angle(self.demo_Y_[0], self.demo_Y_[-1], start, goal, self.axis_, self.min_lateral_m)

    def plan(self, start: ArrayLike, goal: ArrayLike, T: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (20): roll out the DMP of the adapted demo from ``start`` to ``goal`` (7,) pq → ``(T, Y)``, Y (m, 7)."""
        self.angle_ = self.angle(start, goal)
        if self.angle_ == 0.0:
            self.adapted_Y_, self.dmp_ = self.demo_Y_, self.plain_dmp_
        else:
            self.adapted_Y_ = rotate_demo(self.demo_Y_, self.angle_, self.axis_, self.demo_Y_[-1, :3])
            self.dmp_ = CartesianDMP(**self.dmp_kwargs).imitate(self.demo_T_, self.adapted_Y_)
        return self.dmp_.configure(start=start, goal=goal).open_loop(T)

    def _check_fitted(self) -> None:
        if not hasattr(self, "demo_Y_"):
            raise RuntimeError("DADMP is not fitted: call fit() first")
