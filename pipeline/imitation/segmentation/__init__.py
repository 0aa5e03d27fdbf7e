"""Procedure changepoints from kinetic energy: Algorithm 1 and Eq. (16) of the reference paper.

    >>> from pipeline.imitation.segmentation import detect_procedures
    >>> seg = detect_procedures(pixels, valid, labels, fps=30.0)  # pixels (T, n, 2), valid (T, n)
    >>> [(p.target, p.reference, p.t_start, p.t_end) for p in seg.procedures]

One module per step of the paper:

=================  ==========================================================================================
``config.py``      KineticEnergyConfig: t̂ and the masses m (Algorithm 1's parameters), filters, metric distances
``energy.py``      Eq. (16) per part from its pixel track, derivatives, tracker noise floor (step 1)
``occlusion.py``   motion runs per part: bumps and jitter dropped, motion inferred inside losses (input to step 2)
``algorithm1.py``  steps 2–10: Σ energy, threshold raised until every interval lasts >= t̂, O+, edges trimmed
``reference.py``   step 11: O⊥ (the paper's second largest energy, or energy + proximity)
``result.py``      Procedure, Segmentation, SegmentationError: what it returns
=================  ==========================================================================================

The Fig. 3-style energy plot is :func:`pipeline.imitation.plots.plot_energy` (re-exported here).
"""

from pipeline.imitation.plots import plot_energy
from pipeline.imitation.segmentation.algorithm1 import _assign_targets as _assign_targets
from pipeline.imitation.segmentation.algorithm1 import _fallback_threshold as _fallback_threshold
from pipeline.imitation.segmentation.algorithm1 import _trim as _trim
from pipeline.imitation.segmentation.algorithm1 import detect_procedures, pixels_per_metre
from pipeline.imitation.segmentation.config import (
    CONTINUATION_FACTOR,
    ENERGY_FORMS,
    HIDDEN_MOVE_FACTOR,
    REFERENCE_RULES,
    KineticEnergyConfig,
)
from pipeline.imitation.segmentation.energy import EnergyFeatures, energy_features
from pipeline.imitation.segmentation.occlusion import _motion_mask as _motion_mask
from pipeline.imitation.segmentation.result import Procedure, Segmentation, SegmentationError

# (``_name as _name``: private helpers that tests/imitation/test_segmentation.py imports)
__all__ = [
    "CONTINUATION_FACTOR",
    "ENERGY_FORMS",
    "HIDDEN_MOVE_FACTOR",
    "REFERENCE_RULES",
    "EnergyFeatures",
    "KineticEnergyConfig",
    "Procedure",
    "Segmentation",
    "SegmentationError",
    "detect_procedures",
    "energy_features",
    "pixels_per_metre",
    "plot_energy",
]
