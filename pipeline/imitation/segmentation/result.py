"""What Algorithm 1 returns: procedures (the changepoints cp with O+ and O⊥, Algorithm 1, step 16) and the
signals behind them (the paper's Fig. 3).

Intervals are half-open frame ranges: ``i_end`` is the first frame at rest after the falling edge, which is
where the goal pose is read; ``t = i / fps``. Energies are in (mass unit) · px² / s².
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.errors import UserError
from pipeline.imitation.segmentation.config import KineticEnergyConfig


class SegmentationError(UserError, ValueError):
    """The demonstration cannot be segmented (no motion, or not the expected number of procedures).

    ``segmentation`` holds what was found when there is something to show (e.g. to plot it), else None.
    """

    segmentation: Segmentation | None = None


@dataclass(frozen=True)
class Procedure:
    """One procedure: O+ moved onto O⊥ in frames [i_start, i_end)."""

    target: str  # O+
    reference: str  # O⊥
    i_start: int  # rising edge (first active frame)
    i_end: int  # falling edge (first frame at rest; exclusive)
    t_start: float  # s
    t_end: float  # s
    energy: dict[str, float]  # accumulated energy per part over the interval (Algorithm 1, steps 10–11)
    final_distance_px: dict[str, float]  # pixel distance from O+ to each other part at rest after i_end
    reference_candidates: tuple[str, ...] = ()  # co-located parts the energy+proximity rule chose from

    def to_dict(self) -> dict:
        """JSON-ready (an unseen part's distance is None)."""
        return {
            "target": self.target,
            "reference": self.reference,
            "t_start": self.t_start,
            "t_end": self.t_end,
            "i_start": self.i_start,
            "i_end": self.i_end,
            "energy": self.energy,
            "final_distance_px": {k: (v if np.isfinite(v) else None) for k, v in self.final_distance_px.items()},
            "reference_candidates": list(self.reference_candidates),
        }


@dataclass(frozen=True)
class Segmentation:
    """Everything Algorithm 1 found, and what a plot of the paper's Fig. 3 needs."""

    procedures: list[Procedure]
    labels: tuple[str, ...]
    fps: float
    energy_raw_per_part: np.ndarray  # (T, n) Eq. (16) energy
    energy_per_part: np.ndarray  # (T, n) same, with bumps and occlusion jitter removed
    moving: np.ndarray  # (T, n) bool: inside a kept motion run of that part
    energy_total: np.ndarray  # (T,) Σ energy_per_part · moving: the signal Algorithm 1 binarises
    noise_floor: np.ndarray  # (n,)
    threshold: float  # accepted Ŵ
    active: np.ndarray  # (T,) bool: inside a procedure
    config: KineticEnergyConfig

    @property
    def intervals(self) -> list[tuple[int, int]]:
        return [(p.i_start, p.i_end) for p in self.procedures]

    @property
    def t(self) -> np.ndarray:
        return np.arange(len(self.energy_total)) / self.fps
