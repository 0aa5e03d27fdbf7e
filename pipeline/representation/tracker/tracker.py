"""Per-part 6-DoF tracker: joint Gauss-Newton over the region and depth modalities with Tikhonov regularisation.

    >>> pt = PartTracker("gear0")
    >>> frame = Frame.make(rgb, depth_m, camera.K)
    >>> pt.init_from_box(frame, box_xyxy, up_cam)    # Eq. 3 position, table-aligned, yaw hypotheses
    >>> pt.track(frame)                              # next frame: a few iterations from the last pose
    >>> pt.T, pt.quality, pt.valid

One frame = a few *correspondence iterations* (ICG): at each, the viewpoint closest to the current
pose is picked, region lines are established at the current scale (coarse to fine) and depth
correspondences within the current distance threshold (shrinking); then ``updates`` Newton steps
(Gauss-Newton here: both modalities are least squares in the Gaussian approximation) solve

    (Σ_region wJᵀJ + Σ_depth wJᵀJ + diag(λ_r I₃, λ_t I₃)) θ = −Σ wJᵀe,   T ← T·exp(θ),

where the Tikhonov terms λ_r, λ_t damp the rotation and translation steps (as in ICG's optimisation,
values our own). While tracking, the rotation about a gear's axis gets 10x λ_r: its tooth phase
is seen through a few pixels of teeth only, and undamped it jumps between neighbouring minima.

Quality = √(depth inlier fraction · region contrast): the fraction of unoccluded surface points
within 5 mm of the measured depth, times the mean foreground posterior inside the contour minus
outside (scale 1, clipped to [0, 1]); both must be good. A part whose surface points are mostly
(> 70 %) hidden behind nearer measurements is *occluded*: its pose is held, and reported valid only while
the part of it still in view (at least 10 %) confirms the held pose with quality >= 0.8.

Simplifications / additions against ICG (Stoiber et al. 2022), documented where they live:
* a constant-velocity prediction of the start pose (the demonstrator's hand moves parts fast);
* a part at rest (one Gauss-Newton step from its last pose moves it by under ``still_step_m``) takes that step
  instead of the full schedule: most parts of an assembly scene stand still in most frames;
* a single depth pixel per surface point (projective association, no stride search), and points
  measured nearer than the model by > 2.5 σ are occluders, whatever the threshold;
* yaw hypotheses for the initialisation (the paper's procedure, not part of ICG), and for a gear
  given a prior pose a search over its tooth phase;
* prisms (gears, shafts) are symmetric under a half turn about a horizontal axis: the +Z-up pose of
  the two is reported (:meth:`PartTracker.canonical`).
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from pipeline.product import load_assembly, yaw_period  # noqa: F401 (yaw_period: re-exported)
from pipeline.representation.tracker.modalities import (
    ColourHistograms,
    Frame,
    chromaticity,
    colour_fit,
    depth_correspondences,
    depth_terms,
    region_correspondences,
    region_terms,
    rodrigues,
)
from pipeline.representation.tracker.model import ViewpointModel, load_model


def _exp(theta: np.ndarray) -> np.ndarray:
    """The body-frame increment of θ = (ω, v) as a 4×4 transform (rotation exp(ω), translation v)."""
    step = np.eye(4)
    step[:3, :3] = rodrigues(theta[:3])
    step[:3, 3] = theta[3:]
    return step


PROFILE: defaultdict[str, float] = defaultdict(float)  # seconds spent per stage, all trackers of the process


@dataclass(frozen=True)
class TrackerConfig:
    scales_track: tuple[float, ...] = (3, 2, 1, 1)
    thresholds_track: tuple[float, ...] = (0.02, 0.01, 0.006, 0.004)  # m
    scales_init: tuple[float, ...] = (4, 4, 3, 3, 2, 2, 1, 1, 1, 1)
    thresholds_init: tuple[float, ...] = (0.05, 0.04, 0.03, 0.02, 0.015, 0.01, 0.007, 0.005, 0.004, 0.004)
    scales_hint: tuple[float, ...] = (3, 3, 2, 2, 1, 1, 1, 1)  # from a prior pose (a part in the gripper)
    thresholds_hint: tuple[float, ...] = (0.03, 0.02, 0.015, 0.01, 0.007, 0.005, 0.004, 0.004)
    updates: int = 2  # Newton steps per correspondence iteration
    tikhonov_rot: float = 1e4  # λ_r, per rad² (data Hessians are in 1/σ² units)
    tikhonov_trans: float = 1e6  # λ_t, per m²
    tikhonov_yaw_factor: float = 10.0  # λ about a gear's axis = factor × λ_r, when tracking
    region_weight: float = 1.0
    region_min_std_px: float = 1.5  # floor of a line's standard deviation (ICG's per-scale standard deviations)
    depth_weight: float = 1.0
    valid_quality: float = 0.6  # reported valid at or above
    lost_quality: float = 0.5  # below this (when visible) the part is re-detected
    min_visible: float = 0.3  # fraction of surface points not occluded, else "occluded"
    # an occluded part (visible < min_visible) stays valid at its held pose while at least this fraction of its
    # surface is in view and confirms the pose with at least this quality (few points: a stricter bar)
    occluded_min_visible: float = 0.1
    occluded_valid_quality: float = 0.8
    velocity_min_visible: float = 0.5  # the motion model extrapolates only fits with this much surface in view
    # the part's CAD colour (assembly.json) must be seen on at least this fraction of its visible surface, else
    # the quality is scaled down (0 disables): a shaft model fits any cylinder, the demonstrator's fingers too
    min_colour_fit: float = 0.25
    yaw_hypotheses_full: int = 12  # parts without rotational symmetry (the baseplate)
    # a part at rest: one Gauss-Newton step at scale 1 from the last pose moves it by less than this (m, translation
    # plus rotation times the part's radius) → that step is taken and the coarse-to-fine schedule skipped. The
    # step that sensor noise alone gives a part at rest is 0.25-0.35 mm (median; 90 % below 0.6 mm, default demo,
    # 0.9 m away); a part that moved, or crept, by 1 mm from the last fitted pose gets the full schedule
    # (tests/representation/test_tracker.py::test_a_part_at_rest_keeps_its_pose_and_a_moved_one_is_followed)
    still_step_m: float = 0.001
    yaw_hypotheses_periodic: int = 4  # gears: within one tooth pitch


class PartTracker:
    def __init__(self, name: str, config: TrackerConfig | None = None, model: ViewpointModel | None = None,
                 up_cam: np.ndarray | None = None):
        self.name = name
        self.cfg = config or TrackerConfig()
        self.model = model or load_model(name)
        self.hist = ColourHistograms()
        self.chroma = chromaticity(np.array(load_assembly().parts[name].rgba[:3]))  # the CAD colour
        self.up_cam = None if up_cam is None else np.asarray(up_cam, float)
        self.T: np.ndarray | None = None
        self.T_prev: np.ndarray | None = None  # pose one frame earlier, when both were valid (motion model)
        self.R_last_valid: np.ndarray | None = None
        self.hidden_frames = 0
        # rotation about a gear's axis is seen only through a few pixels of teeth: damp it more (not in ICG)
        periodic = 0 < yaw_period(name) < 2 * np.pi - 1e-9
        self._lam_yaw = self.cfg.tikhonov_rot * (self.cfg.tikhonov_yaw_factor if periodic else 1.0)
        self.quality = 0.0
        self.visible = 0.0
        self.valid = False
        self.lost_frames = 0

    # ------------------------------------------------------------------ optimisation
    def refine(self, frame: Frame, T: np.ndarray, scales, thresholds, tracking: bool = False) -> np.ndarray:
        m, cfg = self.model, self.cfg
        T = T.copy()
        lam = self._lambda(tracking)
        for scale, thr in zip(scales, thresholds):
            t0 = time.perf_counter()
            v = m.nearest_view(T)
            rc = region_correspondences(frame, self.hist, T, m.contour_pts[v], m.contour_normals[v],
                                        m.contour_fg_len[v], scale, min_std_px=cfg.region_min_std_px)
            t1 = time.perf_counter()
            dc = depth_correspondences(frame, T, m.surface_pts[v], m.surface_normals[v], thr)
            t2 = time.perf_counter()
            PROFILE["region correspondences"] += t1 - t0
            PROFILE["depth correspondences"] += t2 - t1
            if (rc is None or len(rc.w) < 6) and len(dc.w) < 6:
                break
            for _ in range(self.cfg.updates):
                H = lam.copy()
                g = np.zeros(6)
                if rc is not None:
                    Hr, gr, _ = region_terms(rc, T, frame.K)
                    H += cfg.region_weight * Hr
                    g += cfg.region_weight * gr
                if len(dc.w) >= 6:
                    Hd, gd, _ = depth_terms(dc, T)
                    H += cfg.depth_weight * Hd
                    g += cfg.depth_weight * gd
                T = T @ _exp(-np.linalg.solve(H, g))
            PROFILE["gauss-newton updates"] += time.perf_counter() - t2
        return T

    def evaluate(self, frame: Frame, T: np.ndarray) -> tuple[float, float, object]:
        """(quality, visible fraction, region correspondences at scale 1) of pose T in ``frame``."""
        t0 = time.perf_counter()
        m = self.model
        v = m.nearest_view(T)
        dc = depth_correspondences(frame, T, m.surface_pts[v], m.surface_normals[v], 0.005)
        rc = region_correspondences(frame, self.hist, T, m.contour_pts[v], m.contour_normals[v],
                                    m.contour_fg_len[v], 1.0)
        q = self._quality(frame, T, v, dc, rc)
        PROFILE["quality"] += time.perf_counter() - t0
        return q, self._visible(dc, v), rc

    def _quality(self, frame: Frame, T: np.ndarray, v: int, dc, rc) -> float:
        """√(depth inlier fraction · region contrast) of pose T from its depth correspondences within 5 mm ``dc``
        and its region correspondences at scale 1 ``rc`` (module docstring), scaled down when the part's CAD colour
        is seen on less than ``min_colour_fit`` of its visible surface."""
        q_region = float(np.clip(rc.contrast, 0.0, 1.0)) if rc is not None else 0.0
        q = float(np.sqrt(len(dc.w) / max(dc.n_visible, 1) * q_region))
        if self.cfg.min_colour_fit > 0:
            fit = colour_fit(frame, T, self.model.surface_pts[v], self.chroma)
            if fit is not None and fit < self.cfg.min_colour_fit:
                q *= fit / self.cfg.min_colour_fit
        return q

    def _visible(self, dc, v: int) -> float:
        """Fraction of the view's surface points not hidden behind nearer measurements; points off the image or on
        invalid depth are not evidence of occlusion (a part that left its pose must read as lost, not as hidden)."""
        n = len(self.model.surface_pts[v])
        return dc.n_visible / max(dc.n_projected, 1) if dc.n_projected >= 0.3 * n else 1.0

    def feature_fit(self, frame: Frame, T: np.ndarray) -> float:
        """Fraction of the part's protruding surface points (more than 2 mm above the 90th percentile of the
        point heights along +Z in the 12 views nearest to the camera's: the baseplate's peg) in view at pose T
        that the depth confirms within 5 mm (and that show the part's colour); 1.0 when none are in view (no
        evidence either way). At a wrong yaw they land on the flat plate, farther
        than the model says, and fail."""
        m = self.model
        vs = m.nearest_views(T, 12)  # a small feature has a few points per view: pool the neighbouring views
        X, N = m.surface_pts[vs].reshape(-1, 3), m.surface_normals[vs].reshape(-1, 3)
        feat = X[:, 2] > np.percentile(X[:, 2], 90) + 0.002
        if feat.sum() < 3:
            return 1.0
        dc = depth_correspondences(frame, T, X[feat], N[feat], 0.005)
        if dc.n_visible < 3:
            return 1.0
        if len(dc.w) == 0:
            return 0.0
        # ... and shows the part's own colour there: another part lying where the turned peg would be matches the
        # depth too (seen in one execution layout; no test pins it)
        colour = colour_fit(frame, np.eye(4), dc.P, self.chroma, occlusion_margin=np.inf)
        return len(dc.w) / dc.n_visible * (1.0 if colour is None else colour)

    def depth_fit(self, frame: Frame, T: np.ndarray, view: int | None = None) -> tuple[float, float]:
        """(fraction of the visible model surface that the depth image confirms within 5 mm, visible fraction)
        at pose T (``view``: the model view, default the nearest): geometry only (the colour contrast can drop
        for a part that is there)."""
        m = self.model
        v = m.nearest_view(T) if view is None else view
        dc = depth_correspondences(frame, T, m.surface_pts[v], m.surface_normals[v], 0.005)
        return len(dc.w) / max(dc.n_visible, 1), self._visible(dc, v)

    def canonical(self, T: np.ndarray) -> np.ndarray:
        """Gears and shafts are prisms, symmetric under a half turn about a horizontal axis through their
        centre; of the two equivalent poses report the one with +Z up (parts are never upside down here)."""
        if self.up_cam is None or yaw_period(self.name) == 2 * np.pi or T[:3, 2] @ self.up_cam >= 0:
            return T
        flip = np.diag([1.0, -1.0, -1.0, 1.0])
        flip[2, 3] = 2 * self.model.centre[2]
        return T @ flip

    def _finish(self, frame: Frame, T: np.ndarray, learn: bool, reset: bool = False, ev=None) -> None:
        """Store pose T with its quality (``ev``: evaluate(frame, T) when the caller has it already)."""
        q, vis, rc = ev if ev is not None else self.evaluate(frame, T)
        T = self.canonical(T)  # the same fit (a symmetry of the body)
        self.T, self.quality, self.visible = T, q, vis
        self.valid = vis >= self.cfg.min_visible and q >= self.cfg.valid_quality
        if self.valid:
            self.R_last_valid = T[:3, :3].copy()
        # learn the colours whenever the fit is fair, not only when valid: a histogram that stopped learning
        # while the scene changed (a gear moved next to another) would keep the quality low for good
        if learn and rc is not None and vis >= self.cfg.min_visible and q >= self.cfg.lost_quality:
            self.hist.update(rc.fg_idx, rc.bg_idx, reset=reset)

    def _polish(self, frame: Frame, T: np.ndarray) -> None:
        """After an initialisation: learn the histograms from the fitted contour, then refine once more."""
        self._finish(frame, T, learn=True, reset=True)
        T = self.refine(frame, T, (2,) + self.cfg.scales_track, (0.01,) + self.cfg.thresholds_track)
        self._finish(frame, T, learn=True)
        self.lost_frames = self.hidden_frames = 0
        self.T_prev = None

    def _converge(self, frame: Frame) -> None:
        """A part seen again after it was hidden or lost is refined to convergence in this frame (the longer schedule
        of a start from a prior pose), not over the frames that follow: a shaft re-found 9-12 mm high on its weakly
        seen axis otherwise slid into its hole over 0.2-0.4 s after the hand had let go, a motion that segmentation
        took for the hand pushing it home (test_a_part_seen_again_is_converged_in_that_frame)."""
        cfg = self.cfg
        T = self.refine(frame, self.T, cfg.scales_hint, cfg.thresholds_hint, tracking=True)
        ev = self.evaluate(frame, T)
        if ev[0] >= self.quality and ev[1] >= cfg.min_visible:
            self._finish(frame, T, learn=False, ev=ev)

    # ------------------------------------------------------------------ tracking
    def _lambda(self, tracking: bool) -> np.ndarray:
        cfg = self.cfg
        return np.diag([cfg.tikhonov_rot] * 2 + [self._lam_yaw if tracking else cfg.tikhonov_rot]
                       + [cfg.tikhonov_trans] * 3)

    def _still(self, frame: Frame):
        """(the pose one small step from ``self.T``, ``evaluate``'s (quality, visible, region correspondences) at
        ``self.T``) when the part is at rest, else None. At rest: it was valid, well seen and barely moving, is still
        in view and valid at its pose, and one Gauss-Newton step of both modalities at scale 1 moves it by less than
        ``still_step_m`` (the tracker's own objective sees no motion). Most parts of an assembly scene stand still in
        most frames; their full schedule of four correspondence iterations would only re-fit the sensor noise."""
        cfg, m, T = self.cfg, self.model, self.T
        if not (self.valid and self.visible >= cfg.velocity_min_visible):
            return None
        if self.T_prev is not None:  # moved in the last frame by more than a step at rest may: no need to look
            d = np.linalg.inv(self.T_prev) @ T
            angle = np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1))
            if np.linalg.norm(d[:3, 3]) + m.radius * angle > cfg.still_step_m:
                return None
        t0 = time.perf_counter()
        v = m.nearest_view(T)
        rc = region_correspondences(frame, self.hist, T, m.contour_pts[v], m.contour_normals[v],
                                    m.contour_fg_len[v], 1.0, min_std_px=cfg.region_min_std_px)
        dc = depth_correspondences(frame, T, m.surface_pts[v], m.surface_normals[v], 0.005)
        visible = self._visible(dc, v)
        ev = None
        if rc is not None and len(rc.w) >= 6 and len(dc.w) >= 6 and visible >= cfg.velocity_min_visible:
            Hr, gr, _ = region_terms(rc, T, frame.K)
            Hd, gd, _ = depth_terms(dc, T)
            theta = -np.linalg.solve(self._lambda(True) + cfg.region_weight * Hr + cfg.depth_weight * Hd,
                                     cfg.region_weight * gr + cfg.depth_weight * gd)
            if np.linalg.norm(theta[3:]) + np.linalg.norm(theta[:3]) * m.radius < cfg.still_step_m:
                q = self._quality(frame, T, v, dc, rc)
                if q >= cfg.valid_quality:
                    ev = (T @ _exp(theta), (q, visible, rc))
        PROFILE["at-rest check"] += time.perf_counter() - t0
        return ev

    def track(self, frame: Frame) -> None:
        if self.T is None:
            return
        still = self._still(frame)
        if still is not None:
            T_before = self.T
            self._finish(frame, still[0], learn=True, ev=still[1])
            self.T_prev = T_before
            self.hidden_frames = self.lost_frames = 0
            return
        T_start = self.T
        if self.T_prev is not None:  # constant velocity (body frame increment of the last two frames)
            T_start = self.T @ (np.linalg.inv(self.T_prev) @ self.T)
        T = self.refine(frame, T_start, self.cfg.scales_track, self.cfg.thresholds_track, tracking=True)
        ev = self.evaluate(frame, T)
        q, vis = ev[0], ev[1]
        jump = np.linalg.norm(T[:3, 3] - self.T[:3, 3]) > max(0.05, 2 * self.model.radius)
        q_held = 0.0
        if vis < self.cfg.min_visible:  # hidden at the refined pose: also at the pose we started from?
            q_held, vis = self.evaluate(frame, self.T)[:2]
        cfg = self.cfg
        if not jump and cfg.occluded_min_visible <= vis < cfg.min_visible and q_held >= cfg.occluded_valid_quality:
            # mostly hidden, but what is in view of the held pose confirms it (a shaft under the gear put on it,
            # a gear behind the demonstrator's wrist): the part is still there. Hold the pose (too few points to
            # refine it safely), report it valid, learn no colours. Half of a demo's frames missed by the tracker
            # can be such (tests/representation/test_tracker.py::
            # test_a_mostly_covered_part_stays_valid_only_while_its_visible_rest_confirms_it).
            self.visible, self.valid, self.quality, self.T_prev = vis, True, q_held, None
            self.R_last_valid = self.T[:3, :3].copy()
            self.hidden_frames = self.lost_frames = 0
            return
        if vis < self.cfg.min_visible or jump:  # hidden (or diverged): hold the last pose, report it invalid
            self.visible, self.valid, self.quality, self.T_prev = vis, False, 0.0 if jump else q, None
            if jump or vis >= self.cfg.min_visible:
                self.lost_frames += 1
            else:
                self.hidden_frames += 1
            return
        self.hidden_frames = 0
        was_valid, T_before = self.valid, self.T
        self._finish(frame, T, learn=True, ev=ev)
        if self.valid and not was_valid:
            self._converge(frame)
        # the constant-velocity prediction only from fits that constrain every direction: a mostly covered part
        # (a mounted shaft with the fingers on its top and its foot in the hole: its axial position unseen) slid
        # 2-3 mm per frame along the axis, each frame extrapolating the last one's slip, 2 cm within a second
        # (tests/representation/test_tracker.py::test_the_motion_model_extrapolates_only_well_seen_fits)
        well_seen = self.visible >= self.cfg.velocity_min_visible
        self.T_prev = T_before if (was_valid and self.valid and well_seen) else None
        self.lost_frames = self.lost_frames + 1 if self.quality < self.cfg.lost_quality else 0

    @property
    def lost(self) -> bool:
        return self.T is None or self.lost_frames >= 2

    # ------------------------------------------------------------------ initialisation
    def init_from_pose(self, frame: Frame, T0: np.ndarray, iterations_scale: int = 1) -> None:
        """Refine from a prior pose (e.g. a part in the gripper predicted from the robot's kinematics). A gear's
        tooth phase is barely constrained from a few pixels of teeth: its yaw about +Z is searched over a
        quarter-pitch grid within one tooth pitch, keeping the best-scoring fit."""
        if not self.hist.ready:
            self._hist_from_pose(frame, T0)
        cfg = self.cfg
        period = yaw_period(self.name)
        n = cfg.yaw_hypotheses_periodic if 0 < period < 2 * np.pi - 1e-9 else 1
        best = None
        for k in range(n):
            yaw = period * (k / n if k <= n // 2 else k / n - 1)
            Tk = T0.copy()
            Tk[:3, :3] = T0[:3, :3] @ rodrigues(np.array([0.0, 0.0, yaw]))
            Tk[:3, 3] = T0[:3, 3] + T0[:3, :3] @ self.model.centre - Tk[:3, :3] @ self.model.centre
            T = self.refine(frame, Tk, cfg.scales_hint * iterations_scale, cfg.thresholds_hint * iterations_scale)
            q = self.evaluate(frame, T)[0]
            if best is None or q > best[0]:
                best = (q, T)
        self._polish(frame, best[1])
        # A part in the gripper is mostly hidden behind the fingers and the palm (a gear held with its closing axis
        # towards the camera: 25-30 % of its surface in view, fitted within 1-1.5 mm). It is found, as track() keeps
        # a covered part, when what is in view confirms the fit with the occluded bar; below it (a shaft behind a
        # finger: 0.7) it is not (tests/representation/test_tracker.py::
        # test_a_prior_pose_mostly_hidden_is_found_only_when_its_visible_rest_confirms_it).
        if cfg.occluded_min_visible <= self.visible < cfg.min_visible and self.quality >= cfg.occluded_valid_quality:
            self.valid = True
            self.R_last_valid = self.T[:3, :3].copy()

    def init_from_box(self, frame: Frame, box: np.ndarray, up_cam: np.ndarray,
                      rotations: tuple[np.ndarray, ...] = ()) -> bool:
        """Initialise from a detection box (x1, y1, x2, y2): Eq. 3 position from the box centre and the
        median depth of its central region, +Z along the table normal ``up_cam`` (camera frame), and
        the best of several yaw hypotheses after refinement; ``rotations`` adds hypotheses with other
        orientations (e.g. the last tracked one of a part in the hand). Returns False when the box has no depth."""
        cfg = self.cfg
        x1, y1, x2, y2 = np.asarray(box, float)
        uv = np.array([(x1 + x2) / 2, (y1 + y2) / 2])
        h, w = frame.shape
        a, b = (x2 - x1) / 4, (y2 - y1) / 4
        u0, u1 = int(max(uv[0] - a, 0)), int(min(uv[0] + a + 1, w))
        v0, v1 = int(max(uv[1] - b, 0)), int(min(uv[1] + b + 1, h))
        patch = frame.depth[v0:v1, u0:u1]
        if np.sum(patch > 0) < 3:
            return False
        z_med = float(np.median(patch[patch > 0]))
        self._hist_from_box(frame, box, z_med)
        period = yaw_period(self.name)
        n_hyp = 1 if period == 0 else (cfg.yaw_hypotheses_full if period >= 2 * np.pi - 1e-9
                                       else cfg.yaw_hypotheses_periodic)
        self.up_cam = np.asarray(up_cam, float)
        best = None
        hyps = [(period * k / n_hyp, None) for k in range(n_hyp)] + [(0.0, R) for R in rotations]
        for yaw, R in hyps:
            T0 = self._box_pose(frame.K, uv, z_med, up_cam, yaw, R)
            T = self.refine(frame, T0, cfg.scales_init, cfg.thresholds_init)
            q, _, _ = self.evaluate(frame, T)
            # the quality alone barely tells a wrong yaw of a part that is a plate with small features: the
            # baseplate turned by 180° scored 0.950 vs 0.955 (its outline is symmetric; only the peg is not).
            # Weight by how well the depth (and colour) confirms its protruding features: right 0.95, turned 0.05.
            score = q * (0.5 + 0.5 * self.feature_fit(frame, T)) if n_hyp > 1 else q
            if best is None or score > best[0]:
                best = (score, T)
        self._polish(frame, best[1])
        return True

    def _box_pose(self, K: np.ndarray, uv: np.ndarray, z_med: float, up_cam: np.ndarray, yaw: float,
                  R_given: np.ndarray | None = None) -> np.ndarray:
        """Table-aligned pose whose bounding-box centre lies on the ray through ``uv``, at the depth where
        the visible surface near the centre would read ``z_med``."""
        z = up_cam / np.linalg.norm(up_cam)
        ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(ref, z)
        x /= np.linalg.norm(x)
        R0 = np.stack([x, np.cross(z, x), z], axis=1)
        c, s = np.cos(yaw), np.sin(yaw)
        R = R0 @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) if R_given is None else R_given
        ray = np.array([(uv[0] - K[0, 2]) / K[0, 0], (uv[1] - K[1, 2]) / K[1, 1], 1.0])
        m = self.model
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = ray * z_med - R @ m.centre
        # depth offset between the centre and the visible surface around it, from the model's surface points
        v = m.nearest_view(T)
        S = m.surface_pts[v] @ R.T + T[:3, 3]
        c_cam = R @ m.centre + T[:3, 3]
        near = np.linalg.norm(S[:, :2] / S[:, 2:3] - c_cam[:2] / c_cam[2], axis=1) < 0.5 * m.radius / c_cam[2]
        dz = c_cam[2] - (np.median(S[near, 2]) if near.any() else S[:, 2].min())
        T[:3, 3] = ray * (z_med + dz) - R @ m.centre
        return T

    def _hist_from_box(self, frame: Frame, box: np.ndarray, z_med: float) -> None:
        h, w = frame.shape
        x1, y1, x2, y2 = np.asarray(box, float)
        cx, cy, bw, bh = (x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1
        vv, uu = np.mgrid[0:h, 0:w]
        core = (np.abs(uu - cx) < 0.3 * bw) & (np.abs(vv - cy) < 0.3 * bh) & (np.abs(frame.depth - z_med) < 0.02)
        box_m = (np.abs(uu - cx) < 0.5 * bw + 1) & (np.abs(vv - cy) < 0.5 * bh + 1)
        ring = (np.abs(uu - cx) < 0.5 * bw + max(6, 0.5 * bw)) & (np.abs(vv - cy) < 0.5 * bh + max(6, 0.5 * bh))
        self.hist.update(frame.cidx[core], frame.cidx[ring & ~box_m], reset=True)

    def _hist_from_pose(self, frame: Frame, T: np.ndarray) -> None:
        m = self.model
        v = m.nearest_view(T)
        S = m.surface_pts[v] @ T[:3, :3].T + T[:3, 3]
        uv = S[:, :2] / S[:, 2:3] * [frame.K[0, 0], frame.K[1, 1]] + frame.K[:2, 2]
        x1, y1 = uv.min(0)
        x2, y2 = uv.max(0)
        self._hist_from_box(frame, np.array([x1, y1, x2, y2]), float(np.median(S[:, 2])))

    # ------------------------------------------------------------------ outputs
    def pixel(self, K: np.ndarray) -> np.ndarray:
        """Pixel (u, v) of the part's bounding-box centre at the current pose (NaN when none)."""
        if self.T is None:
            return np.full(2, np.nan)
        Xc = self.T[:3, :3] @ self.model.centre + self.T[:3, 3]
        return Xc[:2] / Xc[2] * [K[0, 0], K[1, 1]] + K[:2, 2]

    def contour_px(self, K: np.ndarray) -> np.ndarray:
        m = self.model
        v = m.nearest_view(self.T)
        X = m.contour_pts[v] @ self.T[:3, :3].T + self.T[:3, 3]
        return X[:, :2] / X[:, 2:3] * [K[0, 0], K[1, 1]] + K[:2, 2]

