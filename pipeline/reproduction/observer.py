"""What the robot knows about the parts: camera observations in the robot base frame.

    >>> obs = CameraObserver(cell, camera_info, Perception(camera_info))
    >>> seen = obs.observe(["gear1", "shaft1"], hints={"gear1": T_base_gear1_predicted})
    >>> seen["shaft1"].T_base_part          # (4, 4), from the camera only

The controller only ever sees parts through an :class:`Observer`. :class:`CameraObserver` is the real
one: it renders the cell's RGB-D camera and runs the perception stage (detector + CAD tracker,
``pipeline.representation.perception``), then maps camera-frame poses to the base frame with the
calibrated T_base_cam of camera.json (the first factor of Eq. 21). Simulator ground truth is never read
here; test doubles with ground truth live in tests/ only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pipeline import geometry as G


@dataclass
class Observation:
    """One part's estimated pose. ``T_base_part`` (4, 4): part frame in the robot base frame."""

    label: str
    T_base_part: np.ndarray
    quality: float = 1.0


class Observer(Protocol):
    def observe(self, labels: Sequence[str], hints: dict[str, np.ndarray] | None = None) -> dict[str, Observation]:
        """Pose estimates of the parts in ``labels`` that are found now (missing ones are left out).

        ``hints[label]`` (4, 4) T_base_part: a prior (e.g. the in-gripper pose predicted from the
        forward kinematics and the grasp) that the estimator may start from instead of detecting."""
        ...


class CameraObserver:
    """Renders the cell's camera and estimates part poses with the perception stage.

    ``level_on_table``: the first frame's table corrects the calibration's tilt and height (the robot stands on
    the table, its top is z = 0 of the base: ``calibrate.table_correction``); ``correction`` says what it did."""

    def __init__(self, cell, camera, perception, min_quality: float = 0.0, level_on_table: bool = True):
        self.cell = cell
        self.camera = camera  # pipeline.io.recording.CameraInfo (T_base_cam from calibration)
        self.perception = perception
        self.min_quality = float(min_quality)
        self.T_base_cam = np.asarray(camera.T_base_cam, float)
        self.frames = 0
        self._depth: np.ndarray | None = None  # the last depth frame (m)
        self._level = bool(level_on_table)
        self.correction: dict | None = None  # the table's correction of the calibration, once made

    def _level_on_table(self) -> None:
        from pipeline.reproduction.calibrate import table_correction

        self._level = False
        T_fix, info = table_correction(self.points())
        self.correction = info
        if T_fix is not None:
            self.T_base_cam = T_fix @ self.T_base_cam
            up = getattr(self.perception, "up_cam", None)
            if isinstance(up, np.ndarray):  # the perception's up in the camera (its trackers share the array)
                up[:] = self.T_base_cam[:3, :3].T @ np.array([0.0, 0.0, 1.0])

    def points(self, stride: int = 2) -> np.ndarray | None:
        """The last observed depth frame as points (n, 3) in the base frame (every ``stride``-th pixel), or None."""
        if self._depth is None:
            return None
        d = self._depth[::stride, ::stride]
        K = self.camera.K  # a fresh matrix
        K[:2] /= stride
        P = G.depth_to_points(K, d)[d > 0]
        return G.transform_points(self.T_base_cam, P)

    def observe(self, labels: Sequence[str], hints: dict[str, np.ndarray] | None = None) -> dict[str, Observation]:
        frame = self.cell.render()
        self.frames += 1
        self._depth = frame.depth_m
        if self._level:
            self._level_on_table()
        T_cam_base = G.invert(self.T_base_cam)
        hints_cam = {k: T_cam_base @ v for k, v in (hints or {}).items()}
        found = self.perception.observe(frame.rgb, frame.depth_m, list(labels), hints=hints_cam or None)
        out = {}
        for label in labels:
            po = found.get(label)
            if po is None or not np.all(np.isfinite(po.T_cam_part)) or float(po.quality) < self.min_quality:
                continue
            out[label] = Observation(label, self.T_base_cam @ np.asarray(po.T_cam_part, float), float(po.quality))
        return out


# ---------------------------------------------------------------------------- priors and fusion
def snap_upright(T_base_part: np.ndarray, up_base: np.ndarray, max_tilt_rad: float = math.radians(3.0)) -> np.ndarray:
    """A part resting on the table (or standing in the plate) is upright: a tilt of its +Z from ``up_base``
    below ``max_tilt_rad`` is estimation noise and is removed (yaw and position kept)."""
    T = np.asarray(T_base_part, float).copy()
    z = T[:3, 2]
    up = np.asarray(up_base, float) / np.linalg.norm(up_base)
    tilt = math.acos(float(np.clip(z @ up, -1.0, 1.0)))
    if tilt > max_tilt_rad or tilt < 1e-12:
        return T
    axis = np.cross(z, up)
    T[:3, :3] = G.axis_angle_to_R(axis / np.linalg.norm(axis), tilt) @ T[:3, :3]
    return T


def snap_axis(T_tcp_part: np.ndarray, axis_tcp: np.ndarray, max_tilt_rad: float = math.radians(3.0)) -> np.ndarray:
    """In the gripper: the part's +Z is held along ``axis_tcp`` by the parallel pads (it was grasped
    upright along its axis); a smaller estimated tilt is noise and is removed."""
    return snap_upright(T_tcp_part, axis_tcp, max_tilt_rad)


def mean_pose(Ts: Sequence[np.ndarray]) -> np.ndarray:
    """Average of a few nearby poses: mean position, chordal mean rotation (projected back onto SO(3))."""
    Ts = np.asarray(Ts, float).reshape(-1, 4, 4)
    U, _, Vt = np.linalg.svd(Ts[:, :3, :3].sum(axis=0))
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return G.make_T(R, Ts[:, :3, 3].mean(axis=0))


def observe_averaged(observer: Observer, labels: Sequence[str], n: int = 1, step=None,
                     hints: dict[str, np.ndarray] | None = None) -> dict[str, Observation]:
    """``n`` observations (``step()`` between them, e.g. a few control periods) fused by :func:`mean_pose`."""
    acc: dict[str, list[Observation]] = {}
    for i in range(max(1, n)):
        if i and step is not None:
            step()
        for k, o in observer.observe(labels, hints).items():
            acc.setdefault(k, []).append(o)
    return {k: Observation(k, mean_pose([o.T_base_part for o in v]), float(np.mean([o.quality for o in v])))
            for k, v in acc.items()}


class PoseAverager:
    """Running mean of repeated estimates of one rigid pose (a part at rest, a part held in the hand): each
    new estimate is fused with all since the last reset; one further than ``reset_m`` / ``reset_rad`` from
    the mean starts a new average (the part has moved: a slip, a person's hand). ``fixed``: the pose cannot
    change (a part clamped to the bench): such an estimate is an outlier and is left out instead."""

    def __init__(self, reset_m: float = 0.004, reset_rad: float = math.radians(4.0), fixed: bool = False):
        self.reset_m, self.reset_rad, self.fixed = reset_m, reset_rad, fixed
        self.poses: list[np.ndarray] = []

    def add(self, T: np.ndarray) -> np.ndarray:
        T = np.asarray(T, float)
        if self.poses:
            M = mean_pose(self.poses)
            if np.linalg.norm(T[:3, 3] - M[:3, 3]) > self.reset_m or \
                    G.rotation_distance(T[:3, :3], M[:3, :3]) > self.reset_rad:
                if self.fixed:
                    return M
                self.poses = []
        self.poses.append(T)
        return mean_pose(self.poses)
