"""``learn``: one demonstration → the skill (procedure chain, goals, grasps, DMPs) in ``skill.json``.

    python cli.py learn runs/d0/demo --out runs/d0/skill

Data flow::

    demo/ (RGB-D)  ──replay if absent──►  repr/representation.npz  (pixels, poses, valid per part)
        │                                      │ Algorithm 1 (segmentation/)
        │                                      ▼
        │                               procedures: O+, O⊥, [i_start, i_end)
        │ colour + depth at t_start            │ chain.py: goal T_ref_target, demo trajectory in O⊥
        └──────────► grasp.py: fingertips ─────┤
                                               ▼ dmp.py: Cartesian DMP per procedure
                                          skill/skill.json + learn_config.json + plots/

Only camera data (through the representation) is used; the recording's ground-truth folder is never read here.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np

from pipeline import geometry as G
from pipeline.errors import UserError
from pipeline.imitation.chain import ChainError, UnseenMotion, chain_entry, procedure_chain
from pipeline.imitation.dmp import CartesianDMP
from pipeline.imitation.grasp import grasp_from_demo
from pipeline.imitation.segmentation import KineticEnergyConfig, SegmentationError, plot_energy
from pipeline.imitation.skill import Skill, SkillProcedure
from pipeline.io.atomic import atomic_dir, atomic_write_json, check_output_dir
from pipeline.io.recording import Recording
from pipeline.io.representation import Representation
from pipeline.product import PART_NAMES, load_assembly
from pipeline.report import table

log = logging.getLogger(__name__)

LEARN_CONFIG_FILE = "learn_config.json"  # beside skill.json: the settings the skill was learned with


@dataclass(frozen=True)
class LearnConfig:
    """Settings of ``learn``; every default lives here."""

    segmentation: KineticEnergyConfig = field(default_factory=KineticEnergyConfig)
    # N_bf: the paper's 25 smooths a human demo's quick phases (lift, align) by up to 3.5 mm mid-path; 50 halves it
    # (noise-free demo of seed 0: max 1.6 mm, ≤ 0.1 mm over the last half second). The DMP class default stays 25.
    n_weights: int = 50
    # Least squares on the paper's basis instead of Eq. (9)'s per-basis LWR: ~50x smaller reproduction error
    # (bench dmp), and execution inserts with tenths-of-a-millimetre clearances. "lwr" gives the paper's.
    regression: str = "lstsq"
    # Eq. (7) scales an axis' forcing by (g − y0): a demo that starts on the table and ends on the plate has
    # |Δz| of a few mm, so a robot starting 10 cm up (after its lift) got the demo's 10 cm arc scaled by −33
    # (an arc 3 m down: IK failed in transport). Axes whose demo |g − y0| is below 2 cm (2 cm → 0.02 rad ≈ 1.1°
    # for the rotation axes) keep the unscaled forcing (Ude's D_o = I case, dmp.py), as the DMP class already
    # does below 1 mm.
    scale_eps: float = 0.02
    grasp_window_s: float = 0.4  # frames within this of t_start are searched for the closed fingertips
    grasp_stride: int = 2

    def to_json(self) -> dict:
        """JSON-ready: every field, the segmentation's as a nested object (what ``learn_config.json`` holds)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict, where: str = LEARN_CONFIG_FILE) -> LearnConfig:
        """The config :meth:`to_json` wrote; UserError naming the valid fields for an unknown one."""
        d = dict(d)
        seg = dict(d.pop("segmentation", {}))
        for given, klass in ((d, cls), (seg, KineticEnergyConfig)):
            names = {f.name for f in dataclasses.fields(klass)}
            unknown = sorted(set(given) - names)
            if unknown:
                raise UserError(f"{where}: unknown {klass.__name__} fields {', '.join(unknown)}; valid: "
                                f"{', '.join(sorted(names))}")
        try:
            return cls(segmentation=KineticEnergyConfig(**seg), **d)
        except (TypeError, ValueError) as e:
            raise UserError(f"{where}: {e}") from None


