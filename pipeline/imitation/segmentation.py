"""Procedure changepoints from kinetic energy: Algorithm 1 and Eq. (16) of the reference paper.

    .venv/bin/python -c "import numpy as np; from pipeline.imitation.segmentation import detect_procedures; \
r = np.load('runs/d0/repr/representation.npz'); \
print(detect_procedures(r['pixels'], r['valid'], list(r['labels']), fps=30).procedures)"

Data flow (one column per part until the sum)::

    pixels (T, n, 2), valid (T, n)
      │ fill gaps <= max_gap_s; split at longer losses         (no derivative across a loss)
      │ median → Savitzky–Golay derivative, per known run      → velocity (T, n, 2)
      │ Eq. (16) per part                                       → energy_raw_per_part (T, n)
      │ noise floor per part (tracker noise × filter gain)      → noise_floor (n,)
      │ motion runs per part; drop bumps and jitter             → energy_per_part, moving (T, n)
      │ Σ parts of energy while moving (Algorithm 1, step 2)    → energy_total (T,)
      │ threshold raised step by step (steps 3–9)               → intervals [i_start, i_end)
      └ O+ (step 10), O⊥ (step 11 or energy + proximity)        → Segmentation

Intervals are half-open frame ranges: ``i_end`` is the first frame at rest after the falling edge, which is
where the goal pose is read; ``t = i / fps``. Energies are in (mass unit) · px² / s².
"""

from __future__ import annotations

import io
import logging
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.ndimage import median_filter, uniform_filter1d
from scipy.signal import savgol_filter

from pipeline.errors import UserError
from pipeline.intervals import runs as _runs

log = logging.getLogger(__name__)

REFERENCE_RULES = ("energy", "energy+proximity")
# A part re-found after a loss this many × min_displacement_px from where it was lost moved while hidden (a
# transport: seed 311, gear2 re-found 178 px away); closer, it may be the tracker's re-initialisation bias (~6 px)
HIDDEN_MOVE_FACTOR = 3.0
# A motion shorter than t̂ right after a kept motion of the same part continues it if it moves the part this many ×
# min_displacement_px: more than a hand bump (4 px) or a tracker re-lock (~6 px); seed 309: shaft1's push into
# its hole read 13 px (the tracker held the covered shaft 4 px short of its seat)
CONTINUATION_FACTOR = 2.0
ENERGY_FORMS = ("kinetic", "power")


class SegmentationError(UserError, ValueError):
    """The demonstration cannot be segmented (no motion, or not the expected number of procedures).

    ``segmentation`` holds what was found when there is something to show (e.g. to plot it), else None.
    """

    segmentation: Segmentation | None = None


