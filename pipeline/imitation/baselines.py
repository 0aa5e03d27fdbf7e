"""Peer segmenters for the segmentation benchmark (DESIGN.md, bench ``segmentation``).

    .venv/bin/python -c "import numpy as np; from pipeline.imitation.baselines import baseline_input, segment; \
r = np.load('runs/d0/repr/representation.npz'); x = baseline_input(r['pixels'], r['valid'], fps=30); \
print(segment('ruptures_pelt', x))"

Same input for every method: the representation's pixel trajectories, turned into features by the same robust
pre-processing as ours (:func:`pipeline.imitation.segmentation.energy_features`: short gaps filled, median +
Savitzky–Golay derivatives, zero velocity during long losses, unit masses), so a difference in the table is a
difference of segmentation, not of filtering. What each method reads:

* ``ruptures_pelt``, ``ruptures_kernel_rbf``, ``rbeast``, ``bocd``, ``fastsst`` (generic 1-D detectors): the total
  speed s(t) = √(2 W̄(t)) = ‖all parts' pixel velocities‖ in px/s, divided by its standard deviation. Speed rather
  than energy: its noise is far less heavy-tailed, which the Gaussian / Student-t models assume.
* ``zvc`` (Fod et al. 2002): the 2n per-part velocity components as the degrees of freedom.
* ``pca`` (Barbič et al. 2004): the 2n per-part pixel positions.

ONE RULE turns every method's changepoints into active intervals (:func:`intervals_from_changepoints`):
changepoints cut [0, T) into segments; a segment is active iff its median raw total energy W̄ exceeds the tracker
noise floor F = Σ parts' noise floors (the level pure tracker noise stays below, the same estimate ours uses),
i.e. more than half of its frames move; adjacent active segments merge into one interval (detectors also cut at
accelerations inside one motion); intervals shorter than t̂ = 0.5 s (the paper's assumption 2) are dropped.
The rule needs no ground truth and has no free parameter, so only each method's own parameter is tuned, with
:func:`tune`, on development demos only.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from pipeline.imitation.segmentation import KineticEnergyConfig, energy_features

Interval = tuple[int, int]  # half-open frame range [i_start, i_end)


@dataclass(frozen=True)
class BaselineInput:
    """Features of one demo that the peer methods read."""

    speed: np.ndarray  # (T,) px/s, √(2 W̄) with unit masses
    energy: np.ndarray  # (T,) raw total energy W̄ (Eq. 16, unit masses)
    velocity: np.ndarray  # (T, n, 2) px/s, 0 where unknown
    position: np.ndarray  # (T, n, 2) px, gaps filled from the nearest known frame (no NaN)
    activity_floor: float  # F: total energy that tracker noise alone stays below
    fps: float
    min_duration_s: float = 0.5  # t̂

    @property
    def z(self) -> np.ndarray:
        """Speed / its standard deviation, shape (T,); zeros if nothing moves."""
        sd = float(self.speed.std())
        return self.speed / sd if sd > 0 else np.zeros_like(self.speed)


def baseline_input(
    pixels: np.ndarray, valid: np.ndarray, fps: float, config: KineticEnergyConfig | None = None
) -> BaselineInput:
    """Features from pixels (T, n, 2) and valid (T, n), with ours' pre-processing (unit masses)."""
    cfg = config or KineticEnergyConfig()
    f = energy_features(pixels, valid, fps, cfg)
    pos = f.position.copy()
    idx = np.arange(len(pos))
    for j in range(pos.shape[1]):
        ok = np.isfinite(pos[:, j]).all(axis=1)
        for k in range(2):
            pos[:, j, k] = np.interp(idx, idx[ok], pos[ok, j, k]) if ok.any() else 0.0
    return BaselineInput(
        speed=np.sqrt(2.0 * f.total),
        energy=f.total,
        velocity=f.velocity,
        position=pos,
        activity_floor=float(f.noise_floor.sum()),
        fps=float(fps),
        min_duration_s=cfg.t_hat_s,
    )


