"""Rerun recordings (``.rrd``) of a replayed demonstration and of an execution, made from the files the stages wrote.

    >>> log_replay("runs/d0/demo", "runs/d0/repr/representation.npz", "runs/d0/replay.rrd")
    >>> log_execution("runs/d0/exec", "runs/d0/exec.rrd")
    $ rerun runs/d0/replay.rrd

Nothing here runs inside a stage: each function reads a finished stage's output folder, so a recording shows exactly
what the stage wrote. The file appears complete or not at all (temp file beside it, renamed at the end).

Replay (timeline ``time``: frame index / fps, seconds)::

    world                          the robot base frame, Z up
    world/camera                   T_base_cam of camera.json
    world/camera/image             pinhole: intrinsics of camera.json, OpenCV axes (x right, y down, z forward)
    world/camera/image/rgb|depth   the recorded colour and 16-bit depth images as stored (meter = 1 / depth_scale)
    world/camera/image/parts       pixel (u, v) of each part tracked in the frame
    world/camera/parts/<part>      T_cam_part where tracked, with the CAD mesh (assets/cad/<part>.obj) as child
    world/camera/carried/<part>    the in-hand prediction of a part hidden in the demonstrator's hand
    world/camera/hand/fingertips   thumb and index tips, camera frame
    kinetic_energy/<part>          Eq. (16) energy per part (the segmentation's input, mass × px²/s²)
    procedures, procedures/active  skill.json's chain: events at each start and end, the number in progress

Execution (timelines ``time``: simulated seconds of each case, and ``procedure``: its number from 1)::

    world/seed_<S>/tcp, tcp_path/<k>_<part>, plan/<k>_<part>   TCP now, its path, the planned DA-DMP path (base frame)
    cases/seed_<S>/force/delta_f, force/threshold               |Δf| of the wrist F/T and the force watch's threshold
    cases/seed_<S>/phase, stops, outcome                        text events: phase changes, stops, each result
    cases/seed_<S>/peak_force/delta_f, peak_force/threshold     per procedure (``procedure`` timeline)
    cases/seed_<S>/force_plots/<k>_<part>                       the force plots execute drew

The TCP and F/T curves come from ``traces/`` (pipeline/io/execution_trace.py) where the execution folder has them;
without them the recording holds what execute.json and the force plots hold, and says so.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import rerun as rr

from pipeline.errors import UserError
from pipeline.imitation.segmentation import KineticEnergyConfig, energy_features
from pipeline.imitation.skill import Skill, load_skill
from pipeline.io.execution_trace import TRACES_DIR, ProcedureTrace, trace_name
from pipeline.io.jsonfile import read_json
from pipeline.io.recording import Recording
from pipeline.io.representation import Representation
from pipeline.product import load_assembly

APP_ID = "oneshot-assembly"
TIMELINE = "time"
DEFAULT_THRESHOLD_N = 10.0  # the force watch's default (pipeline/reproduction/safety.py), when execute.json omits it
UNKNOWN_PART_COLOUR = (200, 200, 200)  # a label the product does not list (no mesh either)
TIP_NAMES = ("thumb", "index")
TIP_COLOURS = ((255, 0, 255), (0, 255, 255))  # the marks the simulated hand wears (pipeline/sim/hand.py)


def check_rrd_path(out_rrd: Path, force: bool = False) -> Path:
    """The output file is a ``.rrd`` that does not exist yet (or ``force``); checked before a stage runs."""
    out = Path(out_rrd)
    if out.suffix != ".rrd":
        raise UserError(f"--rerun {out}: the file name must end in .rrd")
    if out.is_dir():
        raise UserError(f"--rerun {out} is a folder; give a file name ending in .rrd")
    if out.exists() and not force:
        raise UserError(f"--rerun {out} exists (use --force to replace it)")
    return out


@contextlib.contextmanager
def _rrd_writer(out_rrd: Path, name: str) -> Iterator[rr.RecordingStream]:
    """A recording stream that writes to a temp file beside ``out_rrd``; renamed to it when the block ends well."""
    out = Path(out_rrd)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    except OSError as e:
        raise UserError(f"cannot write {out}: {e.strerror or e}") from e
    os.close(fd)
    rec = rr.RecordingStream(APP_ID)
    rec.set_log_time_enabled(False)  # the recording's time is the demonstration's or the simulation's, not the wall's
    try:
        rec.save(tmp)
        rec.send_recording_name(name)
        yield rec
        rec.flush()
        rec.disconnect()
        os.replace(tmp, out)
    except BaseException:
        rec.disconnect()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _rgb(rgba) -> tuple[int, int, int]:
    return tuple(int(round(255 * c)) for c in rgba[:3])


def _summary(rec: rr.RecordingStream, path: Path) -> None:
    if path.is_file():
        rec.log("summary", rr.TextDocument(path.read_text(), media_type=rr.MediaType.MARKDOWN), static=True)


# ---------------------------------------------------------------------------- replay
def find_skill(demo_dir: Path, representation_npz: Path) -> Path | None:
    """skill.json beside the representation or in the run's skill/ folder (runs/<name>/{demo,repr,skill})."""
    rep = Path(representation_npz)
    for p in (rep.parent / "skill.json", rep.parent.parent / "skill" / "skill.json",
              Path(demo_dir).parent / "skill" / "skill.json"):
        if p.is_file():
            return p
    return None


