"""UR5 kinematics: the robot description (assets/robots/ur5_2f140.json), DH forward kinematics and the
analytic inverse kinematics of Hawkins, "Analytic inverse kinematics for the Universal Robots UR-5/UR-10
arms" (2013). Pure NumPy, no simulator: deterministic and exact, the URDF matching it by construction.

    >>> from pipeline.sim.kinematics import dh_fk, ik_flange_all, load_spec
    >>> spec = load_spec(); T_base_flange = dh_fk(np.zeros(6), spec); q_all = ik_flange_all(T_base_flange, spec)
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from pipeline import geometry as G

ROBOT_DIR = Path(__file__).resolve().parents[2] / "assets" / "robots"


# --------------------------------------------------------------------------- model and kinematics
@dataclass(frozen=True)
class RobotSpec:
    """Kinematic and gripper data of ``assets/robots/ur5_2f140.json`` (metres, radians)."""

    urdf: Path
    d: np.ndarray  # (6,) DH
    a: np.ndarray  # (6,)
    alpha: np.ndarray  # (6,)
    lower: np.ndarray  # (6,) joint limits
    upper: np.ndarray
    velocity: np.ndarray  # (6,) rad/s
    effort: np.ndarray  # (6,) N·m
    joint_names: tuple[str, ...]
    finger_joints: tuple[str, str]
    ft_joint: str
    flange_link: str
    tcp_link: str
    T_flange_tcp: np.ndarray  # (4, 4)
    finger_stroke_m: float  # per finger; the gap is twice this when open
    finger_velocity_m_s: float
    finger_effort_n: float
    pad_size_m: tuple[float, float, float]
    fingertip_below_tcp_m: float


def load_spec(path: Path = ROBOT_DIR / "ur5_2f140.json") -> RobotSpec:
    js = json.loads(Path(path).read_text())
    arr = lambda k: np.asarray(js[k], float)  # noqa: E731
    return RobotSpec(
        urdf=Path(path).parent / js["urdf"], d=np.asarray(js["dh"]["d"], float), a=np.asarray(js["dh"]["a"], float),
        alpha=np.asarray(js["dh"]["alpha"], float), lower=arr("lower"), upper=arr("upper"),
        velocity=arr("velocity_rad_s"), effort=arr("effort_nm"), joint_names=tuple(js["joint_names"]),
        finger_joints=tuple(js["finger_joints"]), ft_joint=js["ft_joint"], flange_link=js["flange_link"],
        tcp_link=js["tcp_link"], T_flange_tcp=arr("T_flange_tcp"), finger_stroke_m=js["finger_stroke_m"],
        finger_velocity_m_s=js["finger_velocity_m_s"], finger_effort_n=js["finger_effort_n"],
        pad_size_m=tuple(js["pad_size_m"]), fingertip_below_tcp_m=js["fingertip_below_tcp_m"])


def _dh(theta: np.ndarray, d: float, a: float, alpha: float) -> np.ndarray:
    """``Rz(θ) Tz(d) Tx(a) Rx(α)`` for angles (...,) → (..., 4, 4)."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), math.cos(alpha), math.sin(alpha)
    T = np.zeros(np.shape(theta) + (4, 4))
    T[..., 0, 0], T[..., 0, 1], T[..., 0, 2], T[..., 0, 3] = ct, -st * ca, st * sa, a * ct
    T[..., 1, 0], T[..., 1, 1], T[..., 1, 2], T[..., 1, 3] = st, ct * ca, -ct * sa, a * st
    T[..., 2, 1], T[..., 2, 2], T[..., 2, 3] = sa, ca, d
    T[..., 3, 3] = 1.0
    return T


def dh_fk(q: ArrayLike, spec: RobotSpec) -> np.ndarray:
    """T_base_flange (..., 4, 4) for joint vectors q (..., 6)."""
    q = np.asarray(q, float)
    T = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4))
    for i in range(6):
        T = T @ _dh(q[..., i], spec.d[i], spec.a[i], spec.alpha[i])
    return T