def intervals_from_changepoints(changepoints: Sequence[int], x: BaselineInput) -> list[Interval]:
    """The one rule shared by all peers (module docstring): changepoints → active intervals."""
    T = len(x.energy)
    cuts = sorted({int(c) for c in changepoints if 0 < int(c) < T})
    out: list[Interval] = []
    for a, b in zip([0, *cuts], [*cuts, T]):
        if np.median(x.energy[a:b]) > x.activity_floor:
            if out and out[-1][1] == a:
                out[-1] = (out[-1][0], b)
            else:
                out.append((a, b))
    return [(a, b) for a, b in out if (b - a) / x.fps >= x.min_duration_s]


def _min_size(x: BaselineInput) -> int:
    return max(2, int(round(0.1 * x.fps)))  # 0.1 s: no segment shorter than the derivative filter's support


def ruptures_pelt(x: BaselineInput, penalty: float = 30.0) -> list[Interval]:
    """ruptures.Pelt with the Gaussian mean–variance cost (model="normal") on the standardised speed."""
    import ruptures as rpt

    if not x.z.any():
        return []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # ruptures' notice that constant segments get a small bias
        algo = rpt.Pelt(model="normal", min_size=_min_size(x), jump=1)
    bkps = algo.fit(x.z[:, None]).predict(pen=penalty)
    return intervals_from_changepoints(bkps, x)


def ruptures_kernel_rbf(x: BaselineInput, penalty: float = 1.0) -> list[Interval]:
    """ruptures.KernelCPD with the RBF kernel (bandwidth by ruptures' median heuristic) on the standardised speed."""
    import ruptures as rpt

    if not x.z.any():
        return []
    bkps = rpt.KernelCPD(kernel="rbf", min_size=_min_size(x)).fit(x.z[:, None]).predict(pen=penalty)
    return intervals_from_changepoints(bkps, x)


def rbeast(x: BaselineInput, min_probability: float = 0.5) -> list[Interval]:
    """Rbeast.beast (Bayesian piecewise-linear trend, no seasonality) on the standardised speed; keeps the trend
    changepoints whose posterior probability is >= ``min_probability``. Up to one changepoint per t̂/2 is allowed."""
    import Rbeast

    if not x.z.any():
        return []
    max_cp = int(np.clip(len(x.z) / (0.5 * x.min_duration_s * x.fps), 10, 200))
    o = Rbeast.beast(
        x.z,
        start=0,
        deltat=1,
        season="none",
        tcp_minmax=[0, max_cp],
        torder_minmax=[0, 1],
        tseg_minlength=_min_size(x),
        mcmc_seed=1,
        quiet=True,
        print_progress=False,
        print_param=False,
        print_warning=False,
    )
    cp, pr = np.atleast_1d(o.trend.cp), np.atleast_1d(o.trend.cpPr)
    keep = np.isfinite(cp) & np.isfinite(pr) & (pr >= min_probability)
    return intervals_from_changepoints(np.round(cp[keep]).astype(int).tolist(), x)


def bocd(x: BaselineInput, hazard_frames: float = 100.0) -> list[Interval]:
    """The ``bocd`` package (Adams & MacKay 2007): constant hazard 1/hazard_frames, Student-t predictive with a
    standard normal-gamma prior, on the standardised speed. A changepoint is placed where the MAP run length
    drops, at the start of the new run. (bocd 0.1.2 is used as shipped, including its posterior update.)"""
    import bocd as bocd_pkg

    det = bocd_pkg.BayesianOnlineChangePointDetection(
        bocd_pkg.ConstantHazard(hazard_frames), bocd_pkg.StudentT(mu=0, kappa=1, alpha=1, beta=1)
    )
    cps, prev = [], 0
    for t, v in enumerate(x.z):
        det.update(v)
        r = int(np.argmax(det.belief))
        if r < prev:
            cps.append(t + 1 - r)
        prev = r
    return intervals_from_changepoints(cps, x)