def _fingertips(representation_npz: Path, recording: Recording) -> tuple[np.ndarray | None, str]:
    """(T, 2, 3) thumb and index tips in the camera frame (NaN where unseen) and where they come from: the
    representation's ``fingertips`` field if it holds one, else the fingertip marks found in each colour frame by
    the representation stage's own localiser (pipeline/representation/hand.py, camera data only)."""
    with np.load(representation_npz, allow_pickle=False) as z:
        if "fingertips" in z:
            tips = np.asarray(z["fingertips"], float)
            if tips.shape != (len(recording), 2, 3):
                raise UserError(f"{representation_npz}: fingertips has shape {tips.shape}, want "
                                f"({len(recording)}, 2, 3)")
            return tips, "the representation"
    from pipeline.representation.hand import fingertips_in_frame

    cam = recording.camera
    centre, anywhere = np.array([cam.width / 2, cam.height / 2]), float(np.hypot(cam.width, cam.height))
    tips = np.full((len(recording), 2, 3), np.nan)
    for i in range(len(recording)):
        rgb, depth = recording.frame(i)
        if rgb is None:
            continue
        for k, p in enumerate(fingertips_in_frame(rgb, depth, cam.K, centre, anywhere)):
            if p is not None:
                tips[i, k] = p
    return tips, "the fingertip marks in the colour frames"


def _kinetic_energy(rep: Representation, fps: float) -> np.ndarray:
    """(T, n) Eq. (16) energy per part on the pixel tracks with the in-hand predictions, as learn's segmentation
    computes it before gating (default config)."""
    pixels, _, known = rep.motion()
    cfg = KineticEnergyConfig()
    labels = [str(x) for x in rep.labels]
    return energy_features(pixels, known, fps, cfg, cfg.mass_vector(labels)).energy


def _log_procedures(rec: rr.RecordingStream, skill: Skill, T: int, fps: float) -> None:
    active = np.zeros(T)
    for k, p in enumerate(skill.procedures, 1):
        rec.set_time(TIMELINE, duration=float(p.t_start))
        rec.log("procedures", rr.TextLog(f"procedure {k} starts: {p.target} onto {p.reference}", level="INFO"))
        rec.set_time(TIMELINE, duration=float(p.t_end))
        rec.log("procedures", rr.TextLog(f"procedure {k} ends: {p.target} onto {p.reference}", level="INFO"))
        a, b = int(round(p.t_start * fps)), int(round(p.t_end * fps))
        active[max(0, a):min(T, b)] = k
    for i in range(T):
        rec.set_time(TIMELINE, duration=i / fps)
        rec.log("procedures/active", rr.Scalars(active[i]))


