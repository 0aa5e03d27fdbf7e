"""Segmentation metrics for the ``segmentation`` benchmark (DESIGN.md, benchmark contract). Scoring only.

    >>> from pipeline.scoring_segmentation import score_segmentation
    >>> score_segmentation([(10, 20)], [(10, 20)], n_frames=30).miou
    1.0

Intervals are half-open frame ranges [i_start, i_end). Definitions (DESIGN.md):

* a frame is *active* if it is inside a procedure; ``accuracy``, ``precision`` and ``recall`` are frame-wise on
  active vs idle (0/0 counts as 0: a method that predicts nothing gets no precision credit);
* ``miou`` is the mean over ground-truth procedures of the IoU between each and the predicted procedure that
  overlaps it most (most shared frames, ties to the higher IoU, then the earlier one), 0 if none overlaps;
* ``chain_correct`` is the fraction of ground-truth procedures whose best-matching prediction (the same match)
  has the right O+ and O⊥.

Ground truth comes from the simulator's ``gt/`` folder; this module and the benchmarks are the only readers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np

Interval = tuple[int, int]


class LabelledInterval(NamedTuple):
    """A procedure: frames [i_start, i_end) in which ``target`` (O+) is brought to ``reference`` (O⊥)."""

    i_start: int
    i_end: int
    target: str
    reference: str


@dataclass(frozen=True)
class SegmentationScore:
    miou: float
    accuracy: float
    precision: float
    recall: float
    chain_correct: float | None  # None when the predictions carry no O+ / O⊥ (the peer methods)

    def to_dict(self) -> dict:
        return asdict(self)


def seconds_to_frames(t_start: float, t_end: float, fps: float) -> Interval:
    """[t_start, t_end) in seconds → half-open frame range, rounded to the nearest frame."""
    return int(round(t_start * fps)), int(round(t_end * fps))


def _check(intervals: Sequence[Sequence], what: str, n_frames: int | None = None) -> list[Interval]:
    out = []
    for iv in intervals:
        a, b = int(iv[0]), int(iv[1])
        if not 0 <= a < b or (n_frames is not None and b > n_frames):
            raise ValueError(f"{what} interval {(a, b)} is not 0 <= i_start < i_end <= n_frames ({n_frames})")
        out.append((a, b))
    return out


def _overlap(a: Interval, b: Interval) -> int:
    return max(0, min(a[1], b[1]) - max(a[0], b[0]))


def _iou(a: Interval, b: Interval) -> float:
    inter = _overlap(a, b)
    return inter / ((a[1] - a[0]) + (b[1] - b[0]) - inter) if inter else 0.0


def best_match(gt: Interval, pred: Sequence[Interval]) -> int | None:
    """Index of the prediction sharing most frames with ``gt`` (ties: higher IoU, then earlier); None if none."""
    best, key = None, (0, 0.0)
    for k, p in enumerate(pred):
        cand = (_overlap(gt, p), _iou(gt, p))
        if cand[0] > 0 and cand > key:
            best, key = k, cand
    return best


def miou(gt: Sequence[Sequence], pred: Sequence[Sequence]) -> float:
    """Mean over ground-truth procedures of the IoU with their best-overlapping prediction (0 if none)."""
    g, p = _check(gt, "ground-truth"), _check(pred, "predicted")
    if not g:
        raise ValueError("miou needs at least one ground-truth procedure")
    return float(np.mean([0.0 if (k := best_match(iv, p)) is None else _iou(iv, p[k]) for iv in g]))


def active_mask(intervals: Sequence[Sequence], n_frames: int) -> np.ndarray:
    """Frame-wise activity, shape (n_frames,) bool."""
    m = np.zeros(n_frames, bool)
    for a, b in _check(intervals, "", n_frames):
        m[a:b] = True
    return m


def frame_metrics(gt: Sequence[Sequence], pred: Sequence[Sequence], n_frames: int) -> tuple[float, float, float]:
    """(accuracy, precision, recall), frame-wise on active vs idle."""
    g, p = active_mask(gt, n_frames), active_mask(pred, n_frames)
    tp = int((g & p).sum())
    accuracy = float((g == p).mean()) if n_frames else 0.0
    precision = tp / int(p.sum()) if p.any() else 0.0
    recall = tp / int(g.sum()) if g.any() else 0.0
    return accuracy, precision, recall


def chain_correct(gt: Sequence[LabelledInterval], pred: Sequence[LabelledInterval]) -> float:
    """Fraction of ground-truth procedures whose best-matching prediction has the right O+ and O⊥."""
    if not gt:
        raise ValueError("chain_correct needs at least one ground-truth procedure")
    spans = _check([(p.i_start, p.i_end) for p in pred], "predicted")
    hits = 0
    for g in gt:
        k = best_match((int(g.i_start), int(g.i_end)), spans)
        hits += k is not None and (pred[k].target, pred[k].reference) == (g.target, g.reference)
    return hits / len(gt)


def score_segmentation(
    gt: Sequence[Sequence], pred: Sequence[Sequence], n_frames: int, chain: bool = False
) -> SegmentationScore:
    """All bench fields for one demo; with ``chain`` (ours), gt and pred are LabelledIntervals and
    chain_correct is computed, otherwise it is None."""
    spans_gt = _check(gt, "ground-truth", n_frames)
    spans_pred = _check(pred, "predicted", n_frames)
    if chain and not all(isinstance(x, LabelledInterval) for x in [*gt, *pred]):
        raise TypeError("chain=True needs LabelledInterval ground truth and predictions")
    acc, prec, rec = frame_metrics(spans_gt, spans_pred, n_frames)
    return SegmentationScore(
        miou=miou(spans_gt, spans_pred),
        accuracy=acc,
        precision=prec,
        recall=rec,
        chain_correct=chain_correct(gt, pred) if chain else None,
    )