def ik_flange_all(T_base_flange: ArrayLike, spec: RobotSpec, q6_free: float = 0.0) -> np.ndarray:
    """All analytic IK solutions (k ≤ 8, 6) in (-π, π] for a flange pose (Hawkins 2013).

    Branches: shoulder (θ1, two), wrist (θ5 sign), elbow (θ3 sign). At the wrist singularity
    (sin θ5 ≈ 0) θ6 is undetermined and set to ``q6_free``.
    """
    T = np.asarray(T_base_flange, float)
    d1, d4, d5, d6 = spec.d[0], spec.d[3], spec.d[4], spec.d[5]
    a2, a3 = spec.a[1], spec.a[2]
    p06, z6 = T[:3, 3], T[:3, 2]
    p05 = p06 - d6 * z6  # wrist centre (origin of DH frame 5)
    r = math.hypot(p05[0], p05[1])
    if r < abs(d4):
        return np.zeros((0, 6))
    psi, phi = math.atan2(p05[1], p05[0]), math.asin(d4 / r)
    sols = []
    for th1 in (psi + phi, psi + math.pi - phi):  # both roots of sin(θ1 - ψ) = d4 / r
        s1, c1 = math.sin(th1), math.cos(th1)
        c5 = (p06[0] * s1 - p06[1] * c1 - d4) / d6  # flange position along z1 = d4 + d6 cos θ5
        if abs(c5) > 1.0 + 1e-9:
            continue
        for th5 in (math.acos(min(1.0, max(-1.0, c5))), -math.acos(min(1.0, max(-1.0, c5)))):
            s5 = math.sin(th5)
            v = T[:3, :3].T @ np.array([s1, -c1, 0.0])  # z1 seen from the flange = (s5 c6, -s5 s6, c5)
            th6 = q6_free if abs(s5) < 1e-9 else math.atan2(-v[1] / s5, v[0] / s5)
            T14 = (G.invert(_dh(np.array(th1), d1, 0.0, spec.alpha[0])) @ T
                   @ G.invert(_dh(np.array(th5), d5, 0.0, spec.alpha[4]) @ _dh(np.array(th6), d6, 0.0, 0.0)))
            x, y = T14[0, 3], T14[1, 3]  # frame-3 origin in frame 1 (planar 2R of the arm)
            c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2 * a2 * a3)
            if abs(c3) > 1.0 + 1e-9:
                continue
            for th3 in (math.acos(min(1.0, max(-1.0, c3))), -math.acos(min(1.0, max(-1.0, c3)))):
                th2 = math.atan2(y, x) - math.atan2(a3 * math.sin(th3), a2 + a3 * math.cos(th3))
                th4 = math.atan2(T14[1, 0], T14[0, 0]) - th2 - th3
                sols.append([th1, th2, th3, th4, th5, th6])
    q = np.asarray(sols, float).reshape(-1, 6)
    return np.mod(q + math.pi, 2 * math.pi) - math.pi


def nearest_in_limits(q: np.ndarray, q_ref: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray | None:
    """The 2π-equivalent of ``q`` (6,) closest to ``q_ref`` inside the limits, or None."""
    out = q_ref + np.mod(q - q_ref + math.pi, 2 * math.pi) - math.pi
    for _ in range(2):  # step a full turn back inside where the nearest copy lies outside
        out = np.where(out > upper, out - 2 * math.pi, out)
        out = np.where(out < lower, out + 2 * math.pi, out)
    return out if np.all(out >= lower - 1e-9) and np.all(out <= upper + 1e-9) else None


# --------------------------------------------------------------------------- kinematics of an arm
_IK_WEIGHTS = np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.1])  # shoulder/elbow moves cost more than wrist moves


class ArmKinematics:
    """Forward and inverse kinematics of the TCP for a UR5 with ``self.spec`` (a :class:`RobotSpec`) whose
    ``joint_positions()`` gives the measured joints: the simulated arm and a real one
    (``pipeline.reproduction.ur.URRobot``) solve the same way."""

    spec: RobotSpec

    def joint_positions(self) -> np.ndarray:
        raise NotImplementedError

    def fk(self, q: ArrayLike | None = None) -> np.ndarray:
        """T_base_tcp (..., 4, 4) for joints q (..., 6); the measured joints if q is None."""
        q = self.joint_positions() if q is None else np.asarray(q, float)
        return dh_fk(q, self.spec) @ self.spec.T_flange_tcp

    def ik_all(self, T_base_tcp: ArrayLike) -> np.ndarray:
        """All IK solutions (k, 6) for a TCP pose, each angle in (-π, π]."""
        return ik_flange_all(np.asarray(T_base_tcp, float) @ G.invert(self.spec.T_flange_tcp), self.spec)

    def ik(self, T_base_tcp: ArrayLike, q_seed: ArrayLike | None = None) -> np.ndarray | None:
        """Joints (6,) reaching ``T_base_tcp`` within the limits, nearest the seed; None if unreachable.

        "Nearest": smallest weighted squared joint distance to ``q_seed`` (the measured joints by
        default), each angle shifted by whole turns where that brings it closer. The weights favour
        keeping the big joints (the arm configuration) and turning the wrist instead, so consecutive
        poses of a smooth path keep one configuration and a new yaw is taken by wrist 3.
        """
        seed = self.joint_positions() if q_seed is None else np.asarray(q_seed, float)
        best, best_cost = None, np.inf
        for q in ik_flange_all(np.asarray(T_base_tcp, float) @ G.invert(self.spec.T_flange_tcp), self.spec,
                               q6_free=float(seed[5])):
            q = nearest_in_limits(q, seed, self.spec.lower, self.spec.upper)
            if q is None:
                continue
            cost = float(np.sum(_IK_WEIGHTS * (q - seed) ** 2))
            if cost < best_cost:
                best, best_cost = q, cost
        return best