def _log_images(rec: rr.RecordingStream, recording: Recording, i: int) -> None:
    """Frame i's colour and depth images under the pinhole, passed on encoded as stored where the viewer reads the
    encoding (JPEG/PNG colour, 16-bit PNG depth), else decoded."""
    rgb_file, depth_file = recording.frame_files(i)
    rec.log("world/camera/image/rgb", rr.EncodedImage(path=rgb_file))
    if depth_file.suffix.lower() == ".png":
        meter = 1.0 / recording.camera.depth_scale  # PNG units per metre
        rec.log("world/camera/image/depth", rr.EncodedDepthImage(depth_file.read_bytes(), media_type="image/png",
                                                                meter=meter))
        return
    _, depth_m = recording.frame(i)
    if depth_m is not None:
        rec.log("world/camera/image/depth", rr.DepthImage(depth_m, meter=1.0))


def _log_parts(rec: rr.RecordingStream, rep: Representation, carried: np.ndarray, i: int,
               colours: dict[str, tuple[int, int, int]], meshes: dict[str, Path]) -> None:
    """Frame i's tracked parts: pixels on the image, T_cam_part with the CAD mesh where tracked (cleared where the
    track is lost, so a lost part is not drawn at its last pose), and the in-hand predictions."""
    labels = [str(x) for x in rep.labels]
    seen = np.flatnonzero(rep.valid[i])
    rec.log("world/camera/image/parts", rr.Points2D(rep.pixels[i, seen], labels=[labels[j] for j in seen],
                                                    colors=[colours[labels[j]] for j in seen]))
    for j, lab in enumerate(labels):
        path = f"world/camera/parts/{lab}"
        if rep.valid[i, j]:
            T_cam_part = rep.poses[i, j]
            rec.log(path, rr.Transform3D(translation=T_cam_part[:3, 3], mat3x3=T_cam_part[:3, :3]))
            if (i == 0 or not rep.valid[i - 1, j]) and lab in meshes:  # the part (re)appears: its mesh with it
                rec.log(f"{path}/mesh", rr.Asset3D(path=meshes[lab], albedo_factor=colours[lab]))
        elif i > 0 and rep.valid[i - 1, j]:
            rec.log(path, rr.Clear(recursive=True))  # the pose and the mesh under it
        if carried[i, j]:
            rec.log(f"world/camera/carried/{lab}", rr.Points3D(rep.carried_poses[i, j, :3, 3][None], radii=0.006,
                                                                 labels=[f"{lab} (in hand, predicted)"],
                                                                 colors=[colours[lab]]))
        elif i > 0 and carried[i - 1, j]:
            rec.log(f"world/camera/carried/{lab}", rr.Clear(recursive=False))