@dataclass(frozen=True)
class KineticEnergyConfig:
    """Settings of the kinetic-energy segmentation; every default lives here."""

    t_hat_s: float = 0.5  # Algorithm 1 parameter t̂: shortest procedure (the paper's assumption 2)
    masses: dict[str, float] = field(default_factory=dict)  # Algorithm 1 parameter m per part; missing → 1
    # "kinetic": W = ½ m ‖ρ̇‖² (work-energy theorem applied to Eq. 16 from rest); "power": Eq. (16) as printed,
    # m ∫_Δt ‖(ü u̇, v̈ v̇)‖₂ dt over a sliding window Δt = sg_window_s (never cancels while decelerating).
    energy_form: Literal["kinetic", "power"] = "kinetic"
    median_window_s: float = 0.1  # median pre-filter: removes single-frame tracker outliers
    sg_window_s: float = 0.2  # Savitzky–Golay window for the derivatives
    sg_polyorder: int = 2
    max_gap_s: float = 0.2  # invalid gaps up to this are interpolated; longer ones are losses (zero energy)
    noise_factor: float = 8.0  # noise floor = noise_factor × mean energy of pure tracker noise
    # floor never below this × the typical peak energy (noise-free input): the median over the parts that moved of
    # each part's peak, not the overall peak — one tracker glitch (seed 703: gear3 jumped 100 px in a frame, peak
    # 5e6 against ~1e5 for every real motion) would otherwise raise every part's floor 50× and cut the slow
    # approach and insertion out of every procedure (all six procedures of 703 ended early, mIoU 0.60)
    min_floor_fraction: float = 1e-4
    min_pause_s: float = 0.1  # idle gaps shorter than this are bridged; a rest >= 0.3 s stays a separation
    # Distances are metric: what a part does on the table. Algorithm 1 runs on the pixel tracks, so each distance is
    # turned into pixels with ``px_per_m``, the demo's own scale at the parts' depth (pixels_per_metre: f / depth;
    # DEFAULT_PX_PER_M, the default camera's 600 px at 0.95 m, where none is given). 1 cm ≈ 6.3 px there.
    min_displacement_m: float = 0.0079  # a motion run that moves its part less than this is jitter or a bump
    settle_s: float = 0.2  # window after a run / procedure where rest positions are read
    threshold_step_fraction: float = 0.005  # Algorithm 1, step 4: Ŵ grows by this × max(W̄) per step
    reference_rule: Literal["energy", "energy+proximity"] = "energy+proximity"
    proximity_tie_m: float = 0.019  # candidates this close (seen in the image) to the nearest one count as co-located
    coaxial_m: float = 0.0127  # an earlier O+ this close to its O⊥ (in the image) sits on its axis
    merge_same_target: bool = True  # consecutive intervals moving the same O+ are one procedure
    trim_to_target: bool = True  # an interval's edges are where O+ starts / stops moving (_trim)
    settle_radius_m: float = 0.0063  # O+ at rest this close to its end (start) position has arrived (_trim); 0: off
    lift_away_m: float = 0.05  # a run that carried its part this far and back is a motion (a lift and a put-down)
    # longest loss still counted as motion, inside a motion run or as a whole hidden move (_motion_mask): longer
    # than a transport with the hand covering the part before the lift and after the release (seed 711: gear1 lost
    # for 5.2 s from the grasp to its seat; 4 s missed its procedure), shorter than a part sitting hidden (seed
    # 408: shaft1 23 s in its hole under the hand); the fingertip carry gives up after 6 s too (carry.py)
    max_hidden_motion_s: float = 6.0
    # a far motion shorter than t̂ this soon after a kept motion of the same part continues it (_motion_mask)
    continuation_gap_s: float = 2.0
    hand_clearance_s: float = 0.4  # release → the part seen again as the hand withdraws (_trim; dev demos 300, 302)
    # the part covered by the reaching hand → its lift: the fingers close on it first (the simulated demonstrator
    # closes in 0.3 s; a person's grasp takes 0.2-0.5 s). Seed 909: gear3 and gear1, hidden as the hand arrived,
    # each began its procedure 12 frames before its lift, at the loss (_grasp_frames)
    hand_grasp_s: float = 0.3
    # fingers opening to let go of a part take at least this long (the quickest person of pipeline/sim/people.py)
    hand_release_s: float = 0.15
    infer_in_losses: bool = True  # a motion seen from a loss's end began inside the loss (_motion_mask)
    px_per_m: float = 600.0 / 0.95  # image scale at the parts' depth (detect_procedures sets the demo's own)

    # the metric distances in pixels of this demo's camera
    min_displacement_px = property(lambda self: self.min_displacement_m * self.px_per_m)
    proximity_tie_px = property(lambda self: self.proximity_tie_m * self.px_per_m)
    coaxial_px = property(lambda self: self.coaxial_m * self.px_per_m)
    settle_radius_px = property(lambda self: self.settle_radius_m * self.px_per_m)

    def __post_init__(self) -> None:
        positive = ("t_hat_s", "median_window_s", "sg_window_s", "max_gap_s", "noise_factor", "settle_s")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"KineticEnergyConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.px_per_m > 0:
            raise ValueError(f"KineticEnergyConfig.px_per_m must be > 0, got {self.px_per_m!r}")
        for name in ("min_floor_fraction", "min_pause_s", "min_displacement_m", "proximity_tie_m", "coaxial_m",
                     "continuation_gap_s", "hand_grasp_s", "hand_release_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"KineticEnergyConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 < self.threshold_step_fraction < 1:
            raise ValueError(f"threshold_step_fraction must be in (0, 1), got {self.threshold_step_fraction!r}")
        if self.min_pause_s >= self.t_hat_s:
            raise ValueError(f"min_pause_s ({self.min_pause_s}) must be < t_hat_s ({self.t_hat_s})")
        if self.reference_rule not in REFERENCE_RULES:
            raise ValueError(f"reference_rule {self.reference_rule!r}; valid: {', '.join(REFERENCE_RULES)}")
        if self.energy_form not in ENERGY_FORMS:
            raise ValueError(f"energy_form {self.energy_form!r}; valid: {', '.join(ENERGY_FORMS)}")
        min_order = 2 if self.energy_form == "power" else 1  # "power" needs the second derivative
        if not min_order <= self.sg_polyorder <= 5:
            raise ValueError(f"sg_polyorder must be in [{min_order}, 5] for energy_form={self.energy_form!r}")
        bad = {k: m for k, m in self.masses.items() if not m > 0}
        if bad:
            raise ValueError(f"masses must be > 0, got {bad}")

    def mass_vector(self, labels: list[str]) -> np.ndarray:
        """Masses in label order, shape (n,)."""
        unknown = sorted(set(self.masses) - set(labels))
        if unknown:
            raise ValueError(f"masses given for unknown parts {unknown}; parts: {', '.join(labels)}")
        return np.array([float(self.masses.get(lab, 1.0)) for lab in labels])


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


def _filter_half_frames(cfg: KineticEnergyConfig, fps: float) -> int:
    """Half the longer of the median and Savitzky–Golay windows, in frames: how far a jump in the track smears."""
    return int(np.ceil(0.5 * max(cfg.median_window_s, cfg.sg_window_s) * fps))


def _clearance_frames(cfg: KineticEnergyConfig, fps: float) -> int:
    """Frames from the release to the part seen again as the hand withdraws (``hand_clearance_s``): the latest a
    motion hidden by the hand can have ended before the part is re-found (_motion_mask, _hidden_moves, _trim)."""
    return int(round(cfg.hand_clearance_s * fps))


def _grasp_frames(cfg: KineticEnergyConfig, fps: float) -> int:
    """Frames from a resting part's loss under the reaching hand to its lift (``hand_grasp_s``): the earliest a
    motion hidden by the hand can have begun (_motion_mask, _hidden_moves, _trim)."""
    return int(round(cfg.hand_grasp_s * fps))


def _onset_after_grasp(d_px: float, v_px_s: float, fps: float, loss: int, cfg: KineticEnergyConfig) -> int:
    """:func:`_onset_frames` for a motion seen first as the part is re-found after a ``loss`` frames long: it began
    inside the loss, but not before the fingers closed on the part (``hand_grasp_s`` after the loss began)."""
    return _onset_frames(d_px, v_px_s, fps, max(loss - _grasp_frames(cfg, fps), 1))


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


def _rest_position(pos: np.ndarray, a: int, b: int) -> np.ndarray:
    """Median known position over frames [a, b) of one part, shape (2,); NaN if none."""
    seg = pos[max(a, 0) : max(b, 0)]
    seg = seg[np.isfinite(seg).all(axis=1)]
    return np.median(seg, axis=0) if len(seg) else np.full(2, np.nan)


def _position_near(pos: np.ndarray, i: int, s: int, after: bool) -> np.ndarray:
    """Rest position just after (or before) frame i, falling back to the other side."""
    first, second = ((i, i + s), (i - s, i)) if after else ((i - s, i), (i, i + s))
    p = _rest_position(pos, *first)
    return p if np.isfinite(p).all() else _rest_position(pos, *second)


def _loss_before(known: np.ndarray, i: int) -> int:
    """First frame of the loss (run of unknown frames) that ends just before frame i; i if frame i-1 is known."""
    seen = np.flatnonzero(known[:i])
    return int(seen[-1]) + 1 if len(seen) else 0


def _loss_after(known: np.ndarray, i: int) -> int:
    """End (exclusive) of the loss that starts at frame i; i if frame i is known."""
    seen = np.flatnonzero(known[i:])
    return i + int(seen[0]) if len(seen) else len(known)


def _onset_frames(d_px: float, v_px_s: float, fps: float, room: int) -> int:
    """Frames a motion seen only from its first known frame (``v_px_s`` fast, ``d_px`` from where the part rested
    before it was lost) has been going on: from rest at constant acceleration, d = ½ a τ² and v = a τ give
    τ = 2 d / v. At most ``room`` (the loss: the part rested where it was last seen); 0 without evidence."""
    if not (np.isfinite(d_px) and d_px > 0 and v_px_s > 0):
        return 0
    return int(min(room, np.ceil(2.0 * d_px / v_px_s * fps)))


def _motion_mask(f: EnergyFeatures, j: int, cfg: KineticEnergyConfig, fps: float,
                 mass: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kept motion runs, rejected runs and energy inferred inside losses of part j, each shape (T,).

    A run of energy above the part's noise floor is a motion only if it is seen for >= t̂ (the paper's assumption 2:
    no procedure is shorter) and displaces the part by >= min_displacement_px. A hand bumping a resting part
    (short) and apparent motion of a part occluded by the hand (long but the part ends where it was) fail the
    test, so they never become a procedure nor add to an O+ / O⊥ energy.
    A kept run that begins as the part re-appears from a loss (the hand closing on it hides it at the lift: seed
    501, gear1 re-found 0.33 s after its lift, already at 90 px/s) started inside the loss: the run is extended
    back by τ = 2 d / v (:func:`_onset_frames`) with the energy ramping up as (k/τ)², and symmetrically a run that
    ends as the part is lost while still moving and re-appears at rest elsewhere (``infer_in_losses``).
    A part seen at rest, lost, and re-found at rest far from there (HIDDEN_MOVE_FACTOR) moved while hidden with no
    motion seen at all (seed 408: shaft1 paused above its hole, was pushed in under the hand and re-found seated
    18 px lower): the loss up to the hand's clearance before it is seen again is a motion run of its own, at the
    energy of the slowest motion that covers that distance in that time (:func:`_hidden_moves`).
    """
    above = f.known[:, j] & (f.energy[:, j] > f.noise_floor[j])
    above = _bridge(above, int(round(cfg.min_pause_s * fps)), also=~f.known[:, j])  # a loss does not end a run
    keep, reject = np.zeros_like(above), np.zeros_like(above)
    s = int(round(cfg.settle_s * fps))
    fill = np.zeros(len(above))
    known, pos, speed = f.known[:, j], f.position[:, j], np.linalg.norm(f.velocity[:, j], axis=1)
    last_end, last_left = None, np.full(2, np.nan)  # end of the last kept run, where it left the part
    for a, b in _runs(above):
        p_start, p_end = _position_near(pos, a, s, False), _position_near(pos, b, s, True)
        p_left = p_end  # where the run leaves the part: where it is re-found at rest if it was lost moving
        k_in = k_out = 0  # frames of motion inferred inside the loss before / after the run
        hidden_s = 0.0  # … where the part moved far while hidden: evidence of motion (HIDDEN_MOVE_FACTOR)
        if cfg.infer_in_losses and (l0 := _loss_before(known, a)) < a:  # seen first already moving
            rest = _rest_position(pos, l0 - s, l0)
            d = float(np.linalg.norm(pos[a] - rest))
            k_in = _onset_after_grasp(d, speed[a], fps, a - l0, cfg)
            if k_in and d >= HIDDEN_MOVE_FACTOR * cfg.min_displacement_px:
                p_start, hidden_s = rest, hidden_s + k_in / fps
        if cfg.infer_in_losses and (l1 := _loss_after(known, b)) > b and l1 < len(known):  # lost while moving
            rest = _rest_position(pos, l1, l1 + s)
            d = float(np.linalg.norm(rest - pos[b - 1]))
            k_out = _onset_frames(d, speed[b - 1], fps, l1 - b)
            if k_out:
                p_left = rest
            if k_out and d >= HIDDEN_MOVE_FACTOR * cfg.min_displacement_px:
                if l1 - b <= cfg.max_hidden_motion_s * fps:
                    # re-found at rest far from where it was lost: the hand moved it while hiding it, and let go
                    # no later than hand_clearance_s before it is seen again (the bound _trim uses too). τ = 2d/v
                    # alone rests on the speed in the last frame before the loss, an SG derivative at a loss's
                    # edge (seed 806: shaft1 pushed into its hole under the hand, hidden 3.5 s; 1 px more at the
                    # edge gave τ = 12 instead of 89 frames, and its procedure ended 76 frames early)
                    k_out = max(k_out, l1 - _clearance_frames(cfg, fps) - b)
                p_end, hidden_s = rest, hidden_s + k_out / fps
        disp = np.linalg.norm(p_end - p_start)
        moved = not np.isfinite(disp) or disp >= cfg.min_displacement_px  # unseen on a side: no evidence of a bump
        # … or carried far and back: a person who lifts a part and puts it down again where it stood before grasping
        # it anew carries it lift_away_m or more (seen in the image) for a net few millimetres; a bump strays a few
        # millimetres, the track of a part covered by the hand up to ~3 cm (a shaft while a gear is put onto it)
        # (test_a_part_put_down_and_grasped_again_is_one_procedure)
        seen = known[a:b]
        if not moved and seen.any() and np.isfinite(p_start).all():
            away = np.linalg.norm(pos[a:b][seen] - p_start, axis=1).max()
            moved = bool(away >= cfg.lift_away_m * cfg.px_per_m)
        # a loss inside the run is no evidence of motion; one the part left displaced is (seed 311: gear2 hidden
        # by the hand from its lift to above shaft2, seen for 0.2 s before the pause there: a 0.2 s run, kept)
        seen_s = f.known[a:b, j].sum() / fps + hidden_s
        ok = seen_s >= cfg.t_hat_s and moved
        # shorter than t̂ but far (CONTINUATION_FACTOR) soon after a motion of the same part: the same procedure going
        # on after a pause — t̂ bounds procedures, not their pieces (seed 309: shaft1 paused 1.5 s above its hole,
        # then pushed in 18 px in 0.5 s, mostly under the hand; seen moving 0.37 s). Far from where that motion
        # left it, not only from where this run began: a slow push under the hand is seen as steps, a held track
        # and a jump (seed 909: shaft2 pushed 11 px into its hole in four runs of 3-9 px), and a run lost while
        # moving leaves the part where it is re-found (seed 909: gear1 seen lowered 9 px onto shaft1, then
        # hidden by the hand, re-found 9 px lower still)
        if not ok and last_end is not None and a - last_end <= cfg.continuation_gap_s * fps:
            far = CONTINUATION_FACTOR * cfg.min_displacement_px
            ok = bool(disp >= far or np.linalg.norm(p_left - last_left) >= far)
        if ok:
            last_end, last_left = b, p_left
        (keep if ok else reject)[a:b] = True
        if not (ok and cfg.infer_in_losses):
            continue
        # a loss inside the run (bridged above): the part went on moving while hidden, at an unknown speed. Its
        # energy there is unknown, not zero: the floor keeps W̄ > 0, so the run stays one interval. With zeros,
        # the frame the part is re-found in (seed 302: gear3 hidden by the hand for 3 s onto shaft2) was a 1-frame
        # interval, and Algorithm 1 raised Ŵ until the slow insertions of every procedure were cut off.
        for p, q in _runs(~known[a:b]):  # … but a part hidden for longer than a procedure lasts is not moving
            if q - p <= cfg.max_hidden_motion_s * fps:  # all that time (seed 408: shaft1 hidden for 23 s in its hole)
                fill[a + p : a + q] = f.noise_floor[j]
        fill[a - k_in : a] = f.energy[a, j] * (np.arange(1, k_in + 1) / (k_in + 1)) ** 2  # the onset ramp
        keep[a - k_in : a] = True
        fill[b : b + k_out] = f.energy[b - 1, j] * (np.arange(k_out, 0, -1) / (k_out + 1)) ** 2
        keep[b : b + k_out] = True
    if cfg.infer_in_losses:
        for a, b, e in _hidden_moves(f, j, keep, cfg, fps, mass):
            keep[a:b], fill[a:b] = True, e
    return keep, reject, fill


def _hidden_moves(f: EnergyFeatures, j: int, keep: np.ndarray, cfg: KineticEnergyConfig, fps: float,
                  mass: float) -> list[tuple[int, int, float]]:
    """(start, end, energy) of motions of part j that happened inside a loss: the part rested before it (no kept
    run ends where the loss begins; a kept run where it is re-found may reach back into the loss, not over all of
    it), and is re-found >= HIDDEN_MOVE_FACTOR × min_displacement_px from where it was lost — farther than the
    tracker's re-initialisation bias. The motion starts ``hand_grasp_s`` after it is lost (the hand closed on it or
    pushed it) and ends ``hand_clearance_s`` before it is seen again (the hand let go, then withdrew; a loss too
    short for both holds no move: seed 903, a re-initialisation elsewhere), at the constant speed that covers the
    distance in that time (for the "power" form, no speed is known: the noise floor). A loss longer than
    ``max_hidden_motion_s`` is no evidence of when the part moved: skipped.
    Glimpses — the part seen for less than t̂ between two losses — are part of the loss: no rest is read from
    them (seed 703: gear0 lowered 22 px onto its seat under the hand, seen for 8 and 3 frames on the way down,
    so no single loss moved it 15 px, and its procedure ended 67 frames early)."""
    known, pos, s = f.known[:, j], f.position[:, j], int(round(cfg.settle_s * fps))
    clear = _clearance_frames(cfg, fps)
    lost = ~known
    for a, b in _runs(known):
        if a > 0 and b < len(known) and b - a < cfg.t_hat_s * fps:
            lost[a:b] = True
    out = []
    for l0, l1 in _runs(lost):
        if l0 == 0 or l1 >= len(known) or keep[l0 - 1] or (l1 - l0) > cfg.max_hidden_motion_s * fps:
            continue
        if keep[l1] and keep[l0:l1].all():  # seen moving as it is re-found, inferred back over the whole loss
            continue
        d = float(np.linalg.norm(_rest_position(pos, l1, l1 + s) - _rest_position(pos, l0 - s, l0)))
        if not d >= HIDDEN_MOVE_FACTOR * cfg.min_displacement_px:
            continue
        start, end = l0 + _grasp_frames(cfg, fps), l1 - clear
        if end <= start:  # no time for the hand to close on it, move it and withdraw: a re-initialisation elsewhere
            continue
        v = np.array([[d / ((end - start) / fps), 0.0]])
        e = float(_energy(v, np.zeros_like(v), mass, cfg, fps)[0])  # ("power": 0 without an acceleration)
        out.append((start, end, max(e, float(f.noise_floor[j]))))
    return out


def _trim(a: int, b: int, tgt: int, moving: np.ndarray, f: EnergyFeatures, cfg: KineticEnergyConfig,
          fps: float, predicted: np.ndarray | None = None,
          measured: np.ndarray | None = None) -> tuple[int, int, int]:
    """[a, b) cut to O+'s own motion (``trim_to_target``). A procedure is O+'s motion (the ground truth's lift to
    release); what other parts show at its edges is the tracker, not the assembly. Seed 501: shaft2, hidden
    under gear2 as it came down, was re-found 6 px off and slid back for 0.7 s after gear2 had stopped; Algorithm
    1's sum kept the interval open 24 frames past the release.
    Then O+'s own edges: O+ came to rest (energy at its noise floor) within ``settle_radius_px`` of where it rests
    after the procedure, and what its track does after that goes nowhere — the in-hand prediction following the
    opening hand for 0.4 s after the release (seed 300, shaft1), a tracker re-locking on it — so the procedure
    ends at that rest; symmetrically at the start (the hand nudging the part before the lift).
    At the end a stretch where O+ was ``predicted`` (followed with the fingertips while hidden in the hand) counts
    as a loss: once the hand has let go, the prediction follows the hand, not the part (seed 306: gear1 predicted
    17 px off its seat, then dragged along by the withdrawing hand until the part was seen again)."""
    own = np.flatnonzero(moving[a:b, tgt])
    if not len(own):
        return a, b, tgt
    a, b = a + int(own[0]), a + int(own[-1]) + 1
    if cfg.settle_radius_px <= 0:
        return a, b, tgt
    a0, b0 = a, b
    s, r = int(round(cfg.settle_s * fps)), cfg.settle_radius_px
    known, pos, e, mid = f.known[:, tgt], f.position[:, tgt], f.energy[:, tgt], (a + b) // 2
    speed = np.linalg.norm(f.velocity[:, tgt], axis=1)
    end, start = _position_near(pos, b, s, True), _position_near(pos, a, s, False)
    off_end, off_start = np.linalg.norm(pos - end, axis=1), np.linalg.norm(pos - start, axis=1)  # NaN: unknown
    losses = _runs(~known[a:b])
    hidden = ~known if predicted is None else ~known | predicted[:, tgt]
    if measured is not None:  # a short gap bridged by interpolation is no measurement either: between the prediction
        hidden |= ~measured[:, tgt]  # leaving with the hand and the part re-found it is a fake motion
    ends = _runs(hidden[a:b])  # at the end, a predicted stretch is a loss too
    # re-found "where it then rests": within a tracker re-lock's reach of that rest (seed 303: shaft1 re-found
    # 4.6 px above its seat, the tracker converging onto it over 6 frames; with the settle radius the procedure
    # lasted until the re-lock had settled, 22 frames past the release)
    relock = max(r, CONTINUATION_FACTOR * cfg.min_displacement_px)
    # (after the filters' transient: the median and Savitzky–Golay windows straddle the jump from the in-hand
    # prediction, which followed the withdrawing hand, to the part re-found where it was let go)
    settle = a + (ends[-1][1] if ends else 0) + _filter_half_frames(cfg, fps)
    # … and then at rest: a part re-found still being pushed home (seen moving for longer than a re-lock takes to
    # converge, half of t̂) ends where that seen motion ends (test_a_part_re_found_still_moving_ends_where_seen)
    seen_moving = int(((e > f.noise_floor[tgt]) & known)[min(settle, b):b].sum())
    if (ends and a + ends[-1][1] < b and np.all(off_end[min(settle, b - 1) : b] <= relock)
            and seen_moving < 0.5 * cfg.t_hat_s * fps):
        # lost while still moving, re-found where it then rests: it came to rest inside the loss. At least
        # τ = 2 d / v after it was last seen moving; and a part hidden by the hand is seen again once the hand has
        # let go and withdrawn, hand_clearance_s after the release (seed 300: shaft2 lost going into its hole,
        # re-found 13 frames after the release; seed 302: gear3 hidden for 3 s, re-found 12 frames after)
        l0, l1 = a + ends[-1][0], a + ends[-1][1]
        clear = l1 - _clearance_frames(cfg, fps)
        # followed in the hand, or hidden from the procedure's start (seed 904: gear1 hidden for its whole 5.2 s
        # transport, re-found 2 px from its seat and re-locked onto it over 6 frames, which counted as motion and
        # ended the procedure 20 frames late): no kinematic estimate
        if l0 == a or (predicted is not None and predicted[l0:l1, tgt].any()):
            b = max(l0, clear)
            # the prediction follows the fingertips: once it leaves the place where the part is re-found the hand has
            # let go, at least the quickest fingers' opening (hand_release_s) before — a slow person's hand clears
            # the part later than hand_clearance_s after the release
            # (test_a_part_let_go_ends_before_the_prediction_leaves_with_the_hand)
            if predicted is not None:
                near = np.flatnonzero(predicted[l0:l1, tgt] & (off_end[l0:l1] <= relock))
                if len(near):
                    b = min(b, max(l0 + 1, l0 + int(near[-1]) + 1 - int(round(cfg.hand_release_s * fps))))
        else:
            b = max(l0 + _onset_frames(float(np.linalg.norm(pos[l1] - pos[l0 - 1])), speed[l0 - 1], fps, l1 - l0),
                    clear)
    else:
        # … after the last frame it was farther than that: a pause on the way is no arrival (seed 909: gear0 held
        # 0.5 s 10 px above its seat before the last descent; the procedure ended at that pause, 55 frames early)
        rest = known & (e <= f.noise_floor[tgt]) & (off_end <= relock)
        away = np.flatnonzero(off_end[mid:b] > relock)  # (NaN, unseen: no evidence either way)
        lo = mid + (int(away[-1]) + 1 if len(away) else 0)
        if len(near := np.flatnonzero(rest[lo:b])):
            b = lo + int(near[0])
    if losses and (l1 := a + losses[0][1]) < b and losses[0][0] > 0 and np.all(off_start[a : a + losses[0][0]] <= r):
        l0 = a + losses[0][0]
        a = l1 - _onset_after_grasp(float(np.linalg.norm(pos[l1] - pos[l0 - 1])), speed[l1], fps, l1 - l0, cfg)
    else:
        # … before the first frame it was farther than a re-lock: a part lifted and put down again beside where it
        # stood, then grasped anew, left at that lift (test_a_part_put_down_and_grasped_again_is_one_procedure)
        rest = known & (e <= f.noise_floor[tgt]) & (off_start <= r)
        away = np.flatnonzero(off_start[a:mid] > relock)
        hi = a + int(away[0]) if len(away) else mid
        if len(near := np.flatnonzero(rest[a:hi])):
            a = a + int(near[-1]) + 1
    return (a, b, tgt) if b > a else (a0, b0, tgt)  # (a part seen only inside one loss: no edge evidence)


def _find_changepoints(w_total: np.ndarray, threshold: float, pause: int) -> list[tuple[int, int]]:
    """Algorithm 1, step 5: binarise W̄ > Ŵ; rising edges start, falling edges end a procedure. Idle gaps
    shorter than ``pause`` frames are a slow phase inside one procedure (a re-grasp, a velocity minimum), not rest."""
    return _runs(_bridge(w_total > threshold, pause))


def _assign_targets(ivs: list[tuple[int, int]], e_moving: np.ndarray, merge: bool) -> list[tuple[int, int, int]]:
    """Algorithm 1, step 10: O+ = argmax of accumulated (moving) energy; optionally merge consecutive intervals
    with the same O+ (one procedure cut by a pause or a tracking loss: the chain moves each part once).

    With ``merge``, the chain's assumption is used here too: a part whose procedure is over (a later interval had
    another O+) is placed and does not move again, so it is no O+ candidate; an interval in which only placed
    parts moved is a disturbance (a mounted shaft jostled or re-locked as a gear lands on it), not a procedure:
    it is left out, and the interval after it may go on the procedure before it (seed 302: gear3, "shaft2
    jostled", gear3 re-found after 3 s under the hand)."""
    out: list[tuple[int, int, int]] = []
    placed: set[int] = set()
    for a, b in ivs:
        acc = e_moving[a:b].sum(axis=0)
        if merge:
            acc[list(placed)] = 0.0
            if not acc.max(initial=0.0) > 0:
                continue
        tgt = int(np.argmax(acc))
        if merge and out and out[-1][2] == tgt:
            out[-1] = (out[-1][0], b, tgt)
        else:
            if merge and out:
                placed.add(out[-1][2])
            out.append((a, b, tgt))
    return out


def _choose_reference(
    tgt: int,
    acc: np.ndarray,
    acc_moving: np.ndarray,
    dist: np.ndarray,
    done: list[Procedure],
    labels: list[str],
    cfg: KineticEnergyConfig,
) -> tuple[int, tuple[str, ...]]:
    """Algorithm 1, step 11, or its energy+proximity variant; returns (index of O⊥, ordered candidates).

    acc / acc_moving: (n,) accumulated energy over the interval, all of it / only inside kept motion runs;
    dist: (n,) pixel distance from O+ at rest after the procedure (NaN: unseen).
    O⊥ barely moves in a real demo, so its accumulated energy is mostly tracker noise (worst for the parts the
    hand occludes) and the paper's second largest is close to a coin toss. The part O+ comes to rest on is the
    stronger cue. energy+proximity: (1) candidates are the parts within proximity_tie_px of the nearest one;
    (2) a candidate placed earlier onto a support and resting on its axis (it ended within coaxial_px
    of it: a gear on a shaft, not a shaft beside the baseplate's centre) is replaced by that support, since
    what lands on the sleeve lands on its support (gear3 ends over gear2 → shaft2); (3) the paper's energy cue
    then decides, counted only inside real motion runs (a reference held or pushed along with O+), and with no
    such motion the nearest candidate wins.
    """
    others = np.array([k for k in range(len(labels)) if k != tgt])
    if cfg.reference_rule == "energy" or not np.isfinite(dist[others]).any():
        if cfg.reference_rule != "energy":
            log.warning("no part visible at rest after %s's procedure: O⊥ by energy alone", labels[tgt])
        return int(others[np.argmax(acc[others])]), ()
    seen = others[np.isfinite(dist[others])]
    cand = set(seen[dist[seen] <= dist[seen].min() + cfg.proximity_tie_px].tolist())
    changed = True
    while changed:
        changed = False
        for p in done:
            c, r = labels.index(p.target), labels.index(p.reference)
            if c in cand and p.final_distance_px.get(p.reference, np.inf) <= cfg.coaxial_px:
                cand.discard(c)
                cand.add(r)  # the support may sit a little farther than the tie distance (it is lower down)
                changed = True
    ordered = sorted(cand, key=lambda k: (-acc_moving[k], dist[k]))
    return ordered[0], tuple(labels[k] for k in ordered)


def _fallback_threshold(w_total: np.ndarray, e_moving: np.ndarray, cfg: KineticEnergyConfig, fps: float, pause: int,
                        step: float) -> tuple[list[tuple[int, int, int]], float]:
    """(intervals of at least t̂, threshold) at the lowest Ŵ with the most such intervals; shorter ones dropped."""
    best: list[tuple[int, int, int]] = []
    best_thr = 0.0
    for k in range(int(np.ceil(1.0 / cfg.threshold_step_fraction))):
        ivs = [(a, b) for a, b in _find_changepoints(w_total, k * step, pause) if (b - a) / fps >= cfg.t_hat_s]
        if not ivs:
            break
        found = _assign_targets(ivs, e_moving, cfg.merge_same_target)
        if len(found) > len(best):
            best, best_thr = found, k * step
    return best, best_thr


def pixels_per_metre(poses: np.ndarray, valid: np.ndarray, K: np.ndarray) -> float:
    """Image scale (px per metre, sideways) at the depth the parts were seen at: mean focal length / median depth of
    every valid pose. A camera twice as far, or with half the focal length, shows a part's motion half as many
    pixels; the segmentation's metric distances follow it (tests/imitation/test_segmentation.py pins it)."""
    z = np.asarray(poses)[..., 2, 3][np.asarray(valid, bool)]
    z = z[np.isfinite(z) & (z > 0)]
    if len(z) == 0:
        raise ValueError("pixels_per_metre: no valid pose with a positive depth")
    return float(0.5 * (K[0][0] + K[1][1]) / np.median(z))


def detect_procedures(
    pixels: np.ndarray,
    valid: np.ndarray,
    labels: list[str],
    fps: float,
    config: KineticEnergyConfig | None = None,
    expected_procedures: int | None = None,
    predicted: np.ndarray | None = None,
    px_per_m: float | None = None,
) -> Segmentation:
    """Algorithm 1: procedure intervals with O+ and O⊥ from pixel trajectories.

    ``px_per_m``: the camera's image scale at the parts' depth (:func:`pixels_per_metre`), which turns the config's
    metric distances into pixels; None keeps the config's (the default camera's).

    ``predicted`` (T, n) bool, optional: frames where a part's pixels are not measured but predicted (it was hidden
    in the hand and followed with the fingertips: Representation.carried); they are used as motion, and at a
    procedure's end like a loss (_trim).

    pixels: (T, n, 2) float (u, v) px; valid: (T, n) bool; labels: (n,) part names; fps: frames per second.
    ``expected_procedures`` only turns a different count into a clear SegmentationError (the caller decides).
    """
    cfg = config or KineticEnergyConfig()
    if px_per_m is not None:
        cfg = replace(cfg, px_per_m=float(px_per_m))
    log.debug("kinetic-energy segmentation with %s", cfg)
    labels = [str(x) for x in labels]
    if len(labels) != np.shape(valid)[1] or len(set(labels)) != len(labels):
        raise ValueError(f"labels must be {np.shape(valid)[1]} unique names, got {labels}")
    mass = cfg.mass_vector(labels)
    f = energy_features(pixels, valid, fps, cfg, mass)
    T, n = f.energy.shape
    masks = [_motion_mask(f, j, cfg, fps, float(mass[j])) for j in range(n)]
    moving = np.stack([k for k, _, _ in masks], axis=1)
    cleaned = np.where(np.stack([r for _, r, _ in masks], axis=1), 0.0, f.energy) + np.stack([e for *_, e in masks], 1)
    e_moving = cleaned * moving
    w_total = e_moving.sum(axis=1)  # Algorithm 1, step 2, over moving parts only
    if not w_total.max(initial=0.0) > 0:
        raise SegmentationError(
            f"no procedure found: no part moved >= {cfg.min_displacement_px} px for >= "
            f"{cfg.t_hat_s} s above tracker noise (is the demonstration empty?)"
        )
    # Algorithm 1, steps 3–9. The paper starts at Ŵ = min(W̄) and steps by min(W̄); on raw energy min(W̄) is
    # noise, so every frame is active and one demo-long interval passes the t̂ test. W̄ here is exactly 0 at rest,
    # so we start at Ŵ = 0 (strict >) and step by a fraction of max(W̄), which needs no positive minimum.
    pause, step = int(round(cfg.min_pause_s * fps)), cfg.threshold_step_fraction * w_total.max()
    accepted: list[tuple[int, int, int]] | None = None
    threshold = 0.0
    for k in range(int(np.ceil(1.0 / cfg.threshold_step_fraction))):
        threshold = k * step
        found = _assign_targets(_find_changepoints(w_total, threshold, pause), e_moving, cfg.merge_same_target)
        if not found:
            break
        if all((b - a) / fps >= cfg.t_hat_s for a, b, _ in found):  # steps 6–9
            accepted = found
            break
    if accepted is None:
        # A short burst that survives every threshold (a tracker re-initialised onto a wrong spot, then
        # corrected) makes the paper's rule fail outright. By the paper's assumption 2 an interval shorter than
        # t̂ is never a procedure, so drop such bursts: take the lowest threshold that keeps the most intervals
        # of at least t̂, and warn.
        accepted, threshold = _fallback_threshold(w_total, e_moving, cfg, fps, pause, step)
        if not accepted:
            raise SegmentationError(f"no energy threshold gives procedures that last >= t̂ = {cfg.t_hat_s} s")
        log.warning("no energy threshold gives only intervals >= t̂ = %.2f s; kept the %d longer ones at Ŵ = %.3g "
                    "and dropped shorter bursts (tracking artefacts)", cfg.t_hat_s, len(accepted), threshold)
    if cfg.trim_to_target:
        measured = np.asarray(valid, bool) & np.isfinite(np.asarray(pixels, float)).all(axis=2)
        accepted = [_trim(a, b, tgt, moving, f, cfg, fps, predicted, measured) for a, b, tgt in accepted]
    s = int(round(cfg.settle_s * fps))
    procedures: list[Procedure] = []
    for a, b, tgt in accepted:
        acc = cleaned[a:b].sum(axis=0)
        end = np.array([_position_near(f.position[:, j], b, s, True) for j in range(n)])  # (n, 2)
        if not np.isfinite(end[tgt]).all() and (i1 := _loss_after(f.known[:, tgt], b)) < T:
            end[tgt] = _rest_position(f.position[:, tgt], i1, i1 + s)  # O+ hidden at its end: where it is re-found
        dist = np.linalg.norm(end - end[tgt], axis=1)
        ref, cands = _choose_reference(tgt, acc, e_moving[a:b].sum(axis=0), dist, procedures, labels, cfg)
        procedures.append(
            Procedure(
                target=labels[tgt],
                reference=labels[ref],
                i_start=a,
                i_end=b,
                t_start=a / fps,
                t_end=b / fps,
                energy={lab: float(acc[j]) for j, lab in enumerate(labels)},
                final_distance_px={lab: float(dist[j]) for j, lab in enumerate(labels) if j != tgt},
                reference_candidates=cands,
            )
        )
    active = np.zeros(T, bool)
    for p in procedures:
        active[p.i_start : p.i_end] = True
    seg = Segmentation(
        procedures=procedures,
        labels=tuple(labels),
        fps=float(fps),
        energy_raw_per_part=f.energy,
        energy_per_part=cleaned,
        moving=moving,
        energy_total=w_total,
        noise_floor=f.noise_floor,
        threshold=float(threshold),
        active=active,
        config=cfg,
    )
    if expected_procedures is not None and len(procedures) != expected_procedures:
        found_s = "; ".join(f"{p.target}→{p.reference} {p.t_start:.1f}–{p.t_end:.1f} s" for p in procedures)
        err = SegmentationError(f"expected {expected_procedures} procedures, found {len(procedures)}: {found_s}")
        err.segmentation = seg
        raise err
    return seg


def plot_energy(seg: Segmentation, path: Path) -> None:
    """Write a Fig. 3-style PNG: per-part moving energy stacked, raw total, threshold, labelled procedures."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from pipeline.io.atomic import atomic_write_bytes

    t = seg.t
    fig = Figure(figsize=(11, 4), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.stackplot(t, (seg.energy_per_part * seg.moving).T, labels=seg.labels, alpha=0.85)
    ax.plot(t, seg.energy_raw_per_part.sum(axis=1), color="0.4", lw=0.6, label="raw total (Eq. 16)")
    ax.axhline(seg.threshold, color="k", ls="-", lw=0.8, label=f"threshold Ŵ = {seg.threshold:.3g}")
    ax.axhline(seg.noise_floor.sum(), color="k", ls=":", lw=0.8, label="noise floor Σ")
    top = max(float(seg.energy_total.max(initial=0.0)), 1e-12)
    for p in seg.procedures:
        ax.axvspan(p.t_start, p.t_end, color="tab:green", alpha=0.12)
        ax.text(
            0.5 * (p.t_start + p.t_end),
            1.0,
            f"{p.target} → {p.reference}",
            ha="center",
            va="bottom",
            fontsize=7,
            transform=ax.get_xaxis_transform(),
        )
    ax.set(
        xlabel="time (s)",
        ylabel="kinetic energy (m·px²/s²)",
        xlim=(t[0], t[-1]),
        ylim=(0, 1.05 * top),
        title="Procedure changepoints (Algorithm 1): O+ → O⊥\n",
    )
    fig.legend(loc="outside right upper", fontsize=7)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    atomic_write_bytes(Path(path), buf.getvalue())
