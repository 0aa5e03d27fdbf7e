"""Peer segmenters: every method runs on the synthetic demo; the shared changepoints → intervals rule; tune."""

from __future__ import annotations

import numpy as np
import pytest
from test_segmentation import FPS, LABELS, make_demo

from pipeline.imitation.baselines import (
    METHODS,
    BaselineInput,
    DevDemo,
    baseline_input,
    intervals_from_changepoints,
    segment,
    tune,
)
from pipeline.scoring_segmentation import miou


@pytest.fixture(scope="module")
def demo_input():
    demo = make_demo(0)
    return demo, baseline_input(demo.pixels, demo.valid, FPS)


def toy_input(energy: np.ndarray, floor: float = 1.0) -> BaselineInput:
    T = len(energy)
    return BaselineInput(
        speed=np.sqrt(2 * energy),
        energy=energy,
        velocity=np.zeros((T, 1, 2)),
        position=np.zeros((T, 1, 2)),
        activity_floor=floor,
        fps=10.0,
        min_duration_s=0.5,
    )


def test_features_are_shared_and_finite(demo_input):
    demo, x = demo_input
    T, n = demo.valid.shape
    assert x.speed.shape == x.energy.shape == (T,) and x.velocity.shape == (T, n, 2) and x.position.shape == (T, n, 2)
    for arr in (x.speed, x.energy, x.velocity, x.position):
        assert np.isfinite(arr).all()  # NaN pixels and losses are handled before any peer sees them
    np.testing.assert_allclose(x.speed**2 / 2, x.energy)
    assert x.activity_floor > 0


@pytest.mark.parametrize("method", list(METHODS))
def test_every_peer_runs_on_the_synthetic_demo(method, demo_input):
    demo, x = demo_input
    ivs = segment(method, x)
    assert ivs, f"{method} found no interval"
    T = len(demo.valid)
    for (a, b), nxt in zip(ivs, [*ivs[1:], (T + 1, T + 1)]):
        assert isinstance(a, int) and isinstance(b, int)
        assert 0 <= a < b <= T and b <= nxt[0]  # sorted, disjoint, in range
        assert (b - a) / FPS >= 0.5  # the shared rule's t̂
    assert 0.0 <= miou([g[:2] for g in demo.gt], ivs) <= 1.0


@pytest.mark.parametrize("method", list(METHODS))
def test_every_peer_finds_nothing_in_a_still_demo(method):
    rng = np.random.default_rng(1)
    pixels = np.array([[100.0 + 30 * j, 200.0] for j in range(len(LABELS))])[None] + rng.normal(
        scale=0.5, size=(150, len(LABELS), 2)
    )
    x = baseline_input(pixels, np.ones((150, len(LABELS)), bool), FPS)
    assert segment(method, x) == []


def test_a_strong_peer_recovers_the_demo(demo_input):
    demo, x = demo_input
    # a sanity check of the plumbing (features + shared rule), not a benchmark
    assert miou([g[:2] for g in demo.gt], segment("ruptures_pelt", x)) > 0.7


def test_shared_rule_active_segments_merge_and_short_ones_drop():
    e = np.zeros(100)
    e[20:40] = 50.0  # 2 s of motion
    e[60:63] = 50.0  # 0.3 s blip, shorter than t̂
    x = toy_input(e)
    assert intervals_from_changepoints([20, 40], x) == [(20, 40)]
    assert intervals_from_changepoints([20, 30, 40], x) == [(20, 40)]  # a cut inside a motion merges away
    assert intervals_from_changepoints([20, 40, 60, 63], x) == [(20, 40)]  # the blip is too short
    assert intervals_from_changepoints([-5, 0, 20, 40, 100, 140], x) == [(20, 40)]  # out-of-range cuts ignored
    assert intervals_from_changepoints([15, 40], x) == [(15, 40)]  # median decides: 20 of 25 frames move
    assert intervals_from_changepoints([], x) == []  # the whole demo's median is idle
    assert intervals_from_changepoints([45], x) == []  # only 20 of [0, 45)'s frames move: idle


def test_tune_picks_the_best_grid_value_on_dev_demos_only():
    dev = []
    for seed in (4, 5):
        d = make_demo(seed)
        dev.append(DevDemo(baseline_input(d.pixels, d.valid, FPS), [g[:2] for g in d.gt]))
    res = tune("ruptures_kernel_rbf", (0.3, 3.0, 30.0), dev, miou)
    assert res.param in (0.3, 3.0, 30.0) and set(res.scores) == {0.3, 3.0, 30.0}
    assert res.score == max(res.scores.values()) and res.scores[30.0] < res.score


def test_unknown_method_lists_valid_ones(demo_input):
    with pytest.raises(ValueError, match="valid: ruptures_pelt, ruptures_kernel_rbf, rbeast"):
        segment("hmm", demo_input[1])
    with pytest.raises(ValueError, match="valid methods"):
        tune("hmm", None, [DevDemo(demo_input[1], [(0, 10)])], miou)
