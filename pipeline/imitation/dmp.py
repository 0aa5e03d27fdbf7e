"""Cartesian DMP: a position DMP and a unit-quaternion DMP driven by one canonical system.

    >>> from pipeline.imitation.dmp import CartesianDMP
    >>> dmp = CartesianDMP(n_weights=25).imitate(T_demo, Y_demo)        # Y_demo: (n, 7) pq
    >>> T, Y = dmp.configure(start=pq_start, goal=pq_goal).open_loop()  # Y: (m, 7) pq

Poses are ``pq = (x, y, z, qw, qx, qy, qz)`` (quaternion scalar first, see ``pipeline.geometry``) in
whatever frame the demo is given (the reference part's frame in this pipeline). Velocities are
6-vectors ``(vx, vy, vz, ωx, ωy, ωz)`` in m/s and rad/s, ω in that same (space) frame.

Equations ("paper" = seeds/004, the reference paper; Ude = Ude et al., ICRA 2014, "Orientation in
Cartesian space dynamic movement primitives"; Ijspeert = Ijspeert et al., Neural Comp. 2013):

* canonical system, Eq. (5) with temporal scaling:      τ ẋ = −α_x x,  x(0) = 1
* transformation system, Eq. (6) (Ijspeert Eq. 2.1):   τ² ÿ = α_y (β_y (g − y) − τ ẏ) + f
* orientation (Ude Eq. 16-17):                          τ² ω̇ = α_y (β_y 2 log(g * q̄) − τ ω) + f_o,  q̇ = ½ ω * q
* forcing term, Eq. (7) (Ude Eq. 19 for orientation):   f = Σ ψ_i w_i / Σ ψ_i · x · s,  ψ_i = exp(−h_i (x − c_i)²),
  with s = g − y0 per position axis and s = 2 log(g * q̄0) per rotation axis.
* target forcing, Eq. (8), and weights by locally weighted regression, Eq. (9) (default), or by one
  least-squares fit on the same basis (``regression="lstsq"``: no smoothing bias, ~15x smaller error).

Online extensions (Ijspeert Sec. 3.3): goal filtering τ ġ = α_g (g_cmd − g) (position and quaternion)
and phase stopping τ ẋ = −α_x x / (1 + α_e ε), ε the tracking error of the measured pose.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import expm

from pipeline.geometry import quat_conj, quat_error, quat_exp, quat_log, quat_make_continuous, quat_mul, quat_normalize

# An exact 180° start-goal rotation has w = cos(π/2) = 0 and no "short way"; within this band of w
# we break the tie toward the demo's rotation sense instead of following rounding noise.
_TIE_W = 1e-6
REGRESSIONS = ("lwr", "lstsq")


def basis(n_weights: int, alpha_x: float, overlap: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres c (N,) evenly spaced in TIME, c_i = exp(−α_x t_i/τ), and widths h (N,) from neighbour spacing.

    h_i is chosen so that ψ_i has fallen to ``overlap`` at the next centre (as movement_primitives does).
    """
    if n_weights < 2:
        raise ValueError(f"n_weights must be >= 2, got {n_weights}")
    c = np.exp(-alpha_x * np.linspace(0.0, 1.0, n_weights))
    h = np.empty(n_weights)
    h[:-1] = -np.log(overlap) / np.diff(c) ** 2
    h[-1] = h[-2]
    return c, h