def load_learn_config(skill_dir: Path) -> LearnConfig:
    """The LearnConfig a skill was learned with (``<skill_dir>/learn_config.json``, written by :func:`learn`)."""
    path = Path(skill_dir) / LEARN_CONFIG_FILE
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{path} not found (a skill learned before learn_config.json was written?)") from None
    except json.JSONDecodeError as e:
        raise UserError(f"{path}: not JSON ({e})") from None
    return LearnConfig.from_json(d, str(path))


def load_representation(path: Path) -> Representation:
    """representation.npz (DESIGN.md) with the checks ``learn`` needs on top of the reader's; UserError otherwise."""
    try:
        r = Representation.load(path)
    except ValueError as e:  # inconsistent shapes
        raise UserError(f"{path}: {e}") from None
    unknown = sorted(set(r.labels) - set(PART_NAMES))
    if unknown:
        raise UserError(f"{path}: unknown parts {', '.join(unknown)}")
    bad = r.valid & ~(np.isfinite(r.poses).all(axis=(2, 3)) & np.isfinite(r.pixels).all(axis=2))
    if bad.any():
        log.warning("%d valid entries with NaN poses or pixels are treated as lost", int(bad.sum()))
        r.valid &= ~bad
    if not r.valid.any():
        raise UserError(f"{path}: no part was tracked in any frame")
    return r


@cache
def cad_height_m(name: str) -> float:
    import trimesh

    return float(trimesh.load(load_assembly().parts[name].mesh, force="mesh").bounds[1, 2])


def check_chain(procs) -> None:
    """A chain that can be an assembly of these parts: each part moved once, onto a part that is already in place
    (one never moved in the demo, or one moved earlier)."""
    n_max = len(PART_NAMES) - 1
    found = "; ".join(f"{p.target}→{p.reference} {p.t_start:.1f}–{p.t_end:.1f} s" for p in procs)
    if not 1 <= len(procs) <= n_max:
        raise UserError(f"found {len(procs)} procedures, expected 1 to {n_max}: {found}")
    moved = [p.target for p in procs]
    dup = sorted({m for m in moved if moved.count(m) > 1})
    if dup:
        raise UserError(f"found {len(procs)} procedures, but {', '.join(dup)} is moved more than once: {found}")
    for k, p in enumerate(procs):
        if p.reference in moved[k + 1 :]:
            raise UserError(f"procedure {k + 1} puts {p.target} onto {p.reference}, which is only placed later: "
                            f"{found}")


# A part that ends this far from where it started was moved: farther than a tracker re-lock (~1 cm) or a hand bump
# (~6 mm) shifts a resting part, closer than any seat is to a part's place on the table (≥ 5 cm)
UNSEEN_MOVE_M = 0.03


def check_unmoved(procs, poses: np.ndarray, valid: np.ndarray, labels: list[str], fps: float) -> None:
    """UserError when a part that no procedure moves rests at the end of the demo UNSEEN_MOVE_M or more from where
    it rested at its start: it was moved, but not in a procedure of its own (hidden in the hand, lost by the tracker,
    or carried while another part moved), and a skill without it would leave it out of the assembly. Start and end:
    the median position (camera frame) of its first and last second of tracked frames (tests/imitation/test_learn.py::
    test_a_part_moved_without_a_procedure_is_named_with_its_times)."""
    moved = {p.target for p in procs}
    s = max(1, int(round(fps)))
    valid, positions = np.asarray(valid, bool), np.asarray(poses)[..., :3, 3]
    for j, name in enumerate(labels):
        ok = np.flatnonzero(valid[:, j])
        if name in moved or len(ok) < 2 * s:
            continue
        pos = positions[:, j]
        p0, p1 = np.median(pos[ok[:s]], axis=0), np.median(pos[ok[-s:]], axis=0)
        if np.linalg.norm(p1 - p0) < UNSEEN_MOVE_M:
            continue
        near0 = ok[np.linalg.norm(pos[ok] - p0, axis=1) < 0.01]
        near1 = ok[np.linalg.norm(pos[ok] - p1, axis=1) < 0.01]
        last0 = int(near0[-1]) if len(near0) else int(ok[0])
        first1 = int(near1[near1 > last0][0]) if (near1 > last0).any() else int(ok[-1])
        seen_between = int(((ok > last0) & (ok < first1)).sum())
        how = (f"it was tracked in {seen_between} frames on the way, while another part moved: one part at a time, "
               "please" if seen_between >= s else "it was moved out of the camera's sight")
        raise UserError(f"{name} ends {np.linalg.norm(p1 - p0):.2f} m from where it started (seen there until "
                        f"{last0 / fps:.1f} s, at its new place from {first1 / fps:.1f} s) but no procedure of its "
                        f"own was found: {how}; record the demo again")


