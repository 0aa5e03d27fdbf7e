"""Per-procedure traces of an execution, beside ``execute.json``: what the wrist F/T read and where the TCP went.

    runs/<name>/exec/traces/seed100_1_gear0.npz      (trace_name(100, 1, "gear0"))
      t_s (N,)          simulated seconds of each F/T reading (one per control period)
      delta_n (N,)      |Δf| = ‖f − f_ref‖ of each reading, N (what the force watch compares with its threshold)
      phase (N,)        the executor's phase at each reading ("transport", "insert", …)
      threshold_n ()    the force watch's threshold, N
      tcp_t_s (M,)      optional: times of the TCP samples, s
      tcp_m (M, 3)      optional: TCP position in the robot-base frame, m
      plan_t_s (K,)     optional: times of the planned path, s
      plan_m (K, 3)     optional: the planned TCP path (DA-DMP) in the robot-base frame, m

    >>> ProcedureTrace(t_s, delta_n, phase, 10.0, tcp_t_s=t, tcp_m=p).save(out / "traces" / trace_name(100, 1, "gear0"))
    >>> tr = ProcedureTrace.load(path)

The name follows the force plots of ``execute`` (``seed100_1_gear0_force.png``): seed, procedure number from 1, O+.
Read by the viewer (pipeline/viz/rerun_log.py). Written atomically, like every stage output.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import UserError
from pipeline.io.atomic import atomic_write_bytes

TRACES_DIR = "traces"


def trace_name(seed: int, k: int, target: str) -> str:
    """File name of procedure ``k`` (from 1) with O+ ``target`` in the case of ``seed``."""
    return f"seed{int(seed)}_{int(k)}_{target}.npz"


def _path(t: np.ndarray | None, p: np.ndarray | None, name: str) -> tuple[np.ndarray | None, np.ndarray | None]:
    if (t is None) != (p is None):
        raise ValueError(f"{name}_t_s and {name}_m come together")
    if t is None:
        return None, None
    t, p = np.asarray(t, float).reshape(-1), np.asarray(p, float)
    if p.shape != (len(t), 3):
        raise ValueError(f"{name}_m has shape {p.shape}, want ({len(t)}, 3)")
    return t, p


@dataclass
class ProcedureTrace:
    t_s: np.ndarray  # (N,) s
    delta_n: np.ndarray  # (N,) N
    phase: np.ndarray  # (N,) str
    threshold_n: float
    tcp_t_s: np.ndarray | None = None  # (M,) s
    tcp_m: np.ndarray | None = None  # (M, 3) T_base_tcp translation
    plan_t_s: np.ndarray | None = None  # (K,) s
    plan_m: np.ndarray | None = None  # (K, 3) planned TCP positions, base frame

    def __post_init__(self) -> None:
        self.t_s = np.asarray(self.t_s, float).reshape(-1)
        self.delta_n = np.asarray(self.delta_n, float).reshape(-1)
        self.phase = np.asarray(self.phase).astype(str).reshape(-1)
        if not len(self.delta_n) == len(self.phase) == len(self.t_s):
            raise ValueError(f"t_s, delta_n and phase differ in length: {len(self.t_s)}, {len(self.delta_n)}, "
                             f"{len(self.phase)}")
        self.threshold_n = float(self.threshold_n)
        self.tcp_t_s, self.tcp_m = _path(self.tcp_t_s, self.tcp_m, "tcp")
        self.plan_t_s, self.plan_m = _path(self.plan_t_s, self.plan_m, "plan")

    def save(self, path: Path) -> None:
        extra = {}
        for name in ("tcp_t_s", "tcp_m", "plan_t_s", "plan_m"):
            if getattr(self, name) is not None:
                extra[name] = getattr(self, name)
        buf = io.BytesIO()
        np.savez_compressed(buf, t_s=self.t_s, delta_n=self.delta_n, phase=self.phase,
                            threshold_n=np.float64(self.threshold_n), **extra)
        atomic_write_bytes(Path(path), buf.getvalue())

    @classmethod
    def load(cls, path: Path) -> ProcedureTrace:
        path = Path(path)
        try:
            z = np.load(path, allow_pickle=False)
            missing = [k for k in ("t_s", "delta_n", "phase", "threshold_n") if k not in z]
            if missing:
                raise UserError(f"{path} lacks {', '.join(missing)}")
            get = lambda k: z[k] if k in z else None  # noqa: E731
            return cls(z["t_s"], z["delta_n"], z["phase"], float(z["threshold_n"]), get("tcp_t_s"), get("tcp_m"),
                       get("plan_t_s"), get("plan_m"))
        except (ValueError, OSError) as e:
            raise UserError(f"{path} is not a valid execution trace ({e})") from e
