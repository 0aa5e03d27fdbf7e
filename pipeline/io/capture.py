"""A demonstration from a real RGB-D camera: ``record --source realsense --camera-json FILE --seconds S``.

    camera (hardware.Camera: a RealSense through pyrealsense2) ──► rgb/*.jpg, depth/*.png (16-bit, depth_scale)
                                                                  rgb.txt, depth.txt (the frames' own times)
                                                                  camera.json (the device's intrinsics, the
                                                                  calibration's T_base_cam, fps, frames)

The same recording format as a simulated demonstration (pipeline/io/recording.py), without ``gt/``: there is no
ground truth of a person. Frames are timestamped with the time they arrived, so a dropped frame shows as a gap
instead of shifting every later one. Ctrl-C ends the capture early and keeps what was captured; the folder
appears only when complete (temp folder, then rename).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pipeline.errors import UserError
from pipeline.io.atomic import atomic_dir
from pipeline.io.recording import write_frame, write_index

DEPTH_SCALE_M = 0.0001  # as the simulated recordings: 0.1 mm per unit, 6.5 m at most


def capture(camera, out: Path, seconds: float, force: bool = False, progress: bool = True,
            clock: Callable[[], float] = time.monotonic) -> dict:
    """Record ``seconds`` of frames from ``camera`` (``render()`` → rgb, depth_m; ``camera_json()``) into ``out``."""
    from tqdm import tqdm

    if seconds <= 0:
        raise UserError(f"--seconds must be positive, got {seconds}")
    cam = dict(camera.camera_json())
    fps = float(cam.get("fps", 30.0))
    n_max = max(1, int(round(seconds * fps)))
    times: list[float] = []
    with atomic_dir(Path(out), force=force) as tmp:
        (tmp / "rgb").mkdir()
        (tmp / "depth").mkdir()
        bar = tqdm(total=n_max, desc="capture", unit="frame", disable=not progress)
        t0 = None
        try:
            while len(times) < n_max:
                frame = camera.render()
                t = clock()
                t0 = t if t0 is None else t0
                rgb, depth = np.asarray(frame.rgb), np.asarray(frame.depth_m, np.float32)
                if rgb.shape[:2] != (cam["height"], cam["width"]) or depth.shape != rgb.shape[:2]:
                    raise UserError(f"the camera gave {rgb.shape[1]}x{rgb.shape[0]} frames, camera.json says "
                                    f"{cam['width']}x{cam['height']}")
                write_frame(tmp, len(times), rgb, depth, DEPTH_SCALE_M)
                times.append(t - t0)
                bar.update(1)
        except KeyboardInterrupt:
            print(f"\ncapture stopped after {len(times)} frames")
        bar.close()
        if not times:
            raise UserError("no frame was captured")
        write_index(tmp, len(times), fps, times)
        cam.update(depth_scale=DEPTH_SCALE_M, frames=len(times), depth_unit="metres per unit",
                   camera_frame="OpenCV: x right, y down, z forward")
        (tmp / "camera.json").write_text(json.dumps(cam, indent=2) + "\n")
    dt = np.diff(times) if len(times) > 1 else np.array([1 / fps])
    return {"frames": len(times), "duration_s": times[-1] + 1 / fps, "fps_measured": float(1 / np.median(dt)),
            "dropped": int(np.sum(dt > 1.5 / fps)), "out": str(out)}


def capture_realsense(out: Path, camera_json: Path, seconds: float, serial: str | None = None,
                      force: bool = False) -> dict:
    """``record --source realsense[:SERIAL]``: the camera's intrinsics, ``camera_json``'s T_base_cam and size."""
    from pipeline.reproduction.ur import RealSenseCamera

    path = Path(camera_json)
    if not path.is_file():
        raise UserError(f"--camera-json {path}: no such file (the calibrated camera.json of this camera)")
    cam = RealSenseCamera(json.loads(path.read_text()), serial=serial)
    try:
        return capture(cam, out, seconds, force=force)
    finally:
        cam.close()