def shape_donor(proc, seen: list):
    """The seen procedure whose path lends its shape to ``proc`` (unseen in its own motion): one of the same kind of
    part onto the same kind of support (a gear onto a shaft), else the same kind of part, else any; the longest of
    those, the one seen best. None when nothing was seen."""
    kind = lambda name: name.rstrip("0123456789")  # noqa: E731
    for same in (lambda e: kind(e.target) == kind(proc.target) and kind(e.reference) == kind(proc.reference),
                 lambda e: kind(e.target) == kind(proc.target), lambda e: True):
        pool = [e for e in seen if same(e)]
        if pool:
            return max(pool, key=lambda e: len(e.demo_Y) - e.filled_frames)
    return None


def representation_path(demo_dir: Path) -> Path:
    return Path(demo_dir).parent / "repr" / "representation.npz"


def ensure_representation(demo_dir: Path, progress: bool = True) -> Path:
    """The demo's representation; runs ``replay`` (detector + tracker) into ``<demo>/../repr`` when absent."""
    path = representation_path(demo_dir)
    if path.is_file():
        return path
    from pipeline.representation.replay import replay  # heavy: only when needed

    print(f"no representation at {path}: running replay first")
    replay(Path(demo_dir), path.parent, force=False, progress=progress)
    return path


