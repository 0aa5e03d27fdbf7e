"""Plots of a learned skill: the kinetic energy with the procedures found in it (the reference paper's Fig. 3), and
per procedure, the demo trajectory of O+ in O⊥'s frame vs the DMP reproduction."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.io.atomic import atomic_write_bytes

if TYPE_CHECKING:  # the segmentation package re-exports plot_energy: no import of it at run time
    from pipeline.imitation.segmentation import Segmentation


def plot_procedures(skill, path: Path) -> None:
    """A PNG with one column per procedure: x/y/z (mm) over time, demo (solid) and plain DMP (dashed),
    and the path seen from above (x–y) and from the side (x–z)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = len(skill.procedures)
    fig = Figure(figsize=(3.2 * n, 7.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, n, squeeze=False)
    for k, p in enumerate(skill.procedures):
        dmp = p.plain_dmp()
        T, Y = dmp.open_loop(p.demo_T)
        ax = axes[0, k]
        for c, name in enumerate("xyz"):
            line, = ax.plot(p.demo_T, 1000 * p.demo_Y[:, c], lw=1.2, label=f"{name} demo")
            ax.plot(T, 1000 * Y[:, c], ls="--", lw=1.0, color=line.get_color(), label=f"{name} DMP")
        ax.set(title=f"{k + 1}: {p.target} → {p.reference}", xlabel="t (s)", ylabel="position in O⊥ (mm)")
        if k == 0:
            ax.legend(fontsize=6, ncol=2)
        for row, (i, j, lab) in enumerate(((0, 1, "y"), (0, 2, "z")), start=1):
            ax = axes[row, k]
            ax.plot(1000 * p.demo_Y[:, i], 1000 * p.demo_Y[:, j], lw=1.2, label="demo")
            ax.plot(1000 * Y[:, i], 1000 * Y[:, j], ls="--", lw=1.0, label="DMP")
            g = 1000 * p.goal_pose[:3, 3]
            ax.plot(g[i], g[j], "k*", ms=8, label="goal")
            ax.set(xlabel="x (mm)", ylabel=f"{lab} (mm)", aspect="equal" if row == 1 else "auto")
            if k == 0:
                ax.legend(fontsize=6)
    fig.suptitle("Object-centric trajectories of O+ in O⊥'s frame: demonstration vs learned DMP")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    atomic_write_bytes(Path(path), buf.getvalue())


def procedure_label(p) -> str:
    """"O+ → O⊥" of a procedure (anything with ``target`` and ``reference``)."""
    return f"{p.target} → {p.reference}"


def energy_figure(seg: Segmentation, procedures: Sequence | None = None):
    """The Fig. 3-style figure: per-part moving energy stacked, raw total, threshold, and one span and label per
    procedure. ``procedures``: what to label (anything with ``target``, ``reference``, ``t_start``, ``t_end``; e.g.
    the learned chain, whose O⊥ may differ from Algorithm 1's pixel guess); None: ``seg.procedures``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    procedures = seg.procedures if procedures is None else procedures
    t = seg.t
    fig = Figure(figsize=(11, 4), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.stackplot(t, (seg.energy_per_part * seg.moving).T, labels=seg.labels, alpha=0.85)
    ax.plot(t, seg.energy_raw_per_part.sum(axis=1), color="0.4", lw=0.6, label="raw total (Eq. 16)")
    ax.axhline(seg.threshold, color="k", ls="-", lw=0.8, label=f"threshold Ŵ = {seg.threshold:.3g}")
    ax.axhline(seg.noise_floor.sum(), color="k", ls=":", lw=0.8, label="noise floor Σ")
    top = max(float(seg.energy_total.max(initial=0.0)), 1e-12)
    for p in procedures:
        ax.axvspan(p.t_start, p.t_end, color="tab:green", alpha=0.12)
        ax.text(
            0.5 * (p.t_start + p.t_end),
            1.0,
            procedure_label(p),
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
    return fig


def plot_energy(seg: Segmentation, path: Path, procedures: Sequence | None = None) -> list[str]:
    """Write :func:`energy_figure` as a PNG; returns the procedure labels written ("O+ → O⊥", in order)."""
    procedures = seg.procedures if procedures is None else procedures
    fig = energy_figure(seg, procedures)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    atomic_write_bytes(Path(path), buf.getvalue())
    return [procedure_label(p) for p in procedures]
