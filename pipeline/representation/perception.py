"""Perception API: detector + CAD-model tracker → part poses in the camera frame.

    >>> from pipeline.representation.perception import Perception
    >>> per = Perception(camera)                        # camera: CameraInfo (K, T_base_cam)
    >>> obs = per.observe(rgb, depth_m, ["gear0"])      # single frame: detect, initialise, refine
    >>> obs["gear0"].T_cam_part, obs["gear0"].quality
    >>> per.observe(rgb, depth_m, ["gear0"], hints={"gear0": T_cam_gear_predicted})  # part in the gripper
    >>> per.track(rgb, depth_m)                         # next frames: continue from the last poses
    >>> per.step(rgb, depth_m)                          # replay: track all + re-detect lost/unseen parts
    >>> per.carried                                     # parts hidden in the demonstrator's hand (carry.py)

``detect`` is any callable rgb → list of detections with ``label``, ``score`` and ``box``
(x1, y1, x2, y2); by default the trained YOLOX of ``pipeline.representation.detector``, loaded on
first use. Parts that are not found (no box, no depth, or a fit below the quality threshold) are
absent from the returned dicts; nothing is invented.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from pipeline.errors import UserError
from pipeline.io.recording import CameraInfo
from pipeline.product import PART_NAMES, check_part
from pipeline.representation.carry import HandCarry
from pipeline.representation.tracker.modalities import Frame
from pipeline.representation.tracker.tracker import PartTracker, TrackerConfig

WEIGHTS_HINT = "assets/models/yolox_nano.pt"


@dataclass
class PartObservation:
    label: str
    T_cam_part: np.ndarray  # (4, 4) pose of the part in the camera frame
    quality: float  # tracker quality in [0, 1]
    pixel_uv: np.ndarray  # (2,) pixel of the part's bounding-box centre


def load_default_detector() -> Callable:
    """The committed YOLOX detector's ``detect``; a clear UserError when it (or its weights) is missing."""
    try:
        from pipeline.representation.detector import Detector
    except ImportError as e:
        raise UserError(f"the part detector is not available yet (issue 4: {WEIGHTS_HINT}): {e}") from e
    try:
        return Detector.load().detect
    except FileNotFoundError as e:
        raise UserError(f"detector weights are missing ({WEIGHTS_HINT}); train them with `cli.py train-detector` "
                        f"(issue 4)") from e