def learn(demo_dir: Path, out: Path, cfg: LearnConfig | None = None, force: bool = False,
          repr_path: Path | None = None, progress: bool = True) -> Skill:
    """Learn the skill from a recording and write ``out/skill.json``, ``out/learn_config.json`` (``cfg``) and
    ``out/plots/`` atomically."""
    cfg = cfg or LearnConfig()
    log.info("learn with %s", cfg)
    t0 = time.perf_counter()
    check_output_dir(out, force)
    rec = Recording(demo_dir)
    rec.check()
    repr_path = Path(repr_path) if repr_path else ensure_representation(demo_dir, progress)
    rep = load_representation(repr_path)
    if len(rep.t) != len(rec):
        raise UserError(f"{repr_path} has {len(rep.t)} frames but the recording has {len(rec)}")
    fps = float(rec.camera.fps)
    labels = [str(x) for x in rep.labels]
    try:
        seg, procs = procedure_chain(rep, fps, cfg.segmentation, K=rec.camera.K)
    except SegmentationError as e:
        raise UserError(str(e)) from None
    _, motion_poses, known = rep.motion()  # a part hidden in the hand: its fingertip prediction
    by_pixels = {p.target: p.reference for p in seg.procedures}
    for q in procs:
        if by_pixels.get(q.target) != q.reference:
            log.info("O⊥ of %s: %s by pixel energy+proximity, %s in 3-D", q.target, by_pixels.get(q.target),
                     q.reference)
    check_chain(procs)
    check_unmoved(procs, rep.poses, rep.valid, labels, fps)
    K = rec.camera.K
    procedures: list[SkillProcedure] = []
    rows = []
    placed: dict[str, int] = {}  # part → frame its procedure ended
    entries: list = []
    for k, proc in enumerate(procs):
        kw = dict(motion=(motion_poses, known), ref_placed_at=placed.get(proc.reference))
        try:
            entries.append(chain_entry(rep.poses, rep.valid, labels, proc, fps, **kw))
        except UnseenMotion:
            entries.append(kw)  # seen at rest before and after only: its path's shape is borrowed below
        except ChainError as err:
            raise UserError(f"procedure {k + 1} ({proc.target}→{proc.reference}): {err}") from None
        placed[proc.target] = int(proc.i_end)
    seen = [e for e in entries if not isinstance(e, dict)]
    for k, proc in enumerate(procs):
        if isinstance(entries[k], dict):
            shape = shape_donor(proc, seen)
            try:
                entries[k] = chain_entry(rep.poses, rep.valid, labels, proc, fps, shape=shape, **entries[k])
            except ChainError as err:
                raise UserError(f"procedure {k + 1} ({proc.target}→{proc.reference}): {err}") from None
            log.warning("procedure %d (%s→%s): %s never seen moving; its path has the shape of %s's", k + 1,
                        proc.target, proc.reference, proc.target, entries[k].shape_from)
    for k, (proc, e) in enumerate(zip(procs, entries)):
        jt = labels.index(proc.target)
        w = int(round(cfg.grasp_window_s * fps))
        idx = [i for i in range(max(0, e.i_start - w), min(len(rec), e.i_start + w + 1), cfg.grasp_stride)
               if rep.valid[i, jt]]
        frames = [(*f, rep.poses[i, jt], rep.pixels[i, jt]) for i, f in ((i, rec.frame(i)) for i in idx)
                  if f[0] is not None]
        grasp = grasp_from_demo(frames, K, cad_height_m(proc.target))
        dmp = CartesianDMP(n_weights=cfg.n_weights, regression=cfg.regression,
                           scale_eps=cfg.scale_eps).imitate(e.demo_T, e.demo_Y)
        _, Y_rep = dmp.configure().open_loop(e.demo_T)
        err_mm = 1000 * float(np.linalg.norm(Y_rep[:, :3] - e.demo_Y[:, :3], axis=1).max())
        err_deg = float(np.degrees(np.max([np.linalg.norm(G.quat_error(a, b))
                                           for a, b in zip(Y_rep[:, 3:], e.demo_Y[:, 3:])])))
        procedures.append(SkillProcedure(
            target=proc.target, reference=proc.reference, t_start=proc.t_start, t_end=proc.t_end,
            goal_pose=e.T_ref_target_goal, grasp_pose=grasp.T_target_tcp, grasp_source=grasp.source,
            demo_T=e.demo_T, demo_Y=e.demo_Y, dmp_params=dmp.to_params(),
            grasp_detail={**grasp.detail, "goal_tilt_deg_observed": e.goal_tilt_deg,
                          "filled_frames": e.filled_frames, "orientation_steadied": e.orientation_steadied,
                          "path_shape_from": e.shape_from,
                          "dmp_reproduction_mm": err_mm, "dmp_reproduction_deg": err_deg}))
        g = e.T_ref_target_goal[:3, 3] * 1000
        rows.append([k + 1, proc.target, proc.reference, f"{proc.t_start:.2f}", f"{proc.t_end:.2f}",
                     f"{g[0]:+.1f} {g[1]:+.1f} {g[2]:+.1f}", grasp.source, f"{err_mm:.2f}"])
    skill = Skill(procedures=procedures, fps=fps, source=str(demo_dir),
                  segmentation={"threshold": seg.threshold, "intervals": seg.intervals,
                                "procedures": [p.to_dict() for p in procs],
                                "pixel_references": [p.reference for p in seg.procedures]})
    with atomic_dir(out, force=force) as tmp:
        skill.save(tmp / "skill.json")
        atomic_write_json(tmp / LEARN_CONFIG_FILE, cfg.to_json())
        (tmp / "plots").mkdir()
        # labelled with the chain skill.json holds: its O⊥ is checked in 3-D and may differ from Algorithm 1's
        # pixel guess in seg.procedures (a gear on a hidden shaft reads as on the baseplate by pixels)
        plot_energy(seg, tmp / "plots" / "kinetic_energy.png", procedures=skill.procedures)
        from pipeline.imitation.plots import plot_procedures

        plot_procedures(skill, tmp / "plots" / "procedures.png")
    print(table(["#", "O+", "O⊥", "t_start s", "t_end s", "goal in O⊥ (mm)", "grasp", "DMP err mm"], rows))
    print(f"learned {len(procedures)} procedures from {len(rec)} frames ({len(rec) / fps:.1f} s) in "
          f"{time.perf_counter() - t0:.1f} s → {out}")
    return skill
