"""Plots of a learned skill: per procedure, the demo trajectory of O+ in O⊥'s frame vs the DMP reproduction."""

from __future__ import annotations

import io
from pathlib import Path

from pipeline.io.atomic import atomic_write_bytes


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
