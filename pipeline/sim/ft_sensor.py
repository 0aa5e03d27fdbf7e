"""A wrist force sensor as a real cell has one (a Robotiq FT-300 on a UR5's flange), on top of the simulator's
exact contact forces.

    reading(t) = sat( R_ws^T · (f_contacts + m_tool · (g − a_tool)) + bias(t) + noise(t) ),  held between samples

- **Rate**: the FT-300 streams 100 samples/s; a control period between two samples reads the last one again.
- **Noise**: Gaussian, per axis, ``noise_n`` (N): 0.1 N across the tool and 0.2 N along it by default, within
  the 0.1–0.5 N a real FT-300 shows.
- **Bias**: an offset before any tare (``offset_n`` per axis) that drifts as a random walk (``drift_n_per_sqrt_s``,
  temperature): a tare zeroes what it reads then; the drift goes on after it.
- **Tool load**: the mass below the sensor (the gripper, ``tool_mass_kg``) weighs on it and, when the arm
  accelerates, pushes with its inertia: m (g − a) in the sensor frame. A grasped part's weight and inertia are
  already in the contact forces on the pads.
- **Saturation**: each axis clips at ``saturation_n`` (the FT-300's ±300 N range).

``UR5Robot`` uses it when ``RobotConfig.ft_model`` is set: ``wrist_force`` is the reading less the tare, ``tare``
stores the reading at rest (as a real sensor's zero does). Deterministic for a seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline import geometry as G


@dataclass(frozen=True)
class FTSensorConfig:
    rate_hz: float = 100.0
    noise_n: tuple[float, float, float] = (0.1, 0.1, 0.2)
    offset_n: float = 2.0  # each axis's zero before a tare: uniform within ± this
    drift_n_per_sqrt_s: float = 0.02  # random walk of the zero: ~0.15 N over a one-minute procedure
    tool_mass_kg: float | None = None  # None: the mass of the gripper's links in the URDF
    saturation_n: float = 300.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.rate_hz <= 0 or self.saturation_n <= 0:
            raise ValueError("rate_hz and saturation_n must be positive")
        if min(self.noise_n) < 0 or self.offset_n < 0 or self.drift_n_per_sqrt_s < 0:
            raise ValueError("noise, offset and drift must be >= 0")


class FTSensor:
    """The sensor's state: its drifting zero, the last sample and when it was taken."""

    def __init__(self, cfg: FTSensorConfig, tool_mass_kg: float):
        self.cfg = cfg
        self.mass = float(cfg.tool_mass_kg if cfg.tool_mass_kg is not None else tool_mass_kg)
        self.rng = np.random.default_rng([cfg.seed, 300])
        self.bias = self.rng.uniform(-cfg.offset_n, cfg.offset_n, 3)
        self._t_bias = 0.0
        self._t_next = -math.inf  # when the next sample is due (every 1/rate_hz on the sensor's own clock)
        self._sample = np.zeros(3)

    def read(self, t_s: float, f_contacts_world: np.ndarray, R_world_sensor: np.ndarray,
             a_tool_world: np.ndarray) -> np.ndarray:
        """The sensor's raw force (3,) N, sensor frame, at time ``t_s`` (a new sample every 1/rate_hz)."""
        cfg = self.cfg
        if t_s < self._t_next - 1e-9:
            return self._sample.copy()
        period = 1.0 / cfg.rate_hz
        self._t_next = t_s + period if not math.isfinite(self._t_next) else self._t_next + period * (
            1 + math.floor((t_s - self._t_next) / period + 1e-9))
        dt = max(0.0, t_s - self._t_bias)
        self.bias = self.bias + self.rng.normal(0.0, cfg.drift_n_per_sqrt_s * math.sqrt(dt), 3)
        self._t_bias = t_s
        f_world = np.asarray(f_contacts_world, float) + self.mass * (G.GRAVITY - np.asarray(a_tool_world, float))
        f = np.asarray(R_world_sensor, float).T @ f_world + self.bias + self.rng.normal(0.0, 1.0, 3) * cfg.noise_n
        self._sample = np.clip(f, -cfg.saturation_n, cfg.saturation_n)
        return self._sample.copy()
