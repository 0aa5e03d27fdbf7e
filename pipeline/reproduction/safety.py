"""Force-threshold collision check (paper Sec. 4: FT-300s, 10 N) and the post-collision reaction.

    >>> mon = ForceMonitor(robot, threshold_n=10.0)
    >>> mon.rebase("after grasp")        # the reference value the change is measured from
    >>> if mon.check(): ...              # every control period: True once |Δf| > 10 N
    >>> plot_force_trace(mon.trace, "runs/x/exec/case0_gear1_force.png", threshold_n=10.0)

The monitored quantity is the paper's: the change of the external force on the end effector relative
to its value after the grasp (``rebase``), ‖f(t) − f_ref‖ in newtons, read from the wrist sensor at the
control rate. The force trace (time, |Δf|, f vector, phase) is kept for every procedure so that a
failed one can be plotted.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as p

COLLISION_THRESHOLD_N = 10.0


def external_force(robot) -> np.ndarray:
    """The force (3,) of :meth:`UR5Robot.ft_reading` (sensor frame, payload tared), computed faster.

    Same contacts and the same sign rules as the robot's ``ft_source="contacts"`` reading (the
    unfiltered contact query, whose friction directions are consistent), but vectorised and without
    the torque: ft_reading spends ~1 ms per call in per-contact ``np.cross``, which at the control
    rate was a third of the execution time. Equality with ft_reading is a test."""
    links = set(robot.gripper_links)
    body, client = robot.body, robot.client
    f = np.zeros(3)
    if any(c[3] in links for c in p.getContactPoints(bodyA=body, physicsClientId=client)):
        rows = [(1.0 if c[1] == body else -1.0, *c[7], c[9], c[10], *c[11], c[12], *c[13])
                for c in p.getContactPoints(physicsClientId=client)
                if (c[1] == body and c[3] in links) or (c[2] == body and c[4] in links)]
        if rows:
            a = np.asarray(rows)
            f = (a[:, :1] * (a[:, 4:5] * a[:, 1:4] + a[:, 5:6] * a[:, 6:9] + a[:, 9:10] * a[:, 10:13])).sum(axis=0)
    R = robot.link_T_world(robot.ft_joint)[:3, :3]
    payload = getattr(robot, "_payload", None)  # the tare of UR5Robot.tare (a weight turning with the gripper)
    if payload is not None:
        f = f - payload[0]
    return R.T @ f


@dataclass
class ForceTrace:
    t_s: list[float] = field(default_factory=list)
    delta_n: list[float] = field(default_factory=list)  # ‖f − f_ref‖
    force_n: list[list[float]] = field(default_factory=list)  # f in the sensor frame (3,)
    phase: list[str] = field(default_factory=list)

    def peak(self, phase: str | None = None) -> float:
        vals = [d for d, p in zip(self.delta_n, self.phase) if phase is None or p == phase]
        return float(max(vals)) if vals else 0.0


class ForceMonitor:
    """Watches the wrist F/T sensor of a :class:`~pipeline.sim.robot.UR5Robot` for collisions."""

    def __init__(self, robot, threshold_n: float = COLLISION_THRESHOLD_N, clock=None, confirm: int = 3):
        if threshold_n <= 0:
            raise ValueError(f"threshold_n must be positive, got {threshold_n}")
        self.robot = robot
        self.threshold_n = float(threshold_n)
        self.clock = clock or (lambda: 0.0)
        self.f_ref = np.zeros(3)
        self.trace = ForceTrace()
        self.phase = "idle"
        self.tripped: str | None = None  # phase in which the threshold was crossed
        self.last_delta_n = 0.0
        self.last_force_n = np.zeros(3)
        # A collision is a threshold crossing in ``confirm`` consecutive readings (3 at 120 Hz: 25 ms, about
        # three samples of an FT-300s at 100 Hz). The simulator's rigid contacts produce impulses of 10-15 N
        # lasting one or two control periods when gear teeth or a chamfer engage (measured); a real
        # collision, with the arm still pushing, keeps rising until the arm stops (tests/reproduction).
        self.confirm = max(1, int(confirm))
        self._over = 0

    def rebase(self, phase: str | None = None) -> None:
        """Tare the sensor on the present load (payload included) and measure changes from here."""
        self.robot.tare()
        self.f_ref = external_force(self.robot)
        self._over = 0
        if phase is not None:
            self.phase = phase

    def set_phase(self, phase: str) -> None:
        self.phase = phase

    def read(self) -> np.ndarray:
        """Force (3,) in the sensor frame now, logged."""
        f = external_force(self.robot)
        d = float(np.linalg.norm(f - self.f_ref))
        self.last_force_n, self.last_delta_n = f, d
        tr = self.trace
        tr.t_s.append(float(self.clock()))
        tr.delta_n.append(d)
        tr.force_n.append(f.tolist())
        tr.phase.append(self.phase)
        return f

    def check(self) -> bool:
        """Read once; True (and ``tripped`` set) once the change has exceeded the threshold ``confirm`` times
        in a row."""
        self.read()
        self._over = self._over + 1 if self.last_delta_n > self.threshold_n else 0
        hit = self._over >= self.confirm
        if hit and self.tripped is None:
            self.tripped = self.phase
        return hit

    def force_base(self) -> np.ndarray:
        """The last force change f − f_ref (3,) expressed in the robot base frame."""
        R = self.robot.link_T_world(self.robot.ft_joint)[:3, :3]
        R_base_world = self.robot.T_world_base[:3, :3].T
        return R_base_world @ R @ (self.last_force_n - self.f_ref)


def plot_force_trace(trace: ForceTrace, path: Path, threshold_n: float = COLLISION_THRESHOLD_N,
                     title: str = "") -> Path:
    """PNG of |Δf| over time with the threshold and the phases shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t = np.asarray(trace.t_s)
    fig, ax = plt.subplots(figsize=(8, 3.2))
    if len(t):
        f = np.asarray(trace.force_n)
        ax.plot(t, trace.delta_n, "k-", lw=1.2, label="|Δf| (N)")
        for k, c in zip(range(3), "rgb"):
            ax.plot(t, f[:, k], c + "-", lw=0.6, alpha=0.6, label=f"f_{'xyz'[k]} (N)")
        start = 0
        for i in range(1, len(t) + 1):
            if i == len(t) or trace.phase[i] != trace.phase[start]:
                ax.axvspan(t[start], t[i - 1], alpha=0.07 * (1 + (start % 2)), color="tab:blue")
                ax.text(0.5 * (t[start] + t[i - 1]), threshold_n * 1.15, trace.phase[start], ha="center",
                        fontsize=6, rotation=90)
                start = i
    ax.axhline(threshold_n, color="tab:red", ls="--", lw=1, label=f"threshold {threshold_n:g} N")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("force (N)")
    ax.set_title(title or "wrist force")
    ax.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