def fastsst(x: BaselineInput, k_sigma: float = 0.5) -> list[Interval]:
    """fastsst.SingularSpectrumTransformation (window t̂, 2 components, exact SVD so runs are repeatable) on the
    standardised speed. Changepoints are the score's peaks above its mean + k_sigma · std, at least a window
    apart, moved back by the lag: the score at t compares the windows ending at t and at t − lag.

    The signal is passed as already scaled: fastsst's own min-max scaling to [1, 2] makes the constant direction
    dominate every Hankel subspace, and the score then ignores the rest ↔ motion changes almost entirely."""
    from scipy.signal import find_peaks

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # numba's performance hint, compiled at import
            from fastsst import SingularSpectrumTransformation
    except ImportError as e:  # fastsst is installed without its dependencies (scripts/setup.sh)
        raise ImportError(f"fastsst needs numba and scikit-learn: {e}") from e
    w = max(4, int(round(x.min_duration_s * x.fps)))
    if not x.z.any() or len(x.z) <= 3 * w:
        return []
    sst = SingularSpectrumTransformation(win_length=w, n_components=2, use_lanczos=False, is_scaled=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba's performance hint on non-contiguous arrays
        score = sst.score_offline(x.z.astype(float))
    if not score.max() > 0:
        return []
    peaks, _ = find_peaks(score, height=score.mean() + k_sigma * score.std(), distance=w)
    return intervals_from_changepoints((peaks - sst.lag).tolist(), x)


def zvc(x: BaselineInput, min_amplitude_px: float = 5.0, n_dofs: int = 2, window_s: float = 0.3) -> list[Interval]:
    """Zero-velocity crossings (Fod et al. 2002) on the 2n velocity components (u̇, v̇ per part).

    A DOF has a ZVC where its velocity changes sign. It counts only if the DOF moves >= ``min_amplitude_px``
    (∫|v| dt) between it and the previous or the next ZVC: Fod's threshold m that discards minor movements and
    the crossings of tracker noise. A segment boundary is placed where >= ``n_dofs`` DOFs have a counted ZVC
    within ``window_s`` (Fod et al.: 2 joints, 300 ms), at the median frame of those crossings.
    """
    v = x.velocity.reshape(len(x.velocity), -1)  # (T, 2n)
    events: list[tuple[int, int]] = []
    for d in range(v.shape[1]):
        sgn = np.sign(v[:, d])
        z = np.flatnonzero((sgn[1:] * sgn[:-1]) < 0) + 1
        if len(z) == 0:
            continue
        amp = np.add.reduceat(np.abs(v[:, d]), np.r_[0, z])[: len(z) + 1] / x.fps  # movement between crossings
        big = amp >= min_amplitude_px
        events += [(int(t), d) for i, t in enumerate(z) if big[i] or big[i + 1]]
    events.sort()
    w, cuts, i = int(round(window_s * x.fps)), [], 0
    while i < len(events):
        group = [e for e in events[i:] if e[0] < events[i][0] + w]
        if len({d for _, d in group}) >= n_dofs:
            cuts.append(int(np.median([t for t, _ in group])))
            i += len(group)
        else:
            i += 1
    return intervals_from_changepoints(cuts, x)


def pca(
    x: BaselineInput, k_sigma: float = 3.0, k_s: float = 1.0, l_s: float = 0.25, tau: float = 0.9
) -> list[Interval]:
    """PCA reconstruction-error segmentation (Barbič et al. 2004) on the 2n pixel coordinates.

    From a segment start s: r = fewest principal components of the first k frames that explain ``tau`` of their
    variance; for each later frame i, e_i = error of the best r-dim hyperplane through frames [s, i);
    d_i = e_i − e_{i−l}; cut at i when d_i > mean + k_sigma · std of the earlier d, and restart at i.
    k = 1 s and l = 0.25 s here (Barbič used 2 s of 120 Hz mocap; our motions last 1–2 s).
    """
    X = x.position.reshape(len(x.position), -1)
    T, k, lag = len(X), int(round(k_s * x.fps)), max(1, int(round(l_s * x.fps)))
    cuts, s = [], 0
    while s + k + 2 * lag < T:
        Xs = X[s:] - X[s]  # shift for numerical conditioning; PCA is translation-invariant
        ev = np.linalg.eigvalsh(np.cov(Xs[:k].T))[::-1]
        frac = np.cumsum(ev) / ev.sum() if ev.sum() > 0 else np.ones_like(ev)
        r = int(np.searchsorted(frac, tau) + 1)
        c1, c2 = np.cumsum(Xs, axis=0), np.cumsum(Xs[:, :, None] * Xs[:, None, :], axis=0)
        e = np.empty(len(Xs))
        cut = None
        for m in range(k, len(Xs) + 1):  # frames [s, s + m)
            mu = c1[m - 1] / m
            e[m - 1] = np.linalg.eigvalsh(c2[m - 1] - m * np.outer(mu, mu))[: X.shape[1] - r].sum()
            d = e[k + lag - 1 : m] - e[k - 1 : m - lag]  # all d_i so far
            if len(d) > lag and d[-1] > d[:-1].mean() + k_sigma * d[:-1].std():
                cut = s + m
                break
        if cut is None:
            break
        cuts.append(cut)
        s = cut
    return intervals_from_changepoints(cuts, x)


class Method(NamedTuple):
    """A peer method and its one main parameter; the default is the middle of the grid (the bench tunes)."""

    run: Callable[[BaselineInput, float], list[Interval]]
    param: str
    default: float
    grid: tuple[float, ...]


METHODS: dict[str, Method] = {
    "ruptures_pelt": Method(ruptures_pelt, "penalty", 30.0, (3.0, 10.0, 30.0, 100.0, 300.0)),
    "ruptures_kernel_rbf": Method(ruptures_kernel_rbf, "penalty", 1.0, (0.1, 0.3, 1.0, 3.0, 10.0)),
    "rbeast": Method(rbeast, "min_probability", 0.5, (0.1, 0.3, 0.5, 0.7, 0.9)),
    "bocd": Method(bocd, "hazard_frames", 100.0, (10.0, 30.0, 100.0, 300.0, 1000.0)),
    "fastsst": Method(fastsst, "k_sigma", 0.5, (-0.5, 0.0, 0.5, 1.0, 2.0)),
    "zvc": Method(zvc, "min_amplitude_px", 5.0, (1.0, 2.0, 5.0, 10.0, 20.0)),
    "pca": Method(pca, "k_sigma", 3.0, (1.5, 2.0, 3.0, 4.0, 6.0)),
}


def segment(method: str, x: BaselineInput, param: float | None = None) -> list[Interval]:
    """Active intervals [(i_start, i_end), ...] of one peer method, with its main parameter (default if None)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; valid: {', '.join(METHODS)}")
    m = METHODS[method]
    return m.run(x, m.default if param is None else float(param))


class DevDemo(NamedTuple):
    """A development demo: features and its ground-truth intervals (from the bench, never from imitation/)."""

    x: BaselineInput
    gt: Sequence[Interval]


@dataclass(frozen=True)
class TuneResult:
    method: str
    param: float  # best value of the method's main parameter
    score: float  # its mean metric over the development demos
    scores: dict[float, float]  # every grid value → mean metric


def tune(
    method: str,
    param_grid: Sequence[float] | None,
    dev_data: Sequence[DevDemo],
    metric: Callable[[Sequence[Interval], Sequence[Interval]], float],
) -> TuneResult:
    """Pick the grid value with the best mean ``metric(gt, predicted)`` over development demos only (the bench
    passes :func:`pipeline.scoring_segmentation.miou`); ties go to the earlier grid value."""
    if not dev_data:
        raise ValueError("tune needs at least one development demo")
    grid = tuple(METHODS[method].grid if param_grid is None else param_grid) if method in METHODS else ()
    if not grid:
        raise ValueError(f"unknown method {method!r} or empty grid; valid methods: {', '.join(METHODS)}")
    scores = {float(p): float(np.mean([metric(d.gt, segment(method, d.x, p)) for d in dev_data])) for p in grid}
    best = max(scores, key=lambda p: (scores[p], -grid.index(p)))
    return TuneResult(method=method, param=best, score=scores[best], scores=scores)
