"""Eq. (16) of the reference paper: kinetic energy per part from its pixel track (Algorithm 1, step 1).

    >>> from pipeline.imitation.segmentation import energy_features
    >>> f = energy_features(pixels, valid, fps=30.0)  # pixels (T, n, 2), valid (T, n)
    >>> f.energy.shape, f.noise_floor.shape            # (T, n), (n,)

Per part: short gaps filled, longer losses split the track; a median pre-filter, then Savitzky–Golay derivatives
per known run; Eq. (16) as kinetic energy ½ m ‖ρ̇‖² (or as printed, m ∫ ‖(ü u̇, v̈ v̇)‖₂ dt); and the level pure
tracker noise stays below after this filter chain (the noise floor).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.ndimage import median_filter, uniform_filter1d
from scipy.signal import savgol_filter

from pipeline.imitation.segmentation.config import KineticEnergyConfig
from pipeline.intervals import runs as _runs


@dataclass(frozen=True)
class EnergyFeatures:
    """Robust per-part velocities and Eq. (16) energies; shared with the baselines."""

    velocity: np.ndarray  # (T, n, 2) px/s; 0 where unknown
    position: np.ndarray  # (T, n, 2) px, median-filtered, short gaps filled; NaN where unknown
    known: np.ndarray  # (T, n) bool: a velocity estimate exists
    energy: np.ndarray  # (T, n) Eq. (16); 0 where unknown
    noise_floor: np.ndarray  # (n,) energy level that tracker noise alone stays below

    @property
    def total(self) -> np.ndarray:
        """Raw total energy, shape (T,) (Algorithm 1, step 2, before any gating)."""
        return self.energy.sum(axis=1)


def _filter_half_frames(cfg: KineticEnergyConfig, fps: float) -> int:
    """Half the longer of the median and Savitzky–Golay windows, in frames: how far a jump in the track smears."""
    return int(np.ceil(0.5 * max(cfg.median_window_s, cfg.sg_window_s) * fps))


def _odd_frames(seconds: float, fps: float, minimum: int) -> int:
    w = max(minimum, int(round(seconds * fps)))
    return w if w % 2 else w + 1


def _bridge(mask: np.ndarray, max_len: int, also: np.ndarray | None = None) -> np.ndarray:
    """Fill interior False runs shorter than ``max_len`` (or entirely inside ``also``), shape kept."""
    out = mask.copy()
    for a, b in _runs(~mask):
        if a > 0 and b < len(mask) and (b - a < max_len or (also is not None and also[a:b].all())):
            out[a:b] = True
    return out


def _derivatives(x: np.ndarray, cfg: KineticEnergyConfig, fps: float) -> tuple[np.ndarray, ...] | None:
    """Median-filtered positions, velocity, acceleration of one known run, each (L, 2); None if too short.

    Median first because least squares is not robust to the tracker's single-frame outliers; then a
    Savitzky–Golay derivative: a local polynomial fit keeps the bell-shaped velocity peak of a reaching
    motion (min-jerk) with less bias than a Gaussian of equal noise suppression, and differentiates in one step.
    """
    L = len(x)
    w = min(_odd_frames(cfg.sg_window_s, fps, cfg.sg_polyorder + 2), L if L % 2 else L - 1)
    if w <= cfg.sg_polyorder:  # too short to fit a polynomial: velocity unknown
        return None
    xm = median_filter(x, size=(min(_odd_frames(cfg.median_window_s, fps, 3), w), 1), mode="nearest")
    vel = savgol_filter(xm, w, cfg.sg_polyorder, deriv=1, delta=1.0 / fps, axis=0, mode="interp")
    acc = savgol_filter(xm, w, cfg.sg_polyorder, deriv=2, delta=1.0 / fps, axis=0, mode="interp")
    return xm, vel, acc


def _energy(vel: np.ndarray, acc: np.ndarray, mass: float, cfg: KineticEnergyConfig, fps: float) -> np.ndarray:
    """Eq. (16) for one part, shape (L,) from (L, 2) velocity and acceleration."""
    if cfg.energy_form == "kinetic":
        return 0.5 * mass * (vel**2).sum(axis=1)
    power = np.linalg.norm(acc * vel, axis=1)  # ‖(ü u̇, v̈ v̇)‖₂
    w = _odd_frames(cfg.sg_window_s, fps, 3)
    return mass * uniform_filter1d(power, size=w, mode="nearest") * (w / fps)  # ∫_Δt … dt


@lru_cache(maxsize=32)
def _noise_gain(form: str, median_window_s: float, sg_window_s: float, sg_polyorder: int, fps: float) -> float:
    """Mean energy of unit-mass, unit-σ white pixel noise after this exact filter chain.

    Calibrated by running the chain on seeded noise, so it stays right for any filter setting or energy form.
    """
    cfg = KineticEnergyConfig(
        energy_form=form, median_window_s=median_window_s, sg_window_s=sg_window_s, sg_polyorder=sg_polyorder
    )
    _, vel, acc = _derivatives(np.random.default_rng(0).normal(size=(4096, 2)), cfg, fps)
    return float(_energy(vel, acc, 1.0, cfg, fps)[50:-50].mean())


def _noise_sigma(x: np.ndarray, ok: np.ndarray) -> float:
    """Tracker noise σ (px) from the MAD of second differences over really valid triples: smooth motion
    contributes almost nothing to them, white noise contributes variance 6σ²."""
    triple = ok[:-2] & ok[1:-1] & ok[2:]
    if triple.sum() < 10:
        return 0.0
    d2 = (x[2:] - 2 * x[1:-1] + x[:-2])[triple]
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    return float(np.sqrt(np.mean((1.4826 * mad) ** 2 / 6.0)))


def energy_features(
    pixels: np.ndarray,
    valid: np.ndarray,
    fps: float,
    config: KineticEnergyConfig | None = None,
    masses: np.ndarray | None = None,
) -> EnergyFeatures:
    """Robust velocities and Eq. (16) energy per part (Algorithm 1, step 1).

    pixels: (T, n, 2) (u, v) px; valid: (T, n) bool; masses: (n,), default 1. A part lost for at most
    ``max_gap_s`` is interpolated (parts do not teleport while briefly occluded). A longer loss splits the part's
    track into runs that are filtered separately, so a part that re-appears elsewhere never produces a velocity
    spike; its energy is zero while lost.
    """
    cfg = config or KineticEnergyConfig()
    pixels = np.asarray(pixels, dtype=float)
    valid = np.asarray(valid, dtype=bool)
    if pixels.ndim != 3 or pixels.shape[2] != 2 or valid.shape != pixels.shape[:2]:
        raise ValueError(f"pixels must be (T, n, 2) and valid (T, n); got {pixels.shape} and {valid.shape}")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps!r}")
    T, n = valid.shape
    m = np.ones(n) if masses is None else np.asarray(masses, dtype=float)
    ok_all = valid & np.isfinite(pixels).all(axis=2)
    vel, pos = np.zeros((T, n, 2)), np.full((T, n, 2), np.nan)
    known, energy, sigma = np.zeros((T, n), bool), np.zeros((T, n)), np.zeros(n)
    max_gap = int(round(cfg.max_gap_s * fps))
    idx = np.arange(T)
    for j in range(n):
        ok = ok_all[:, j]
        if ok.sum() < 2:
            continue
        sigma[j] = _noise_sigma(pixels[:, j], ok)
        filled = _bridge(ok, max_gap + 1)  # interior gaps of <= max_gap frames
        x = np.stack([np.interp(idx, idx[ok], pixels[ok, j, k]) for k in range(2)], axis=1)
        for a, b in _runs(filled):
            d = _derivatives(x[a:b], cfg, fps)
            if d is None:
                pos[a:b, j] = x[a:b]
                continue
            pos[a:b, j], vel[a:b, j], known[a:b, j] = d[0], d[1], True
            energy[a:b, j] = _energy(d[1], d[2], m[j], cfg, fps)
    gain = _noise_gain(cfg.energy_form, cfg.median_window_s, cfg.sg_window_s, cfg.sg_polyorder, float(fps))
    floor = cfg.noise_factor * m * sigma**2 * gain
    peaks = energy.max(axis=0, initial=0.0)
    typical_peak = float(np.median(peaks[peaks > 0])) if (peaks > 0).any() else 0.0
    floor = np.maximum(floor, cfg.min_floor_fraction * max(typical_peak, 1e-12))
    return EnergyFeatures(velocity=vel, position=pos, known=known, energy=energy, noise_floor=floor)