class Perception:
    def __init__(self, camera: CameraInfo, detect: Callable | None = None, parts: Iterable[str] = PART_NAMES,
                 config: TrackerConfig | None = None, redetect_every: int = 5, refresh_every: int = 30,
                 refresh_below: float = 0.92, follow_hand: bool = True):
        self.camera = camera
        self.parts = tuple(check_part(p) for p in parts)
        self._detect = detect
        self.up_cam = np.asarray(camera.T_base_cam, float)[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        self.trackers = {p: PartTracker(p, config, up_cam=self.up_cam) for p in self.parts}
        self.redetect_every = redetect_every
        self.refresh_every, self.refresh_below, self._since_refresh = refresh_every, refresh_below, 0
        self.reinits = {p: 0 for p in self.parts}
        self.detector_calls = 0
        self._since_detect = 10 ** 9
        self.clock = 0  # frame index, set by the caller (replay): init_events are (clock, label)
        self.init_events: list[tuple[int, str]] = []
        # video (step): a part hidden in the demonstrator's hand follows the fingertips (carry.py)
        self.carry = HandCarry(camera.K, fps=camera.fps) if follow_hand else None

    @property
    def detect(self) -> Callable:
        if self._detect is None:
            self._detect = load_default_detector()
        return self._detect

    def boxes(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """Best-scoring box per requested label."""
        self.detector_calls += 1
        self._since_detect = 0
        best: dict[str, tuple[float, np.ndarray]] = {}
        for d in self.detect(rgb):
            if d.label in self.trackers and (d.label not in best or d.score > best[d.label][0]):
                best[d.label] = (float(d.score), np.asarray(d.box, float))
        return {k: v[1] for k, v in best.items()}

    def _frame(self, rgb: np.ndarray, depth_m: np.ndarray) -> Frame:
        return Frame.make(rgb, depth_m, self.camera.K)

    def _obs(self, labels: Iterable[str]) -> dict[str, PartObservation]:
        out = {}
        for p in labels:
            t = self.trackers[p]
            if t.T is not None and t.valid:
                out[p] = PartObservation(p, t.T.copy(), float(t.quality), t.pixel(self.camera.K))
        return out

    # ------------------------------------------------------------------ the API
    def observe(self, rgb: np.ndarray, depth_m: np.ndarray, labels: Iterable[str] | None = None,
                hints: dict[str, np.ndarray] | None = None) -> dict[str, PartObservation]:
        """Single-frame pose estimation of ``labels`` (default: all parts). ``hints[label]`` is a prior
        T_cam_part (e.g. from the robot's kinematics) used instead of a detection."""
        labels = list(self.parts if labels is None else labels)
        for p in labels:
            if p not in self.trackers:
                raise ValueError(f"part {p!r} is not tracked by this Perception ({', '.join(self.parts)})")
        hints = hints or {}
        frame = self._frame(rgb, depth_m)
        need = [p for p in labels if p not in hints]
        boxes = self.boxes(rgb) if need else {}
        for p in labels:
            t = self.trackers[p]
            if p in hints:
                t.init_from_pose(frame, np.asarray(hints[p], float), iterations_scale=2)
            elif p in boxes and t.init_from_box(frame, boxes[p], self.up_cam):
                t._finish(frame, t.refine(frame, t.T, t.cfg.scales_track, t.cfg.thresholds_track), learn=True)
            else:
                t.T, t.valid, t.quality = None, False, 0.0
        return self._obs(labels)

    def track(self, rgb: np.ndarray, depth_m: np.ndarray) -> dict[str, PartObservation]:
        """Continue every part that has a pose from the last frame (no detection)."""
        frame = self._frame(rgb, depth_m)
        for t in self.trackers.values():
            t.track(frame)
        return self._obs(self.parts)

    def step(self, rgb: np.ndarray, depth_m: np.ndarray) -> dict[str, PartTracker]:
        """One frame of a video: track, then re-detect parts that are lost (quality low while visible)
        or not found yet / hidden for 15 frames (every ``redetect_every`` frames), and re-initialise them from
        their boxes (kept only if the new fit is valid or better than the old one)."""
        frame = self._frame(rgb, depth_m)
        if self.carry is not None:
            self.carry.before_track(rgb, depth_m, self.trackers)
        for t in self.trackers.values():
            t.track(frame)
        for p in self.same_place():  # one of two look-alikes sits on the other: find it again
            t = self.trackers[p]
            t.valid, t.lost_frames = False, max(t.lost_frames, 2)
        self._since_detect += 1
        lost = [p for p, t in self.trackers.items() if t.T is not None and t.lost]
        # not found yet, or hidden for a while (it may have moved meanwhile): look again now and then
        unseen = [p for p, t in self.trackers.items() if t.T is None or t.hidden_frames >= 15]
        # a valid but mediocre fit may sit in a wrong local optimum (a shaft that slid into its hole while
        # the tracker kept it on the plate): now and then, try a fresh initialisation and keep it if it is better
        self._since_refresh += 1
        mediocre = [p for p, t in self.trackers.items() if t.valid and t.quality < self.refresh_below]
        refresh = mediocre and self._since_refresh >= self.refresh_every
        if lost or refresh or (unseen and self._since_detect >= self.redetect_every):
            boxes = self.boxes(rgb)
            for p in lost + unseen:
                if p in boxes:
                    self._try_init(frame, p, boxes[p])
            if refresh:
                self._since_refresh = 0
                for p in mediocre:
                    if p in boxes:
                        self._try_init(frame, p, boxes[p], margin=0.03)
        if self.carry is not None:
            self.carry.after_track(frame, rgb, depth_m, self.trackers)
        return self.trackers

    def same_place(self) -> list[str]:
        """Parts of one kind (two shafts, two gears) tracked in one place: two rigid parts cannot be, so the track
        with the lower quality has locked onto its look-alike (a shaft carried under the hand, its tracker dragged
        onto the other shaft standing in the plate, 46 mm from where it really went). One place: the origins (the
        parts' bottom-face centres) closer than half the thinner part's diameter across its axis and half the
        shorter part's height along it (6 mm and 22 mm for the shafts, 22 mm and 5 mm for the gears: gears stacked
        on one shaft are a thickness apart). tests/representation/test_tracker.py pins it."""
        out = []
        valid = [(p, t) for p, t in self.trackers.items() if t.valid and t.T is not None]
        for k, (p, a) in enumerate(valid):
            for q, b in valid[k + 1:]:
                if p.rstrip("0123456789") != q.rstrip("0123456789"):
                    continue
                d = b.T[:3, 3] - a.T[:3, 3]
                axis = a.T[:3, 2]
                along = abs(float(d @ axis))
                across = float(np.linalg.norm(d - (d @ axis) * axis))
                ext = np.minimum(a.model.extent, b.model.extent)
                if across < 0.5 * min(ext[0], ext[1]) and along < 0.5 * ext[2]:
                    out.append(p if a.quality < b.quality else q)
        return out

    @property
    def carried(self) -> dict[str, np.ndarray]:
        """Parts hidden in the demonstrator's hand after the last :meth:`step`: predicted T_cam_part (not a
        measurement; see carry.py)."""
        return self.carry.predicted if self.carry is not None else {}

    def _try_init(self, frame: Frame, p: str, box: np.ndarray, margin: float | None = None) -> None:
        """Re-initialise ``p`` from ``box``; with ``margin`` (a refresh of a valid track) keep the result only if it
        is valid and its quality beats the current one by that much, else keep it if it is valid or better than
        the current state."""
        t = self.trackers[p]
        before = (t.T, copy.deepcopy(t.hist), t.quality, t.visible, t.valid, t.lost_frames, t.T_prev)
        first = t.T is None
        rots = () if t.R_last_valid is None else (t.R_last_valid,)
        if t.T is not None and t.valid:
            rots = (*rots, t.T[:3, :3].copy())
        if not t.init_from_box(frame, box, self.up_cam, rots):
            return
        if margin is not None:
            # a refresh replaces a valid track only with a valid fit: a box of a mostly covered part (a shaft
            # stub under the gear on it, which the zoomed detector finds) re-initialised 10 mm off along its
            # hidden axis, too little in view to be valid, at a higher score
            # (tests/representation/test_tracker.py::test_a_refresh_replaces_a_valid_track_only_with_a_valid_better_fit)
            better = t.valid and t.quality > before[2] + margin
        else:
            better = first or t.valid or t.quality > before[2]
        if better:
            self.reinits[p] += 0 if first else 1
            self.init_events.append((self.clock, p))
        else:  # the re-initialisation fits worse than what we had: keep the old state
            t.T, t.hist, t.quality, t.visible, t.valid, t.lost_frames, t.T_prev = before