def log_replay(demo_dir: Path, representation_npz: Path, out_rrd: Path, skill: Path | None = None) -> Path:
    """Write ``out_rrd``: the demonstration's RGB-D frames with the camera, each part's tracked pose and CAD mesh,
    the fingertips, the kinetic energy per part and (with ``skill`` or a skill.json found by :func:`find_skill`)
    the procedures. Returns the path written."""
    demo_dir, representation_npz, out = Path(demo_dir), Path(representation_npz), Path(out_rrd)
    recording = Recording(demo_dir)
    rep = Representation.load(representation_npz)
    T, labels = len(recording), [str(x) for x in rep.labels]
    if len(rep.t) != T:
        raise UserError(f"{representation_npz} has {len(rep.t)} frames but the recording {demo_dir} has {T}")
    cam, fps = recording.camera, float(recording.camera.fps)
    skill_path = Path(skill) if skill is not None else find_skill(demo_dir, representation_npz)
    learned = load_skill(skill_path) if skill_path is not None else None
    tips, tips_from = _fingertips(representation_npz, recording)
    energy = _kinetic_energy(rep, fps)
    parts = load_assembly().parts
    colours = {lab: _rgb(parts[lab].rgba) if lab in parts else UNKNOWN_PART_COLOUR for lab in labels}
    meshes = {lab: parts[lab].mesh for lab in labels if lab in parts}
    carried = rep.carried
    with _rrd_writer(out, f"replay of {demo_dir}") as rec:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        T_base_cam = np.asarray(cam.T_base_cam, float)
        rec.log("world/camera", rr.Transform3D(translation=T_base_cam[:3, 3], mat3x3=T_base_cam[:3, :3]), static=True)
        rec.log("world/camera/image", rr.Pinhole(image_from_camera=cam.K, width=cam.width, height=cam.height,
                                                  camera_xyz=rr.ViewCoordinates.RDF), static=True)
        for lab in labels:
            rec.log(f"kinetic_energy/{lab}", rr.SeriesLines(names=lab, colors=[colours[lab]]), static=True)
        _summary(rec, representation_npz.parent / "summary.md")
        for i in range(T):
            rec.set_time(TIMELINE, duration=i / fps)
            _log_images(rec, recording, i)
            _log_parts(rec, rep, carried, i, colours, meshes)
            for j, lab in enumerate(labels):
                rec.log(f"kinetic_energy/{lab}", rr.Scalars(energy[i, j]))
            ok = np.isfinite(tips[i]).all(axis=1)
            rec.log("world/camera/hand/fingertips",
                    rr.Points3D(tips[i, ok], labels=[n for n, o in zip(TIP_NAMES, ok) if o],
                                colors=[c for c, o in zip(TIP_COLOURS, ok) if o], radii=0.008))
        if learned is not None:
            _log_procedures(rec, learned, T, fps)
    n_tips = int(np.isfinite(tips).all(axis=2).any(axis=1).sum())
    print(f"rerun: wrote {out} ({T} frames, {len(labels)} parts; fingertips in {n_tips} frames, from {tips_from}; "
          + (f"procedures of {skill_path}" if learned is not None else
             "no skill.json found beside the representation: procedures not logged") + f"). Open it: rerun {out}")
    return out


# ---------------------------------------------------------------------------- execution
def _load_execute_json(exec_dir: Path) -> dict:
    path = Path(exec_dir) / "execute.json"
    if not path.is_file():
        raise UserError(f"{exec_dir} has no execute.json (run `python cli.py execute SKILL_DIR --out DIR` first)")
    d = read_json(path)
    if not isinstance(d, dict) or not isinstance(d.get("cases"), list):
        raise UserError(f"{path} has no list of cases")
    return d


def _outcome_text(k: int, p: dict) -> str:
    head = f"procedure {k}: {p.get('target')} onto {p.get('reference')}: {'seated' if p.get('success') else 'FAILED'}"
    err = p.get("position_error_mm"), p.get("tilt_error_deg")
    if err[0] is not None:
        head += f" ({err[0]:.2f} mm, {err[1]:.2f}°)"
    return head + (f"; {p['reason']}" if p.get("reason") else "")


def _log_trace(rec: rr.RecordingStream, case: str, world: str, k: int, target: str, tr: ProcedureTrace) -> None:
    label = f"{k}_{target}"
    last = None
    for t, d, phase in zip(tr.t_s, tr.delta_n, tr.phase):
        rec.set_time(TIMELINE, duration=float(t))
        rec.log(f"{case}/force/delta_f", rr.Scalars(float(d)))
        rec.log(f"{case}/force/threshold", rr.Scalars(tr.threshold_n))
        if phase != last:
            rec.log(f"{case}/phase", rr.TextLog(f"{target}: {phase}", level="DEBUG"))
            last = phase
    if tr.tcp_m is not None and len(tr.tcp_m):
        rec.log(f"{world}/tcp_path/{label}", rr.LineStrips3D([tr.tcp_m], labels=[label]), static=True)
        for t, p in zip(tr.tcp_t_s, tr.tcp_m):
            rec.set_time(TIMELINE, duration=float(t))
            rec.log(f"{world}/tcp", rr.Points3D(p[None], radii=0.005, colors=[(255, 160, 0)]))
    if tr.plan_m is not None and len(tr.plan_m):
        rec.set_time(TIMELINE, duration=float(tr.plan_t_s[0]))
        rec.log(f"{world}/plan/{label}", rr.LineStrips3D([tr.plan_m], labels=[f"{label} planned"],
                                                          colors=[(80, 160, 255)]))


