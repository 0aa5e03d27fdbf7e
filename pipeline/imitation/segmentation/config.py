"""Settings of the kinetic-energy segmentation (Algorithm 1's parameters t̂ and m, and everything around them).

    >>> from pipeline.imitation.segmentation import KineticEnergyConfig
    >>> KineticEnergyConfig(t_hat_s=0.5).min_displacement_px  # metric distances turned into this camera's pixels

Algorithm 1 of the reference paper has two parameters: t̂, the shortest procedure (assumption 2), and the mass m of
each part in Eq. (16). The rest are the filters, noise floor and occlusion handling of this implementation, each
with its default here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

REFERENCE_RULES = ("energy", "energy+proximity")
# (the tests named in the comments below are in tests/imitation/test_segmentation.py)
# A part re-found after a loss this many × min_displacement_px (2.4 cm) from where it was lost moved while hidden:
# the hand carried it under cover (a gear lifted and carried to its shaft is re-found ~28 cm away); closer, it may
# be the tracker's re-initialisation bias (~1 cm)
# (test_part_hidden_for_most_of_its_motion_still_makes_its_procedure,
# test_a_part_moved_only_while_hidden_makes_its_procedure_end_there)
HIDDEN_MOVE_FACTOR = 3.0
# A motion shorter than t̂ right after a kept motion of the same part continues it if it moves the part this many ×
# min_displacement_px (1.6 cm): more than a hand bump (~6 mm) or a tracker re-lock (~1 cm); a shaft pushed the last
# 2 cm into its hole after a pause above it reads ~2 cm, the tracker holding the covered shaft short of its seat
# (test_a_short_far_motion_soon_after_the_parts_own_motion_continues_its_procedure)
CONTINUATION_FACTOR = 2.0
ENERGY_FORMS = ("kinetic", "power")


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
    # each part's peak, not the overall peak — one tracker glitch (a resting part's track jumping ~16 cm for a frame
    # or two: a peak 50× that of any real motion) would otherwise raise every part's floor 50× and cut the slow
    # approach and insertion out of every procedure
    # (test_one_tracker_glitch_does_not_raise_every_parts_noise_floor)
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
    # than a transport with the hand covering the part from before the lift to after the release (a gear hidden
    # 5.2 s from the grasp to its seat: test_a_part_hidden_for_its_whole_transport_still_makes_its_procedure),
    # shorter than a part sitting hidden (a shaft covered in its hole for 23 s while parts go onto it:
    # test_a_loss_inside_a_motion_counts_as_motion_only_as_long_as_a_procedure_lasts);
    # the fingertip carry gives up after 6 s too (carry.py)
    max_hidden_motion_s: float = 6.0
    # a far motion shorter than t̂ this soon after a kept motion of the same part continues it (_motion_mask)
    continuation_gap_s: float = 2.0
    # … or up to this long after it while no other part moved: a person holds a part still above its hole before
    # inserting it (the population's slowest: a 1 s stop, a 1.2 s hold, 1.6 s of corrections, ~3.8 s; a
    # hesitant person's shaft held 3 s 3.5 cm above its hole, then pushed in 2 cm in 0.4 s:
    # test_a_part_held_still_above_its_hole_then_pushed_in_is_one_procedure)
    hold_s: float = 6.0
    # release → the part seen again as the hand withdraws: 0.4-0.45 s in the simulated demos (_trim;
    # test_o_plus_re_found_a_re_lock_away_from_its_rest_still_ends_inside_the_loss)
    hand_clearance_s: float = 0.4
    # the part covered by the reaching hand → its lift: the fingers close on it first (the simulated demonstrator
    # closes in 0.3 s; a person's grasp takes 0.2-0.5 s). Without it, a part hidden as the hand arrives begins its
    # procedure at the loss, 0.4 s before its lift (_grasp_frames;
    # test_motion_that_begins_while_the_part_is_hidden_starts_in_the_loss)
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
                     "continuation_gap_s", "hold_s", "hand_grasp_s", "hand_release_s"):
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
