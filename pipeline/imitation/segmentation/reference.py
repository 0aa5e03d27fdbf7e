"""O⊥, the part O+ is put onto: Algorithm 1, step 11 of the reference paper, or its energy+proximity variant.

The paper takes the part with the second largest accumulated energy over the procedure. ``reference_rule=
"energy+proximity"`` (the default) takes the part O+ comes to rest next to, resolved to the support of a part
placed on its axis earlier, with the paper's energy cue deciding between co-located candidates.
"""

from __future__ import annotations

import logging

import numpy as np

from pipeline.imitation.segmentation.config import KineticEnergyConfig
from pipeline.imitation.segmentation.result import Procedure

log = logging.getLogger(__name__)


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
