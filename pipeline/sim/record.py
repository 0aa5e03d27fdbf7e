"""``python cli.py record``: simulate one human demonstration and record it at 30 Hz.

    python cli.py record --out runs/d0/demo --seed 0 --layout general

    physics 240 Hz ──► demonstrator (hand + carried part) ──► every 8th step: camera
                                                              ├─► rgb/ depth/ (thread pool)
                                                              └─► gt/ poses, boxes (scoring only)

Writes the recording format of DESIGN.md (see pipeline/io/recording.py) through a temp folder
and a rename: an interrupted or failed run leaves nothing behind.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
from scipy import ndimage
from tqdm import tqdm

from pipeline import geometry as G
from pipeline.errors import UserError
from pipeline.io.atomic import atomic_dir
from pipeline.io.recording import write_frame, write_index
from pipeline.product import PART_NAMES, UnknownPartError, load_assembly
from pipeline.report import table
from pipeline.sim.bullet import get_base_T, load_urdf_at
from pipeline.sim.camera import CAMERAS, CameraConfig, camera_preset, disconnect, render, setup_renderer
from pipeline.sim.demonstrator import Demonstrator, DemonstratorConfig
from pipeline.sim.people import PERSON_NAMES, person
from pipeline.sim.realism import CalibrationError, ImageModel, calibration_error_size
from pipeline.sim.scene import Layout, add_distractor, sample_layout

TABLE_RGBA = (0.78, 0.74, 0.68, 1.0)


@dataclass
class RecordConfig:
    seed: int = 0
    order: tuple[str, ...] | None = None  # None: the default order of assembly.json
    layout: str = "general"  # general | clutter
    person: str = "default"  # pipeline.sim.people: a named person, or "random" (drawn from the seed)
    camera: str = "default"  # pipeline.sim.camera.CAMERAS
    width: int | None = None  # None: the camera's own; another width scales its focal length with it
    height: int | None = None
    depth_noise: bool = True
    fps: float = 30.0
    physics_hz: float = 240.0
    solver_iterations: int = 20
    max_frames: int | None = None  # stop early (tests); None records the whole demonstration
    # camera.json's T_base_cam as a calibration found it (pipeline/sim/realism.py; drawn from the seed); None: the
    # true pose (record --ideal-cell). The camera renders from the true pose either way.
    calibration: CalibrationError | None = field(default_factory=CalibrationError)
    # the real camera's image imperfections (pipeline/sim/realism.py: dark-surface depth dropout, exposure drift,
    # colour noise); None: the rendered frame as it is (record --ideal-cell)
    image: ImageModel | None = field(default_factory=ImageModel)

    def __post_init__(self) -> None:
        if self.layout not in ("general", "clutter"):
            raise UserError(f"unknown layout {self.layout!r}; valid: general, clutter")
        if self.person not in PERSON_NAMES:
            raise UserError(f"unknown person {self.person!r}; valid: {', '.join(PERSON_NAMES)}")
        if self.camera not in CAMERAS:
            raise UserError(f"unknown camera {self.camera!r}; valid: {', '.join(CAMERAS)}")
        steps = self.physics_hz / self.fps
        if abs(steps - round(steps)) > 1e-9:
            raise UserError("physics_hz must be a whole multiple of fps")
        spec = load_assembly()
        if self.order is not None:
            try:
                spec.check_order(list(self.order))
            except (UnknownPartError, ValueError) as e:
                raise UserError(f"--order: {e}") from e


def record_camera(cfg: RecordConfig) -> CameraConfig:
    """The camera of a recording: the preset, at another resolution if asked (focal length and principal point
    scale with the width)."""
    cam = camera_preset(cfg.camera, depth_noise=cfg.depth_noise, fps=cfg.fps)
    if cfg.width is None and cfg.height is None:
        return cam
    w = cfg.width or round(cam.width * cfg.height / cam.height)
    h = cfg.height or round(cam.height * w / cam.width)
    s = w / cam.width
    return replace(cam, width=w, height=h, fx=cam.fx * s, fy=cam.fy * s, cx=(cam.cx + 0.5) * s - 0.5,
                   cy=(cam.cy + 0.5) * s - 0.5)


def parse_order(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    return tuple(s.strip() for s in text.split(",") if s.strip())


def build_world(client: int, layout: Layout, cam: CameraConfig) -> dict[str, int]:
    """Table (the plane z = 0), the parts of ``layout`` (baseplate clamped), distractors."""
    setup_renderer(client, cam)  # before any body: the EGL plugin only draws bodies made after it
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    plane = p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client),
                              p.createVisualShape(p.GEOM_BOX, halfExtents=[0.6, 0.6, 0.001], rgbaColor=TABLE_RGBA,
                                                  visualFramePosition=[0.5, 0, -0.001], physicsClientId=client),
                              physicsClientId=client)
    p.changeDynamics(plane, -1, lateralFriction=0.5, physicsClientId=client)
    spec = load_assembly()
    ids = {}
    for name in PART_NAMES:
        # 0.3 mm above the table so nothing starts in contact; the baseplate is clamped to the bench
        T = layout.T_world_part[name] @ G.make_T(np.eye(3), [0, 0, 0.0003])
        ids[name] = load_urdf_at(spec.parts[name].urdf, T, client, fixed=(name == "baseplate"))
    for d in layout.distractors:
        add_distractor(client, d)
    return ids


def group_box_from_seg(seg: np.ndarray, uids: list[int]) -> tuple[np.ndarray, int]:
    """The visible box (4,) x0, y0, x1, y1 (NaN if invisible) and pixel count of several bodies together (the
    hand: palm, fingers, fingertip marks; the forearm's sleeve is not the hand, as in synth)."""
    m = (seg >= 0) & np.isin(seg & ((1 << 24) - 1), uids)
    if not m.any():
        return np.full(4, np.nan), 0
    rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
    return np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], float), int(m.sum())


