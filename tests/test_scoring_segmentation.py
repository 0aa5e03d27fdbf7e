"""Segmentation metrics on hand-made examples (DESIGN.md, bench `segmentation`)."""

import pytest

from pipeline.scoring_segmentation import (
    LabelledInterval,
    chain_correct,
    frame_metrics,
    miou,
    score_segmentation,
    seconds_to_frames,
)


def test_perfect_prediction():
    gt = [(10, 20), (30, 45)]
    s = score_segmentation(gt, gt, n_frames=50)
    assert (s.miou, s.accuracy, s.precision, s.recall) == (1.0, 1.0, 1.0, 1.0)
    assert s.chain_correct is None


def test_disjoint_prediction():
    s = score_segmentation([(0, 10)], [(20, 30)], n_frames=40)
    assert (s.miou, s.precision, s.recall) == (0.0, 0.0, 0.0)
    assert s.accuracy == pytest.approx(20 / 40)  # frames 10–19 and 30–39 are idle in both


def test_partial_overlap_by_hand():
    # gt 0–9, pred 5–14 in 20 frames: TP 5, FP 5, FN 5, TN 5
    assert miou([(0, 10)], [(5, 15)]) == pytest.approx(5 / 15)
    assert frame_metrics([(0, 10)], [(5, 15)], 20) == pytest.approx((0.5, 0.5, 0.5))


def test_best_match_is_most_overlap_not_highest_iou():
    # (0, 4): overlap 4, IoU 0.4; (3, 20): overlap 7, IoU 0.35 → the latter is "the one that overlaps it most"
    assert miou([(0, 10)], [(0, 4), (3, 20)]) == pytest.approx(7 / 20)


def test_one_prediction_over_two_procedures_and_a_missed_one():
    assert miou([(0, 10), (20, 30)], [(0, 30)]) == pytest.approx(10 / 30)
    assert miou([(0, 10), (20, 30)], [(0, 10)]) == pytest.approx(0.5)  # the unmatched one scores 0
    assert miou([(0, 10)], []) == 0.0


def test_empty_prediction_gets_no_precision_credit():
    assert frame_metrics([(0, 10)], [], 20) == (0.5, 0.0, 0.0)


def test_chain_correct_uses_the_same_best_match():
    gt = [
        LabelledInterval(0, 10, "gear0", "baseplate"),
        LabelledInterval(20, 30, "shaft1", "baseplate"),
        LabelledInterval(40, 50, "gear1", "shaft1"),
    ]
    pred = [
        LabelledInterval(1, 11, "gear0", "baseplate"),  # right
        LabelledInterval(21, 29, "shaft1", "gear0"),  # wrong O⊥
        LabelledInterval(60, 70, "gear1", "shaft1"),
    ]  # right labels but overlaps nothing
    assert chain_correct(gt, pred) == pytest.approx(1 / 3)
    s = score_segmentation(gt, pred, n_frames=80, chain=True)
    assert s.chain_correct == pytest.approx(1 / 3)
    assert set(s.to_dict()) == {"miou", "accuracy", "precision", "recall", "chain_correct"}


def test_invalid_input_is_refused():
    with pytest.raises(ValueError, match="i_start < i_end"):
        miou([(10, 5)], [])
    with pytest.raises(ValueError, match="n_frames"):
        score_segmentation([(0, 10)], [(5, 25)], n_frames=20)
    with pytest.raises(ValueError, match="at least one ground-truth"):
        miou([], [(0, 1)])
    with pytest.raises(TypeError, match="LabelledInterval"):
        score_segmentation([(0, 10)], [(0, 10)], n_frames=20, chain=True)


def test_seconds_to_frames():
    assert seconds_to_frames(1.0, 2.5, 30.0) == (30, 75)
