"""The object-centric representation (DESIGN.md): per frame and part — pixel, pose, validity.

    >>> rep = Representation.load("runs/d0/repr/representation.npz")
    >>> rep.labels, rep.t.shape, rep.poses.shape      # (n,), (T,), (T, n, 4, 4) camera-from-part
    >>> rep.track("gear0")                           # (t, pixels, poses, valid) of one part

Invalid entries (part not seen, occluded, lost, or a skipped bad frame) have ``valid`` False and NaN
pixels/poses: nothing is invented. ``quality`` (T, n) is the tracker's score (extra field).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import UserError
from pipeline.io.atomic import atomic_write_bytes

FIELDS = ("labels", "t", "pixels", "poses", "valid")


@dataclass
class Representation:
    labels: np.ndarray  # (n,) str
    t: np.ndarray  # (T,) seconds
    pixels: np.ndarray  # (T, n, 2) u, v
    poses: np.ndarray  # (T, n, 4, 4) T_cam_part
    valid: np.ndarray  # (T, n) bool
    quality: np.ndarray | None = None  # (T, n)

    def __post_init__(self) -> None:
        self.labels = np.asarray(self.labels).astype(str)
        T, n = len(self.t), len(self.labels)
        for name, shape in (("pixels", (T, n, 2)), ("poses", (T, n, 4, 4)), ("valid", (T, n))):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"representation: {name} has shape {np.shape(getattr(self, name))}, want {shape}")
        self.valid = np.asarray(self.valid, bool)
        self.pixels = np.where(self.valid[..., None], self.pixels, np.nan)
        self.poses = np.where(self.valid[..., None, None], self.poses, np.nan)

    @classmethod
    def empty(cls, labels, t) -> Representation:
        T, n = len(t), len(labels)
        return cls(np.asarray(labels), np.asarray(t, float), np.full((T, n, 2), np.nan),
                   np.full((T, n, 4, 4), np.nan), np.zeros((T, n), bool), np.zeros((T, n)))

    def index(self, label: str) -> int:
        hits = np.nonzero(self.labels == label)[0]
        if len(hits) == 0:
            raise KeyError(f"no part {label!r} in the representation ({', '.join(self.labels)})")
        return int(hits[0])

    def track(self, label: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        j = self.index(label)
        return self.t, self.pixels[:, j], self.poses[:, j], self.valid[:, j]

    def save(self, path: Path) -> None:
        buf = io.BytesIO()
        extra = {} if self.quality is None else {"quality": np.asarray(self.quality, float)}
        np.savez_compressed(buf, labels=self.labels, t=self.t, pixels=self.pixels, poses=self.poses,
                            valid=self.valid, **extra)
        atomic_write_bytes(Path(path), buf.getvalue())

    @classmethod
    def load(cls, path: Path) -> Representation:
        path = Path(path)
        if not path.is_file():
            raise UserError(f"representation {path} not found (run `cli.py replay` first)")
        try:
            z = np.load(path, allow_pickle=False)
            missing = [k for k in FIELDS if k not in z]
            if missing:
                raise UserError(f"{path} lacks {', '.join(missing)}")
            return cls(z["labels"], z["t"], z["pixels"], z["poses"], z["valid"],
                       z["quality"] if "quality" in z else None)
        except (ValueError, OSError) as e:
            raise UserError(f"{path} is not a valid representation file ({e})") from e
