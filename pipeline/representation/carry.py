"""Parts carried by the demonstrator's hand: follow the fingertips while the part is hidden in the hand.

    >>> carry = HandCarry(K)
    >>> carry.before_track(rgb, depth_m, trackers)     # carried parts: start the tracker at the predicted pose
    >>> for t in trackers.values(): t.track(frame)
    >>> carry.after_track(frame, rgb, depth_m, trackers)
    >>> carry.predicted                                # {part: T_cam_part} of the parts reported as carried

A part in the hand is mostly hidden (a shaft by 70-100 %): the tracker holds its last pose and reports it
invalid while the part leaves that pose with the hand; on its own it finds the part again only when the
detector does. The fingertip marks stay in view most of the time, so:

* **start**: a tracked part turns invalid (hidden or lost) while a fingertip of the hand — the thumb or index
  mark, back-projected with depth (pipeline/representation/hand.py); often only one is in view — touches it
  (within ``assoc_margin_m`` of its model surface): it may be in the hand. The offsets
  (part − each tip seen) and the orientation are frozen then.
* **follow**: each frame the tracker starts from the pose predicted by the tips seen (mean of tip + offset)
  and locks on whatever of the part is visible; whenever it has the part valid in the hand, the offsets are
  re-anchored to that pose.
* **confirm**: only once the place where it rested (its last valid pose) is seen *empty* — in clear view
  (``empty_visible`` of its surface unoccluded) and the depth image confirming less than ``empty_depth_fit``
  of that surface — is it reported as carried. This keeps a part the hand merely covers (a shaft a gear is
  being put on) from being dragged along with the retreating hand; a carry not confirmed within
  ``confirm_within_s`` is dropped.
* **end**: the part fits at its old place again before confirmation (the hand only passed over it); the
  fingers open by more than ``release_open_m`` for ``release_frames`` frames (both tips seen; released: the
  tracker goes on from the pose where the hand let go); the part measured at rest while a fingertip leaves it;
  the predicted pose in view (``misfit_visible`` of the surface) and fitting nothing for ``misfit_s`` (the hand
  holds nothing any more); the hand is not seen for ``max_unseen_s``; or it has lasted ``max_s`` (a bound on a
  wrong association).

Times are seconds, turned into frames with the recording's rate. The confirmation's second counts from when the
fingertips leave the place where they took the part (``hand_left_m``): however slowly a person's fingers close
(up to 0.6 s in pipeline/sim/people.py), the clock starts with the lift; a hand that only hovers over a part
moves about and uses it up (a 2 s window from the start instead confirmed a seated gear as carried while the hand
worked beside it). A carry lasts at most 15 s: the slowest person's grasp-to-release (twice the default person's
phases, a hesitation and a correction on the way) is about 13 s.

The prediction is not a measurement: the representation keeps it apart (``carried_*`` fields), never in
``poses``/``valid``. Segmentation reads it as the part's pixel trajectory while it is hidden in the hand.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline import geometry as G
from pipeline.representation.hand import fingertips_in_frame, mark_masks


@dataclass
class Carry:
    offsets: dict[int, np.ndarray]  # fingertip (0 thumb, 1 index) → part origin − tip at the start, camera frame
    R: np.ndarray  # (3, 3) orientation at the start (held)
    T_origin: np.ndarray  # (4, 4) where the part rested when the hand took it
    aperture: float | None  # thumb–index distance at the start (m), when both tips were seen
    uv_hand: np.ndarray  # (2,) last fingertip pixel (where to look for the tips next)
    confirmed: bool = False  # its resting place was seen empty
    unseen: int = 0  # consecutive frames without a usable fingertip
    opened: int = 0  # consecutive frames with the fingers wider than at the start
    age: int = 0  # frames since the start
    tips0: dict = field(default_factory=dict)  # the tips touching the part at the start
    away: int = 0  # frames since the fingertips left where they took the part (the confirmation's clock)
    still_T: np.ndarray | None = None  # the part measured at rest in the hand's presence: its pose then ...
    still_tips: dict = field(default_factory=dict)  # ... and the fingertips then
    tips: dict = field(default_factory=dict)  # the tips seen this frame
    misfit: int = 0  # consecutive frames the part, in view at the predicted pose, did not fit there


class HandCarry:
    def __init__(self, K: np.ndarray, assoc_margin_m: float = 0.02, recent_frames: int = 3,
                 release_open_m: float = 0.012, max_unseen_s: float = 1.0, search_px: float = 90.0,
                 empty_visible: float = 0.6, empty_depth_fit: float = 0.2, release_frames: int = 3,
                 confirm_within_s: float = 1.0, max_s: float = 15.0, fps: float = 30.0, hand_left_m: float = 0.01,
                 still_m: float = 0.003, misfit_s: float = 0.5, misfit_visible: float = 0.15):
        self.K = np.asarray(K, float)
        max_unseen, confirm_within, max_frames = (int(round(x * fps)) for x in (max_unseen_s, confirm_within_s, max_s))
        self.assoc_margin_m, self.recent_frames = assoc_margin_m, recent_frames
        self.release_open_m, self.max_unseen, self.search_px = release_open_m, max_unseen, search_px
        self.active: dict[str, Carry] = {}
        self.predicted: dict[str, np.ndarray] = {}  # confirmed carries of the last frame: T_cam_part
        self.release_frames, self.confirm_within, self.hand_left_m = release_frames, confirm_within, hand_left_m
        self.still_m = still_m
        self.misfit_frames = max(1, int(round(misfit_s * fps)))
        self.misfit_visible = misfit_visible
        self.max_frames = max_frames  # a safety bound on a wrong association
        # the resting place counts as seen empty when this much of the part's surface there is unoccluded and the
        # depth image confirms less than empty_depth_fit of it (geometry only: colour contrast is no evidence)
        self.empty_visible, self.empty_depth_fit = empty_visible, empty_depth_fit
        self._since_valid: dict[str, int] = {}
        self._last_valid: dict[str, np.ndarray] = {}
        self._masks: tuple | None = None

    # ------------------------------------------------------------------ the hand
    def tips(self, rgb: np.ndarray, depth_m: np.ndarray, uv_near: np.ndarray) -> dict[int, np.ndarray]:
        """{0: thumb tip, 1: index tip} (3,) camera frame, those seen near ``uv_near`` (the hand often hides
        one of them behind the part or itself)."""
        if self._masks is None or self._masks[0] is not rgb:  # colour masks once per frame
            self._masks = (rgb, mark_masks(rgb))
        found = fingertips_in_frame(rgb, depth_m, self.K, np.asarray(uv_near, float), self.search_px,
                                    masks=self._masks[1])
        return {k: tip for k, tip in enumerate(found) if tip is not None}

    # ------------------------------------------------------------------ per frame
    def before_track(self, rgb: np.ndarray, depth_m: np.ndarray, trackers: dict) -> None:
        """Start each carried part's tracker at fingertips + offsets, unless the tracker had it valid (its own
        motion model is better then); end the carry when the fingers open or the hand stays out of view."""
        for p, c in list(self.active.items()):
            t = trackers[p]
            tips = {k: v for k, v in self.tips(rgb, depth_m, c.uv_hand).items() if k in c.offsets}
            c.tips = tips
            if not tips:
                c.unseen += 1
                if c.unseen > self.max_unseen:
                    del self.active[p]
                continue
            c.unseen = 0
            c.uv_hand = G.project(self.K, np.mean(list(tips.values()), axis=0))
            if c.aperture is not None and len(tips) == 2:
                wider = np.linalg.norm(tips[1] - tips[0]) > c.aperture + self.release_open_m
                c.opened = c.opened + 1 if wider else 0
                if c.opened >= self.release_frames:  # the fingers opened (not one depth outlier): let go here
                    del self.active[p]
                    continue
            if not t.valid:
                t.T = G.make_T(c.R, np.mean([tip + c.offsets[k] for k, tip in tips.items()], axis=0))
                t.T_prev = None

    def _let_go(self, c: Carry, t) -> bool:
        """The part is measured still (within ``still_m`` of where it was first measured at rest) while a fingertip
        seen then has moved more than ``hand_left_m`` from where it was: not in the hand any more."""
        if c.still_T is None or np.linalg.norm(t.T[:3, 3] - c.still_T[:3, 3]) > self.still_m:
            c.still_T, c.still_tips = t.T.copy(), {k: v.copy() for k, v in c.tips.items()}
            return False
        common = [k for k in c.tips if k in c.still_tips]
        return bool(common) and max(np.linalg.norm(c.tips[k] - c.still_tips[k]) for k in common) > self.hand_left_m

    def after_track(self, frame, rgb: np.ndarray, depth_m: np.ndarray, trackers: dict) -> None:
        """Confirm, re-anchor or end carries, start new ones; fill :attr:`predicted`."""
        self.predicted = {}
        for p, t in trackers.items():
            self._since_valid[p] = 0 if t.valid else self._since_valid.get(p, 10 ** 9) + 1
            if t.valid:
                self._last_valid[p] = t.T.copy()
        for p, c in list(self.active.items()):
            t = trackers[p]
            c.age += 1
            if c.age > self.max_frames:
                del self.active[p]
                continue
            # the confirmation's clock runs once the hand has left where it took the part (a tip seen > 1 cm from
            # its place then, or none seen): fingers closing slowly on a part and a slow lift do not use it up
            common = [k for k in c.tips if k in c.tips0]
            if not common or max(np.linalg.norm(c.tips[k] - c.tips0[k]) for k in common) > self.hand_left_m:
                c.away += 1
            if not c.confirmed:
                q, vis, _ = t.evaluate(frame, c.T_origin)
                if vis >= t.cfg.min_visible and q >= t.cfg.valid_quality and not t.valid:
                    t._finish(frame, c.T_origin, learn=False)  # still where it was: the hand only covered it
                    del self.active[p]
                    continue
                q_depth, vis_d = t.depth_fit(frame, c.T_origin)
                if vis_d >= self.empty_visible and q_depth < self.empty_depth_fit:
                    c.confirmed = True  # its resting place is in clear view and the depth shows no part there
                elif c.away > self.confirm_within:
                    # never seen to leave (covered, e.g. a shaft a gear went onto): back to where it rested
                    t.T, t.T_prev = c.T_origin.copy(), None
                    del self.active[p]
                    continue
            # measured at rest while the fingertips move off it: the hand has let go (the fingers' opening was not
            # seen — one tip hidden); else the carry would follow the withdrawing hand with the part left behind
            # (a seated gear followed into the next procedure for 5 s). A held part moves with the tips.
            if c.confirmed and t.valid and self._let_go(c, t):
                del self.active[p]
                continue
            # in view at the predicted pose and not there, frame after frame: the hand has let go and the prediction
            # follows a hand that holds nothing (only one fingertip seen, so the opening was not; the part left at its
            # seat too little in view to be measured at rest: a far camera's shaft in its hole followed for 4.7 s
            # into the next procedure, test_a_carry_that_fits_nothing_for_half_a_second_ends). A part hidden in the
            # hand is not in view there: no evidence, the carry goes on.
            if c.confirmed and (t.valid or t.quality >= t.cfg.valid_quality):
                c.misfit = 0
            elif c.confirmed and t.visible >= self.misfit_visible:  # (out of view: no evidence either way)
                c.misfit += 1
                if c.misfit >= self.misfit_frames:
                    del self.active[p]
                    continue
            fits = t.T is not None and (t.valid or t.quality >= t.cfg.valid_quality)  # (partly) seen in the hand
            if fits and c.tips:  # re-anchor the offsets to this frame's fit and tips
                c.R = t.T[:3, :3].copy()
                c.offsets.update({k: t.T[:3, 3] - tip for k, tip in c.tips.items()})
            if c.confirmed and not t.valid and t.T is not None:
                self.predicted[p] = t.T.copy()
        for p, t in trackers.items():
            if p in self.active or t.T is None or t.valid or not 0 < self._since_valid[p] <= self.recent_frames:
                continue
            T0 = self._last_valid[p]  # where it was last seen (the held pose may have drifted since)
            centre = T0[:3, :3] @ t.model.centre + T0[:3, 3]
            tips = self.tips(rgb, depth_m, G.project(self.K, centre))
            # a fingertip touching the part: within assoc_margin_m of its surface (the model's points in the view
            # nearest to the pose; the mark's centre sits its radius, ~1 cm, off the skin)
            surface = t.model.surface_pts[t.model.nearest_view(T0)] @ T0[:3, :3].T + T0[:3, 3]
            near = {k: tip for k, tip in tips.items()
                    if np.linalg.norm(surface - tip, axis=1).min() <= self.assoc_margin_m}
            if not near:
                continue
            self.active[p] = Carry(offsets={k: T0[:3, 3] - tip for k, tip in near.items()}, R=T0[:3, :3].copy(),
                                   T_origin=T0.copy(),
                                   aperture=float(np.linalg.norm(near[1] - near[0])) if len(near) == 2 else None,
                                   uv_hand=G.project(self.K, np.mean(list(near.values()), axis=0)),
                                   tips0={k: v.copy() for k, v in near.items()})