def _psi(x: np.ndarray, c: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Unnormalised Gaussian activations ψ (n, N) at phases x (n,)."""
    return np.exp(-h * (x[:, None] - c) ** 2)


def _branch(dq0: np.ndarray, dq0_demo: np.ndarray) -> np.ndarray:
    """Sign of the start error quaternion g * q̄0 (4,): which of the two rotation vectors the DMP follows.

    The short way (w ≥ 0), except (a) an exact 180° turn, where both ways are equally short and we
    take the demo's sense, and (b) a demo that itself turned more than 180° (its w < 0): then the
    weights were learned on the long branch and we keep it.
    """
    if dq0_demo[0] < -_TIE_W or abs(dq0[0]) < _TIE_W:
        return dq0 if dq0 @ dq0_demo >= 0 else -dq0
    return dq0 if dq0[0] >= 0 else -dq0


@dataclass
class DMPParams:
    """Everything needed to rebuild a learned :class:`CartesianDMP` (``skill.json``'s ``dmp`` entry).

    ``settings``: the :class:`CartesianDMP` keyword arguments; ``tau`` (s): the demo's duration.
    Arrays: ``weights`` (6, n_weights), rows x, y, z, rx, ry, rz; ``scaled`` (6,) bool (False: that
    axis' forcing is unscaled, see :meth:`CartesianDMP.imitate`); ``demo_dq0`` (4,) the demo's start
    error quaternion g * q̄0 on the branch it took; ``demo_T`` (n,) s; ``demo_Y`` (n, 7) pq, sign-continuous.
    """

    settings: dict
    tau: float
    weights: np.ndarray
    scaled: np.ndarray
    demo_dq0: np.ndarray
    demo_T: np.ndarray
    demo_Y: np.ndarray
    version: int = field(default=1)

    def __post_init__(self) -> None:
        self.settings = dict(self.settings)
        self.tau = float(self.tau)
        self.weights = np.asarray(self.weights, dtype=float).reshape(6, -1)
        self.scaled = np.asarray(self.scaled, dtype=bool).reshape(6)
        self.demo_dq0 = np.asarray(self.demo_dq0, dtype=float).reshape(4)
        self.demo_T = np.asarray(self.demo_T, dtype=float).reshape(-1)
        self.demo_Y = np.asarray(self.demo_Y, dtype=float).reshape(len(self.demo_T), 7)

    def to_dict(self) -> dict:
        """JSON-safe dict (plain floats, ints, bools and nested lists)."""
        out = {}
        for k, v in asdict(self).items():
            out[k] = v.tolist() if isinstance(v, np.ndarray) else v
        return out

    @classmethod
    def from_dict(cls, d: dict) -> DMPParams:
        if d.get("version", 1) != 1:
            raise ValueError(f"unsupported DMPParams version {d.get('version')!r} (this code reads 1)")
        return cls(**d)


class CartesianDMP:
    """Position + unit-quaternion DMP, sklearn-like: settings here, learned state with a trailing ``_``.

    Parameters
    ----------
    n_weights : basis functions per dimension (N_bf of Eq. 7).
    alpha_y, beta_y : spring-damper gains of Eq. (6); ``beta_y=None`` gives α_y/4 (critical damping).
    alpha_x : canonical-system gain of Eq. (5); the default ln(100) puts the phase at 0.01 at t = τ,
        as movement_primitives does, so both use the same basis.
    alpha_g : goal-filter gain of τ ġ = α_g (g_cmd − g); ``None`` switches filtering off (a new goal applies at once).
    alpha_e : phase-stopping gain (1/m); 0 switches it off.
    dt : step (s) of :meth:`open_loop` and the default step of :meth:`step`.
    overlap : activation of ψ_i at its neighbour's centre (sets the widths h_i). With Eq. (9) narrower
        is more accurate (less smoothing) but gives a less smooth forcing; 0.05 balances the two.
    regression : ``"lwr"``, the locally weighted regression of Eq. (9) (the paper's), or ``"lstsq"``, one
        least-squares fit on the same basis (as movement_primitives; ~50x smaller reproduction error).
    scale_eps : below this |g − y0| (m, or rad for rotation axes) the demo's Eq. (7) scaling degenerates.
    lever_m : phase stopping weighs an orientation error of 1 rad like a position error of ``lever_m`` metres.
    """

    def __init__(self, n_weights: int = 25, alpha_y: float = 25.0, beta_y: float | None = None,
                 alpha_x: float = float(np.log(100.0)), alpha_g: float | None = 12.5, alpha_e: float = 0.0,
                 dt: float = 0.01, overlap: float = 0.05, regression: str = "lwr", scale_eps: float = 1e-3,
                 lever_m: float = 0.1):
        self.n_weights = int(n_weights)
        self.alpha_y = float(alpha_y)
        self.beta_y = float(alpha_y) / 4.0 if beta_y is None else float(beta_y)
        self.alpha_x = float(alpha_x)
        self.alpha_g = alpha_g
        self.alpha_e = float(alpha_e)
        self.dt = float(dt)
        self.overlap = float(overlap)
        self.regression = str(regression)
        self.scale_eps = float(scale_eps)
        self.lever_m = float(lever_m)
        if not 0.0 < self.overlap < 1.0:
            raise ValueError(f"overlap must be in (0, 1), got {overlap}")
        if self.regression not in REGRESSIONS:
            raise ValueError(f"regression must be one of {REGRESSIONS}, got {regression!r}")
        self._phi_cache: dict[float, np.ndarray] = {}

    # ------------------------------------------------------------------ learning
    def imitate(self, T: ArrayLike, Y: ArrayLike) -> CartesianDMP:
        """Learn the weights from one demo: times ``T`` (n,) s, increasing; poses ``Y`` (n, 7) pq.

        Quaternion sign flips in the demo are removed first (q and −q are one rotation). Configures the
        demo's own start and goal afterwards.
        """
        T = np.asarray(T, dtype=float)
        Y = np.asarray(Y, dtype=float)
        if T.ndim != 1 or Y.shape != (len(T), 7) or len(T) < 3:
            raise ValueError(f"need T (n,) and Y (n, 7) with n >= 3, got {T.shape} and {Y.shape}")
        if np.any(np.diff(T) <= 0):
            raise ValueError("T must be strictly increasing")
        t = T - T[0]
        tau = t[-1]
        p = Y[:, :3]
        q = quat_make_continuous(quat_normalize(Y[:, 3:]))
        a_y, b_y = self.alpha_y, self.beta_y

        v = np.gradient(p, t, axis=0)
        a = np.gradient(v, t, axis=0)
        # Angular velocity by central differences on S³: ω_k ≈ 2 log(q_{k+1} q̄_{k−1}) / (t_{k+1} − t_{k−1}).
        w = np.empty((len(t), 3))
        w[1:-1] = quat_error(q[2:], q[:-2]) / (t[2:] - t[:-2])[:, None]
        w[0] = quat_error(q[1], q[0]) / t[1]
        w[-1] = quat_error(q[-1], q[-2]) / (t[-1] - t[-2])
        w_dot = np.gradient(w, t, axis=0)

        # Orientation error 2 log(g * q̄) along the demo, continuous in time and anchored at the goal
        # (where it is the identity): a demo turning through 180° keeps one branch instead of jumping.
        dq = quat_mul(q[-1], quat_conj(q))
        dq = quat_make_continuous(dq[::-1])[::-1]
        r = 2.0 * quat_log(dq)

        # Target forcing, Eq. (8) of the paper written with τ (and ẏ where the paper misprints y).
        F = np.empty((len(t), 6))
        F[:, :3] = tau**2 * a - a_y * (b_y * (p[-1] - p) - tau * v)
        F[:, 3:] = tau**2 * w_dot - a_y * (b_y * r - tau * w)

        # Eq. (7) scales the forcing by x (g − y0). If the demo's start equals its goal along an axis,
        # that factor is ~0 and Eq. (9) would divide by it: the weights blow up. For such an axis we
        # fall back to the unscaled forcing x Σψw/Σψ (Ude's D_o = I case) and remember it in scaled_.
        delta = np.concatenate([p[-1] - p[0], r[0]])
        scaled = np.abs(delta) > self.scale_eps
        s = np.where(scaled, delta, 1.0)
        x = np.exp(-self.alpha_x * t / tau)  # Eq. (5)
        c, h = basis(self.n_weights, self.alpha_x, self.overlap)
        psi = _psi(x, c, h)
        xs = x[:, None] * s
        if self.regression == "lwr":
            # Eq. (9): w_i = sᵀ Ψ_i f_d / sᵀ Ψ_i s, for all i and all six dimensions in two products.
            W = (psi.T @ (xs * F)) / np.maximum(psi.T @ (xs * xs), 1e-300)
        else:
            # One least-squares fit of f_d / s on the normalised features ψ̂ x (movement_primitives' ridge
            # regression with λ = 0): removes the smoothing bias of Eq. (9), at the cost of locality.
            W = np.linalg.lstsq(psi / psi.sum(axis=1, keepdims=True) * x[:, None], F / s, rcond=None)[0]

        self.weights_ = W.T.copy()
        self.scaled_ = scaled
        self.tau_ = float(tau)
        self.demo_T_ = T.copy()
        self.demo_Y_ = np.concatenate([p, q], axis=1)
        self.demo_dq0_ = dq[0].copy()
        self.centres_, self.widths_ = c, h
        return self.configure()

    # ------------------------------------------------------------------ configuration and rollout
    def configure(self, start: ArrayLike | None = None, goal: ArrayLike | None = None,
                  start_velocity: ArrayLike | None = None) -> CartesianDMP:
        """Set start and goal poses (7,) pq (default: the demo's) and the start velocity (6,); reset the phase."""
        self._check_fitted()
        self.start_ = self._pose(self.demo_Y_[0] if start is None else start, "start")
        goal = self._pose(self.demo_Y_[-1] if goal is None else goal, "goal")
        self.start_velocity_ = np.zeros(6) if start_velocity is None else np.asarray(start_velocity, float).reshape(6)
        self.goal_cmd_ = goal
        self.reset()
        return self

    def set_goal(self, goal: ArrayLike) -> None:
        """Command a new goal pose (7,) during execution; the goal the system sees follows it through the filter."""
        self.goal_cmd_ = self._pose(goal, "goal")
        if self.alpha_g is None:
            self.goal_ = self.goal_cmd_.copy()

    def reset(self) -> None:
        """Put the online state (``t_``, ``x_``, ``y_``, ``yd_``, ``goal_``) back at the configured start."""
        self.t_, self.x_ = 0.0, 1.0
        self.y_ = self.start_.copy()
        self.yd_ = self.start_velocity_.copy()
        self.goal_ = self.goal_cmd_.copy()
        self._dq0 = _branch(quat_mul(self.goal_[3:], quat_conj(self.start_[3:])), self.demo_dq0_)
        self._dq_prev = self._dq0

    def open_loop(self, T: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Roll out from the configured start to goal without feedback; the online state is left untouched.

        ``T`` (m,) s: the output times (default 0, dt, … up to τ); returns ``(T, Y)`` with ``Y`` (m, 7) pq.
        The quaternions are continuous in time, in the start quaternion's sign.
        """
        self._check_fitted()
        T = np.arange(int(round(self.tau_ / self.dt)) + 1) * self.dt if T is None else np.asarray(T, float)
        t = T - T[0]
        dts = np.diff(t)
        # Open loop the phase is known in closed form, so the forcing at every mid-step is one product.
        x_mid = np.exp(-self.alpha_x * (t[:-1] + 0.5 * dts) / self.tau_)
        F = self._forcing(x_mid, self._scale(self.goal_cmd_))
        phis = [self._phi(d) for d in dts]
        k = 1.0 / (self.alpha_y * self.beta_y)
        g_p, g_q = self.goal_cmd_[:3], self.goal_cmd_[3:]
        P = np.empty((len(t), 3))
        DQ = np.empty((len(t), 4))
        P[0], DQ[0], v = self.start_[:3], self._dq0, self.start_velocity_.copy()
        for i in range(len(dts)):
            P[i + 1], DQ[i + 1], v = _advance(P[i], DQ[i], v, g_p, F[i], phis[i], k)
        # The loop carries the error quaternion dq = g * q̄ (one product per step); q = conj(dq) * g.
        Q = quat_make_continuous(quat_mul(quat_conj(DQ), g_q))
        Y = np.concatenate([P, Q if Q[0] @ self.start_[3:] >= 0 else -Q], axis=1)
        return T, Y

    def step(self, y_measured: ArrayLike | None = None, dt: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Advance the online state by ``dt`` (default ``self.dt``) and return the desired pose (7,) and velocity (6,).

        ``y_measured`` (7,) pq, the pose the robot actually reached, drives phase stopping when ``alpha_e > 0``.
        """
        self._check_fitted()
        dt = self.dt if dt is None else float(dt)
        if self.alpha_g is not None:  # goal filter τ ġ = α_g (g_cmd − g), integrated exactly over dt
            c = 1.0 - np.exp(-self.alpha_g * dt / self.tau_)
            self.goal_[:3] += c * (self.goal_cmd_[:3] - self.goal_[:3])
            turn = quat_exp(0.5 * c * quat_error(self.goal_cmd_[3:], self.goal_[3:]))
            self.goal_[3:] = quat_normalize(quat_mul(turn, self.goal_[3:]))
        slow = 1.0
        if y_measured is not None and self.alpha_e > 0.0:
            slow = 1.0 + self.alpha_e * self.tracking_error(self.y_, y_measured)
        rate = self.alpha_x * dt / (self.tau_ * slow)  # phase stopping: τ ẋ = −α_x x / (1 + α_e ε)
        f = self._forcing(np.array([self.x_ * np.exp(-0.5 * rate)]), self._scale(self.goal_))[0]
        g_p, g_q = self.goal_[:3], self.goal_[3:]
        dq = quat_mul(g_q, quat_conj(self.y_[3:]))
        if dq @ self._dq_prev < 0.0:  # the goal may have moved: stay on the error branch we were on
            dq = -dq
        p, self._dq_prev, self.yd_ = _advance(self.y_[:3], dq, self.yd_, g_p, f, self._phi(dt),
                                              1.0 / (self.alpha_y * self.beta_y))
        q = quat_mul(quat_conj(self._dq_prev), g_q)
        self.y_ = np.concatenate([p, q if q @ self.y_[3:] >= 0 else -q])
        self.x_ *= np.exp(-rate)
        self.t_ += dt
        return self.y_.copy(), self.yd_.copy()

    def tracking_error(self, y_desired: ArrayLike, y_measured: ArrayLike) -> float:
        """ε of phase stopping: ‖Δp‖ (m) + lever_m · rotation angle (rad) between two pq poses (7,)."""
        y_desired, y_measured = np.asarray(y_desired, float), np.asarray(y_measured, float)
        dp = np.linalg.norm(y_measured[:3] - y_desired[:3])
        return float(dp + self.lever_m * np.linalg.norm(quat_error(y_measured[3:], y_desired[3:])))

    # ------------------------------------------------------------------ serialisation
    def settings(self) -> dict:
        """The keyword arguments this DMP was built with (JSON-safe)."""
        return dict(n_weights=self.n_weights, alpha_y=self.alpha_y, beta_y=self.beta_y, alpha_x=self.alpha_x,
                    alpha_g=self.alpha_g, alpha_e=self.alpha_e, dt=self.dt, overlap=self.overlap,
                    regression=self.regression, scale_eps=self.scale_eps, lever_m=self.lever_m)

    def to_params(self) -> DMPParams:
        self._check_fitted()
        return DMPParams(self.settings(), self.tau_, self.weights_, self.scaled_, self.demo_dq0_,
                         self.demo_T_, self.demo_Y_)

    @classmethod
    def from_params(cls, params: DMPParams, **overrides) -> CartesianDMP:
        """Rebuild a learned DMP, configured to the demo's start and goal; ``overrides`` e.g. ``alpha_e=50``."""
        dmp = cls(**{**params.settings, **overrides})
        if params.weights.shape != (6, dmp.n_weights):
            raise ValueError(f"weights {params.weights.shape} do not match n_weights={dmp.n_weights}")
        dmp.weights_, dmp.scaled_, dmp.tau_ = params.weights.copy(), params.scaled.copy(), params.tau
        dmp.demo_T_, dmp.demo_Y_, dmp.demo_dq0_ = params.demo_T.copy(), params.demo_Y.copy(), params.demo_dq0.copy()
        dmp.centres_, dmp.widths_ = basis(dmp.n_weights, dmp.alpha_x, dmp.overlap)
        return dmp.configure()

    # ------------------------------------------------------------------ internals
    def _check_fitted(self) -> None:
        if not hasattr(self, "weights_"):
            raise RuntimeError("CartesianDMP is not fitted: call imitate() (or from_params()) first")

    @staticmethod
    def _pose(pq: ArrayLike, name: str) -> np.ndarray:
        pq = np.array(pq, dtype=float).reshape(-1)
        if pq.shape != (7,):
            raise ValueError(f"{name} must be a pose (x, y, z, qw, qx, qy, qz), got shape {pq.shape}")
        pq[3:] = quat_normalize(pq[3:])
        return pq

    def _scale(self, goal: np.ndarray) -> np.ndarray:
        """s of Eq. (7) for the configured start and this goal (6,): g − y0 and 2 log(g * q̄0) on our branch."""
        dq = quat_mul(goal[3:], quat_conj(self.start_[3:]))
        dq = dq if dq @ self._dq0 >= 0 else -dq
        delta = np.concatenate([goal[:3] - self.start_[:3], 2.0 * quat_log(dq)])
        return np.where(self.scaled_, delta, 1.0)

    def _forcing(self, x: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Eq. (7): f (n, 6) at phases x (n,) with scale s (6,)."""
        psi = _psi(x, self.centres_, self.widths_)
        return (psi @ self.weights_.T) / psi.sum(axis=1, keepdims=True) * x[:, None] * s

    def _phi(self, dt: float) -> np.ndarray:
        """State transition (2, 2) of the spring-damper τ² ë = −α_y β_y e − α_y τ ė over dt (cached)."""
        key = round(dt, 12)
        if key not in self._phi_cache:
            tau = self.tau_
            M = np.array([[0.0, 1.0], [-self.alpha_y * self.beta_y / tau**2, -self.alpha_y / tau]])
            self._phi_cache[key] = expm(M * dt)
        return self._phi_cache[key]


def _advance(p, dq, v, g_p, f, phi, k):
    """One step of Eq. (6) and Ude's orientation system, exact for the spring-damper.

    Over one step the goal and the forcing f (6,) (taken at the mid-step phase) are held, so with
    e = y − (g + f / (α_y β_y)) the system is the linear τ² ë = −α_y β_y e − α_y τ ė, whose transition
    matrix ``phi`` is exact: no Euler sub-steps are needed at 100 Hz. For orientation e = −(r + f/(α_y β_y))
    with r = 2 log(dq), dq = g * q̄ the error quaternion, and ė = ω (exact when ω ∥ r, to first order
    otherwise). The rotation increment Δ = e_new − e is applied on the left of q, q_new = exp(Δ/2) * q,
    i.e. dq_new = dq * exp(−Δ/2); carrying dq keeps its branch continuous by construction.
    Arguments and results: position p (3,), dq (4,), velocity v (6,).
    """
    e = np.empty(6)
    e[:3] = p - g_p - k * f[:3]
    e[3:] = -2.0 * quat_log(dq) - k * f[3:]
    e_new = phi[0, 0] * e + phi[0, 1] * v
    v_new = phi[1, 0] * e + phi[1, 1] * v
    dq_new = quat_mul(dq, quat_exp(-0.5 * (e_new[3:] - e[3:])))
    return g_p + k * f[:3] + e_new[:3], dq_new / np.linalg.norm(dq_new), v_new
