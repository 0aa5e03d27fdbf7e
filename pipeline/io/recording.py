"""The recording format (DESIGN.md) — written by ``record``, read by ``replay``/``learn``.

    runs/<name>/demo/
      camera.json           fx, fy, cx, cy, width, height, depth_scale, T_base_cam, fps, frames
      rgb/000000.jpg …      colour frames (JPEG quality 95)
      depth/000000.png …    16-bit PNG depth, metres = value × depth_scale (0 = invalid)
      rgb.txt, depth.txt    TUM-style "timestamp filename" lists, so TUM tools read it too
      gt/                   SCORING ONLY: poses.npz, procedures.json, hand.json, boxes.npz

A TUM RGB-D folder (rgb/, depth/, rgb.txt, depth.txt, depth factor 5000) plus a camera.json is
read by the same reader; colour and depth are associated by nearest timestamp.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pipeline import geometry as G
from pipeline.errors import UserError

TUM_DEPTH_SCALE_M = 1.0 / 5000.0  # TUM depth factor 5000 (0.2 mm); ours states its scale in camera.json
JPEG_QUALITY = 95
CAMERA_FIELDS = ("fx", "fy", "cx", "cy", "width", "height", "depth_scale", "T_base_cam", "fps")


@dataclass(frozen=True)
class CameraInfo:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    depth_scale: float  # metres per unit of the 16-bit depth PNG
    T_base_cam: np.ndarray  # (4, 4) camera pose in the robot-base (= world) frame
    fps: float = 30.0

    @property
    def K(self) -> np.ndarray:
        return G.intrinsics_matrix(self.fx, self.fy, self.cx, self.cy)

    def to_json(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width,
                "height": self.height, "depth_scale": self.depth_scale, "depth_unit": "metres per unit",
                "T_base_cam": np.asarray(self.T_base_cam).tolist(), "fps": self.fps,
                "camera_frame": "OpenCV: x right, y down, z forward"}

    @classmethod
    def from_json(cls, d: dict, where: str = "camera.json") -> CameraInfo:
        missing = [k for k in CAMERA_FIELDS if k not in d]
        if missing:
            raise UserError(f"{where} lacks {', '.join(missing)}")
        T = np.asarray(d["T_base_cam"], float)
        if T.shape != (4, 4):
            raise UserError(f"{where}: T_base_cam must be 4x4")
        return cls(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]), int(d["width"]),
                   int(d["height"]), float(d["depth_scale"]), T, float(d.get("fps", 30.0)))


def encode_depth(depth_m: np.ndarray, scale: float = TUM_DEPTH_SCALE_M) -> np.ndarray:
    """Metric depth → uint16 units (0 stays invalid; beyond range is clipped to invalid)."""
    units = np.round(np.nan_to_num(depth_m, nan=0.0) / scale)
    units[(units < 0) | (units > 65535)] = 0
    return units.astype(np.uint16)


def write_frame(folder: Path, i: int, rgb: np.ndarray, depth_m: np.ndarray, scale: float = TUM_DEPTH_SCALE_M) -> None:
    ok1 = cv2.imwrite(str(folder / "rgb" / f"{i:06d}.jpg"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                      [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    ok2 = cv2.imwrite(str(folder / "depth" / f"{i:06d}.png"), encode_depth(depth_m, scale))
    if not (ok1 and ok2):
        raise OSError(f"could not write frame {i} under {folder}")


def write_index(folder: Path, n: int, fps: float, times_s=None) -> None:
    """rgb.txt and depth.txt: frame i at ``times_s[i]`` (default i / fps)."""
    times_s = [i / fps for i in range(n)] if times_s is None else list(times_s)
    for kind, ext in (("rgb", "jpg"), ("depth", "png")):
        lines = [f"# {kind} frames: timestamp filename"]
        lines += [f"{times_s[i]:.6f} {kind}/{i:06d}.{ext}" for i in range(n)]
        (folder / f"{kind}.txt").write_text("\n".join(lines) + "\n")


def _read_list(path: Path) -> list[tuple[float, str]]:
    rows = []
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < 2:
            raise UserError(f"{path}: malformed line {line!r}")
        rows.append((float(parts[0]), parts[1]))
    return rows


class Recording:
    """Lazy access to an RGB-D recording (ours or TUM + camera.json)."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise UserError(f"recording folder {self.folder} does not exist")
        cam_path = self.folder / "camera.json"
        if not cam_path.is_file():
            raise UserError(f"{self.folder} has no camera.json")
        try:
            self.camera = CameraInfo.from_json(json.loads(cam_path.read_text()), str(cam_path))
        except json.JSONDecodeError as e:
            raise UserError(f"{cam_path} is not valid JSON ({e.msg})") from e
        for name in ("rgb.txt", "depth.txt"):
            if not (self.folder / name).is_file():
                raise UserError(f"{self.folder} has no {name}")
        rgb = _read_list(self.folder / "rgb.txt")
        depth = _read_list(self.folder / "depth.txt")
        if not rgb or not depth:
            raise UserError(f"{self.folder}: no frames listed in rgb.txt/depth.txt")
        t_depth = np.array([t for t, _ in depth])
        if len(rgb) == len(depth) and np.allclose([t for t, _ in rgb], t_depth, atol=1e-6):
            pairs = [(t, r, d) for (t, r), (_, d) in zip(rgb, depth)]
        elif self._is_ours():
            raise UserError(f"{self.folder}: {len(rgb)} colour frames but {len(depth)} depth frames")
        else:  # TUM: associate by nearest timestamp within 20 ms, as TUM's associate.py does
            pairs = []
            for t, r in rgb:
                j = int(np.argmin(np.abs(t_depth - t)))
                if abs(t_depth[j] - t) <= 0.02:
                    pairs.append((t, r, depth[j][1]))
            if not pairs:
                raise UserError(f"{self.folder}: no colour frame has a depth frame within 20 ms")
        self.t = np.array([p[0] for p in pairs]) - pairs[0][0]
        self._rgb = [self.folder / p[1] for p in pairs]
        self._depth = [self.folder / p[2] for p in pairs]
        missing = [str(p) for p in self._rgb + self._depth if not p.is_file()]
        if missing:
            raise UserError(f"{self.folder}: {len(missing)} frame files are missing (first: {missing[0]})")

    def _is_ours(self) -> bool:
        return (self.folder / "gt").is_dir()

    def __len__(self) -> int:
        return len(self._rgb)

    def frame_files(self, i: int) -> tuple[Path, Path]:
        """(colour, depth) image files of frame i as stored, for readers that pass the encoded images on."""
        return self._rgb[i], self._depth[i]

    def frame(self, i: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(rgb uint8 H×W×3, depth_m float32 H×W) of frame i; (None, None) for an unreadable frame."""
        bgr = cv2.imread(str(self._rgb[i]), cv2.IMREAD_COLOR)
        d = cv2.imread(str(self._depth[i]), cv2.IMREAD_UNCHANGED)
        if bgr is None or d is None or d.dtype != np.uint16:
            return None, None
        cam = self.camera
        if bgr.shape[:2] != (cam.height, cam.width) or d.shape != (cam.height, cam.width):
            raise UserError(f"frame {i}: image size {bgr.shape[1]}x{bgr.shape[0]} does not match the intrinsics "
                            f"({cam.width}x{cam.height}) in camera.json")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), d.astype(np.float32) * np.float32(cam.depth_scale)

    def check(self, sample: int = 5) -> None:
        """Fail early on a recording that cannot be used (sizes, all-zero depth)."""
        idx = np.unique(np.linspace(0, len(self) - 1, min(sample, len(self))).astype(int))
        zero = 0
        for i in idx:
            rgb, depth = self.frame(int(i))
            if rgb is None:
                continue
            zero += int(not np.any(depth > 0))
        if zero == len(idx):
            raise UserError(f"{self.folder}: the depth maps are all zero (no valid depth)")
