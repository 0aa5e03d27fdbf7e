"""The object-centric representation (DESIGN.md): per frame and part — pixel, pose, validity.

    >>> rep = Representation.load("runs/d0/repr/representation.npz")
    >>> rep.labels, rep.t.shape, rep.poses.shape      # (n,), (T,), (T, n, 4, 4) camera-from-part
    >>> rep.track("gear0")                           # (t, pixels, poses, valid) of one part

Invalid entries (part not seen, occluded, lost, or a skipped bad frame) have ``valid`` False and NaN
pixels/poses: nothing is invented. Extra fields: ``quality`` (T, n), the tracker's score; ``carried_pixels``
(T, n, 2) and ``carried_poses`` (T, n, 4, 4), NaN except where a part hidden in the demonstrator's hand was
followed with the fingertips (pipeline/representation/carry.py) — a prediction, kept apart from the
measurements; :meth:`Representation.motion` merges it in for the segmentation.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import UserError
from pipeline.intervals import runs as _runs
from pipeline.io.atomic import atomic_write_bytes

FIELDS = ("labels", "t", "pixels", "poses", "valid")
# A carry (a part followed with the fingertips) that gives up without the part, which is next measured back within
# this of where it was last measured before, carried nothing: the hand left without it (after a shaft's release
# the withdrawing hand can be followed as that shaft for 2.3 s and 50 cm away, and the shaft then re-found in its
# hole, where it had been all along). Metric (camera-frame positions): a tracker re-lock lands within ~1 cm
# (tests/io/test_representation.py::test_a_carry_that_leaves_without_the_part_is_dropped).
CARRY_RETURN_M = 0.016
CARRY_REST_FRAMES = 6  # measured frames whose median is "where it was" before / after the carry


@dataclass
class Representation:
    labels: np.ndarray  # (n,) str
    t: np.ndarray  # (T,) seconds
    pixels: np.ndarray  # (T, n, 2) u, v
    poses: np.ndarray  # (T, n, 4, 4) T_cam_part
    valid: np.ndarray  # (T, n) bool
    quality: np.ndarray | None = None  # (T, n)
    carried_pixels: np.ndarray | None = None  # (T, n, 2), NaN where not carried
    carried_poses: np.ndarray | None = None  # (T, n, 4, 4), NaN where not carried

    def __post_init__(self) -> None:
        self.labels = np.asarray(self.labels).astype(str)
        T, n = len(self.t), len(self.labels)
        for name, shape in (("pixels", (T, n, 2)), ("poses", (T, n, 4, 4)), ("valid", (T, n))):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"representation: {name} has shape {np.shape(getattr(self, name))}, want {shape}")
        self.valid = np.asarray(self.valid, bool)
        self.pixels = np.where(self.valid[..., None], self.pixels, np.nan)
        self.poses = np.where(self.valid[..., None, None], self.poses, np.nan)
        if (self.carried_pixels is None) != (self.carried_poses is None):
            raise ValueError("representation: carried_pixels and carried_poses come together")
        if self.carried_pixels is not None:
            for name, shape in (("carried_pixels", (T, n, 2)), ("carried_poses", (T, n, 4, 4))):
                if np.shape(getattr(self, name)) != shape:
                    raise ValueError(f"representation: {name} has shape {np.shape(getattr(self, name))}, want {shape}")

    @property
    def carried(self) -> np.ndarray:
        """(T, n) bool: frames where a part was followed in the hand (never where it is valid), less the carries
        the next measurement contradicts (:data:`CARRY_RETURN_M`)."""
        if self.carried_pixels is None:
            return np.zeros(self.valid.shape, bool)
        c = np.isfinite(self.carried_pixels).all(axis=-1) & ~self.valid
        for j in range(c.shape[1]):
            for a, b in _runs(c[:, j]):
                if self._carried_nothing(j, a, b):
                    c[a:b, j] = False
        return c

    def _carried_nothing(self, j: int, a: int, b: int) -> bool:
        """The carry [a, b) gave up without the part (it is not measured as the carry ends), and the part is next
        measured back where it was before the carry, while the prediction strayed farther than that: what the
        hand took away was not this part. (A carry that ends because the part is re-found on its seat — the
        prediction following the withdrawing hand for a few frames after the release — is left to the
        segmentation, which counts it as a loss at the procedure's end.)"""
        seen = np.flatnonzero(self.valid[:, j])
        before, after = seen[seen < a][-CARRY_REST_FRAMES:], seen[seen >= b][:CARRY_REST_FRAMES]
        if not len(before) or not len(after) or after[0] == b:
            return False
        p0 = np.median(self.poses[before, j, :3, 3], axis=0)
        back = np.linalg.norm(np.median(self.poses[after, j, :3, 3], axis=0) - p0) <= CARRY_RETURN_M
        strayed = np.linalg.norm(self.carried_poses[a:b, j, :3, 3] - p0, axis=1).max() > CARRY_RETURN_M
        return bool(back and strayed)

    def motion(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pixels, poses, known): the measurements, and where a part was hidden in the hand, its prediction
        (:attr:`carried`)."""
        c = self.carried
        if not c.any():
            return self.pixels, self.poses, self.valid
        pixels = np.where(c[..., None], self.carried_pixels, self.pixels)
        poses = np.where(c[..., None, None], self.carried_poses, self.poses)
        return pixels, poses, self.valid | c

    @classmethod
    def empty(cls, labels, t) -> Representation:
        T, n = len(t), len(labels)
        return cls(np.asarray(labels), np.asarray(t, float), np.full((T, n, 2), np.nan),
                   np.full((T, n, 4, 4), np.nan), np.zeros((T, n), bool), np.zeros((T, n)),
                   np.full((T, n, 2), np.nan), np.full((T, n, 4, 4), np.nan))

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
        if self.carried_pixels is not None and np.isfinite(self.carried_pixels).any():
            extra.update(carried_pixels=np.asarray(self.carried_pixels, float),
                         carried_poses=np.asarray(self.carried_poses, float))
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
            carried = (z["carried_pixels"], z["carried_poses"]) if "carried_pixels" in z else (None, None)
            return cls(z["labels"], z["t"], z["pixels"], z["poses"], z["valid"],
                       z["quality"] if "quality" in z else None, *carried)
        except (ValueError, OSError) as e:
            raise UserError(f"{path} is not a valid representation file ({e})") from e