def boxes_from_seg(seg: np.ndarray, uids: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Visible-part boxes (n, 4) as x0, y0, x1, y1 (NaN if invisible) and visible pixel counts (n,)."""
    obj = seg & ((1 << 24) - 1)
    obj = np.where(seg < 0, 0, obj + 1)  # label = uid + 1, background 0
    slices = ndimage.find_objects(obj, max_label=max(uids) + 1)
    counts = np.bincount(obj.ravel(), minlength=max(uids) + 2)
    boxes = np.full((len(uids), 4), np.nan)
    px = np.zeros(len(uids), dtype=np.int32)
    for k, uid in enumerate(uids):
        sl = slices[uid]
        if sl is not None:
            boxes[k] = [sl[1].start, sl[0].start, sl[1].stop, sl[0].stop]
            px[k] = counts[uid + 1]
    return boxes, px


def contact_sheet(frames: list[np.ndarray], path: Path, cols: int = 4) -> None:
    h, w = frames[0].shape[:2]
    rows = -(-len(frames) // cols)
    sheet = np.full((rows * h, cols * w, 3), 255, np.uint8)
    for k, f in enumerate(frames):
        r, c = divmod(k, cols)
        sheet[r * h:(r + 1) * h, c * w:(c + 1) * w] = f
    scale = min(1.0, 1600 / sheet.shape[1])
    sheet = cv2.resize(sheet, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))


def record(out: Path, cfg: RecordConfig, force: bool = False, progress: bool = True,
           demo_config: DemonstratorConfig | None = None, stop_after_procedures: int | None = None) -> dict:
    """Simulate and record one demonstration into ``out``; returns the summary.

    ``demo_config`` replaces ``cfg.person`` (tests use a quicker one); ``stop_after_procedures`` records only
    the first procedures of the order (short test recordings)."""
    spec = load_assembly()
    order = list(cfg.order or spec.default_order)
    cam = record_camera(cfg)
    if demo_config is None:  # a random person is drawn from the seed, apart from layout and motion streams
        demo_config = person(cfg.person, np.random.default_rng([cfg.seed, 4]))
    layout = sample_layout(np.random.default_rng([cfg.seed, 1]), cfg.layout)
    depth_scale = cam.to_json_dict()["depth_scale"]
    t0 = time.perf_counter()
    with atomic_dir(out, force=force) as tmp:
        for sub in ("rgb", "depth", "gt"):
            (tmp / sub).mkdir()
        client = p.connect(p.DIRECT)
        try:
            dt = 1.0 / cfg.physics_hz
            p.setTimeStep(dt, physicsClientId=client)
            p.setPhysicsEngineParameter(numSolverIterations=cfg.solver_iterations, physicsClientId=client)
            ids = build_world(client, layout, cam)
            # Resting bodies may sleep (Bullet's deactivation): the mounted stacks' many box contacts were 40 %
            # of the recording time; the demonstrator wakes a part when it lets go of it, and contacts wake
            # the parts it lands on
            for body in ids.values():
                p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING, physicsClientId=client)
            for _ in range(int(0.3 * cfg.physics_hz)):  # let everything come to rest
                p.stepSimulation(physicsClientId=client)
            demo = Demonstrator(client, ids, order, np.random.default_rng([cfg.seed, 2]),
                                replace(demo_config, dt_s=dt), spec)
            every = int(round(cfg.physics_hz / cfg.fps))
            uids = [ids[n] for n in PART_NAMES]
            hand_uids = [b for b in demo.hand.bodies() if b != demo.hand.forearm]
            T_world_part, boxes, vis_px, sheet, frame_step, hand_box, hand_px = [], [], [], [], [], [], []
            noise_rng = np.random.default_rng([cfg.seed, 3])
            pool = ThreadPoolExecutor(max_workers=2)
            pending = []
            bar = tqdm(total=None, unit="frame", desc="record", disable=not progress)
            for step, _ in enumerate(demo.script(stop_after_procedures)):
                if step % every == 0:
                    i = len(T_world_part)
                    if cfg.max_frames is not None and i >= cfg.max_frames:
                        break
                    demo.hand.place()
                    frame = render(client, cam, noise_rng if cfg.depth_noise else None)
                    if cfg.image is not None:
                        rgb, depth = cfg.image.apply(frame.rgb, frame.depth_m, i / cfg.fps, cfg.seed, noise_rng)
                        frame = replace(frame, rgb=rgb, depth_m=depth)
                    pending.append(pool.submit(write_frame, tmp, i, frame.rgb, frame.depth_m, depth_scale))
                    T_world_part.append([get_base_T(ids[n], client) for n in PART_NAMES])
                    b, px = boxes_from_seg(frame.seg, uids)
                    boxes.append(b)
                    vis_px.append(px)
                    hb, hpx = group_box_from_seg(frame.seg, hand_uids)
                    hand_box.append(hb)
                    hand_px.append(hpx)
                    frame_step.append(step)
                    if i % 150 == 0:
                        sheet.append(frame.rgb)
                    bar.update(1)
                p.stepSimulation(physicsClientId=client)
            bar.close()
            for f in pending:
                f.result()
            pool.shutdown()
        finally:
            disconnect(client)
        n = len(T_world_part)
        T_world_part = np.asarray(T_world_part)
        T_cam_part = np.einsum("ij,tnjk->tnik", G.invert(cam.T_world_cam), T_world_part)
        frame_step = np.asarray(frame_step)
        cam_json = cam.to_json_dict()
        cam_json.update(frames=n, depth_unit="metres per unit", camera_frame="OpenCV: x right, y down, z forward")
        T_true = np.asarray(cam_json["T_base_cam"], float)
        if cfg.calibration is not None:  # what the cell's calibration says; the truth goes to gt/ (scoring only)
            cam_json["T_base_cam"] = (cfg.calibration.draw(cfg.seed, T_true) @ T_true).tolist()
        (tmp / "camera.json").write_text(json.dumps(cam_json, indent=2) + "\n")
        (tmp / "gt" / "camera_true.json").write_text(json.dumps(
            {"T_base_cam": T_true.tolist(), **calibration_error_size(cam_json["T_base_cam"], T_true)}, indent=2) + "\n")
        write_index(tmp, n, cfg.fps)
        t = np.arange(n) / cfg.fps
        np.savez_compressed(tmp / "gt" / "poses.npz", labels=np.array(PART_NAMES), t=t,
                            T_world_part=T_world_part, T_cam_part=T_cam_part)
        np.savez_compressed(tmp / "gt" / "boxes.npz", labels=np.array(PART_NAMES), boxes_xyxy=np.asarray(boxes),
                            visible_px=np.asarray(vis_px), hand_box_xyxy=np.asarray(hand_box).reshape(-1, 4),
                            hand_visible_px=np.asarray(hand_px, np.int32))
        procs = []
        for r in demo.procedures:  # physics steps → frame indices (first frame at or after the step)
            i0 = int(np.searchsorted(frame_step, r.i_start))
            i1 = int(np.searchsorted(frame_step, r.i_end))
            if i0 >= n:
                continue
            procs.append({"target": r.target, "reference": r.reference, "i_start": i0, "i_end": min(i1, n - 1),
                          "t_start": i0 / cfg.fps, "t_end": min(i1, n - 1) / cfg.fps,
                          "thumb_tip_world": r.thumb_tip_world, "index_tip_world": r.index_tip_world})
        (tmp / "gt" / "procedures.json").write_text(json.dumps({"procedures": procs}, indent=2) + "\n")
        (tmp / "gt" / "README.md").write_text("Simulator ground truth, for scoring only. No stage of learn or "
                                              "execute may read it.\n")
        config = asdict(cfg)
        config["order"] = order
        config["demonstrator"] = {k: v for k, v in asdict(demo_config).items() if k != "dt_s"}
        (tmp / "record_config.json").write_text(json.dumps(config, indent=2) + "\n")
        if sheet:
            contact_sheet(sheet, tmp / "contact_sheet.png")
    wall = time.perf_counter() - t0
    return {"frames": n, "duration_s": n / cfg.fps, "procedures": procs, "wall_s": wall, "out": str(out)}


def print_summary(summary: dict) -> None:
    rows = [[k + 1, p_["target"], p_["reference"], f"{p_['t_start']:.2f}", f"{p_['t_end']:.2f}"]
            for k, p_ in enumerate(summary["procedures"])]
    print(table(["#", "O+", "O⊥", "t_start s", "t_end s"], rows))
    print(f"{summary['frames']} frames, {summary['duration_s']:.1f} s of demonstration, recorded in "
          f"{summary['wall_s']:.1f} s ({summary['wall_s'] / max(summary['duration_s'], 1e-9):.2f}x real time) "
          f"→ {summary['out']}")