def log_execution(exec_dir: Path, out_rrd: Path) -> Path:
    """Write ``out_rrd`` from an execute output folder: per case the TCP path, the planned DA-DMP path and the F/T
    |Δf| against the threshold (from ``traces/`` where present), each phase, stop and outcome as text events, the
    peak |Δf| per procedure and the force plots. Returns the path written."""
    exec_dir, out = Path(exec_dir), Path(out_rrd)
    d = _load_execute_json(exec_dir)
    threshold = float((d.get("config") or {}).get("collision_threshold_n", DEFAULT_THRESHOLD_N))
    traced, untraced = 0, 0
    with _rrd_writer(out, f"execution in {exec_dir}") as rec:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        _summary(rec, exec_dir / "summary.md")
        for case in d["cases"]:
            seed = int(case.get("seed", 0))
            base, world = f"cases/seed_{seed}", f"world/seed_{seed}"
            for name, colour in (("delta_f", (0, 0, 0)), ("threshold", (220, 40, 40))):
                for group in ("force", "peak_force"):
                    rec.log(f"{base}/{group}/{name}", rr.SeriesLines(names=name, colors=[colour]), static=True)
            for k, p in enumerate(case.get("procedures", []), 1):
                target = str(p.get("target"))
                rec.reset_time()
                trace_file = exec_dir / TRACES_DIR / trace_name(seed, k, target)
                tr = ProcedureTrace.load(trace_file) if trace_file.is_file() else None
                if tr is not None:
                    _log_trace(rec, base, world, k, target, tr)
                    traced += 1
                else:
                    untraced += 1
                for st in p.get("stops", []):
                    rec.reset_time()
                    rec.set_time("procedure", sequence=k)
                    rec.set_time(TIMELINE, duration=float(st["t_s"]))
                    rec.log(f"{base}/stops", rr.TextLog(
                        f"{target}: stop in {st.get('phase')} at {st.get('trigger_n')} N (peak {st.get('peak_n')} N); "
                        f"reaction: {st.get('reaction') or '-'}", level="WARN"))
                rec.reset_time()
                rec.set_time("procedure", sequence=k)
                if tr is not None and len(tr.t_s):
                    rec.set_time(TIMELINE, duration=float(tr.t_s[-1]))
                level = "INFO" if p.get("success") else "ERROR"
                rec.log(f"{base}/outcome", rr.TextLog(_outcome_text(k, p), level=level))
                rec.log(f"{base}/peak_force/delta_f", rr.Scalars(float(p.get("peak_force_n") or 0.0)))
                rec.log(f"{base}/peak_force/threshold", rr.Scalars(threshold))
                if p.get("force_plot") and (exec_dir / p["force_plot"]).is_file():
                    rec.log(f"{base}/force_plots/{k}_{target}", rr.EncodedImage(path=exec_dir / p["force_plot"]),
                            static=True)
    note = "" if not untraced else (
        f"; {untraced} of {traced + untraced} procedures have no trace in {exec_dir / TRACES_DIR}: their TCP path, "
        f"planned path and |Δf| signal are not in the recording (outcomes, stops, peak |Δf| and force plots are)")
    print(f"rerun: wrote {out} ({len(d['cases'])} cases{note}). Open it: rerun {out}")
    return out
