"""The procedure chain (paper Sec. IV-B): per procedure, the goal pose and the object-centric demo trajectory.

    >>> from pipeline.imitation.chain import chain_entry
    >>> e = chain_entry(poses, valid, labels, proc, fps)    # proc: a segmentation Procedure
    >>> e.T_ref_target_goal, e.demo_T, e.demo_Y             # (4, 4), (N,), (N, 7) pq of O+ in O⊥

Everything comes from the tracker's camera-frame poses (representation.npz). Choices, with reasons:
  * O⊥ does not move during its procedure (it rests on the table or is mounted), so its pose is the
    robust mean over the whole interval plus the settle windows: averaging ~100 frames removes most of
    the tracker's noise from every sample of the relative trajectory.
  * Frames where O+ is lost (the hand occludes it) are filled by interpolation (positions linear,
    orientations slerp) between the nearest tracked frames, then the trajectory is smoothed with a
    Savitzky–Golay filter (0.2 s, order 3): the DMP should learn the motion, not the tracker's jitter.
  * The goal T_ref_target is the mean over the rest frames after the falling edge (the part is released
    and still). A part that is seated is coaxial with its reference, so an axis tilt below
    ``SNAP_TILT_DEG`` is tracker error and removed (yaw, lateral offset and height stay as observed);
    a larger tilt is kept as observed and reported.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from pipeline import geometry as G
from pipeline.imitation.segmentation import detect_procedures, pixels_per_metre
from pipeline.product import load_assembly, yaw_period

SETTLE_S = 0.3  # rest window read before the lift and after the release
SMOOTH_S = 0.2
SNAP_TILT_DEG = 5.0
SNAP_LATERAL_M = 0.006  # a part ending this close to an axle's axis was put on it (bore clearance 0.3 mm)
SUPPORT_TOL_M = 0.003  # tracking error allowance when testing whether O+ rests on a part (tracking ~1 mm)


class ChainError(ValueError):
    """A procedure whose parts were not tracked well enough to learn from."""


@dataclass
class ChainEntry:
    target: str
    reference: str
    i_start: int
    i_end: int
    demo_T: np.ndarray  # (N,) s from 0
    demo_Y: np.ndarray  # (N, 7) pq of O+ in O⊥
    T_ref_target_goal: np.ndarray  # (4, 4)
    T_cam_target_rest: np.ndarray  # (4, 4) O+ at rest just before the lift (for the grasp)
    T_cam_ref: np.ndarray  # (4, 4) O⊥ during the procedure
    goal_tilt_deg: float  # axis tilt of the observed goal before snapping
    filled_frames: int  # frames of O+ interpolated inside the interval
    orientation_steadied: bool = False  # the demo's orientations were replaced by a slerp (steady_orientation)
    shape_from: str | None = None  # O+ unseen in its own motion: the path's shape is that procedure's (borrow_shape)


class UnseenMotion(ChainError):
    """O+ was not seen moving in its procedure, but at rest before and after it: a path can be borrowed."""


def mean_pose(Ts: np.ndarray) -> np.ndarray:
    """Robust mean of poses (k, 4, 4): median translation, chordal L2 mean rotation (SVD projection)."""
    Ts = np.asarray(Ts, float)
    M = Ts[:, :3, :3].sum(axis=0)
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return G.make_T(R, np.median(Ts[:, :3, 3], axis=0))


def fill_track(Ts: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Poses (k, 4, 4) with the frames where ``ok`` is False filled from their tracked neighbours."""
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        raise ChainError("part never tracked in the interval")
    k = len(Ts)
    frames = np.arange(k)
    pos = np.stack([np.interp(frames, idx, Ts[idx, c, 3]) for c in range(3)], axis=1)
    q = G.quat_make_continuous(G.R_to_quat(Ts[idx, :3, :3]))
    if len(idx) == 1:
        quats = np.repeat(q, k, axis=0)
    else:  # vectorised slerp between the tracked neighbours of every frame
        nxt = np.clip(np.searchsorted(idx, frames), 1, len(idx) - 1)
        i0, i1 = idx[nxt - 1], idx[nxt]
        s = np.clip((frames - i0) / np.maximum(i1 - i0, 1), 0.0, 1.0)[:, None]
        q0, q1 = q[nxt - 1], q[nxt]
        theta = np.arccos(np.clip(np.sum(q0 * q1, axis=1, keepdims=True), -1.0, 1.0))
        sin = np.sin(theta)
        small = sin < 1e-6
        w0 = np.where(small, 1.0 - s, np.sin((1.0 - s) * theta) / np.where(small, 1.0, sin))
        w1 = np.where(small, s, np.sin(s * theta) / np.where(small, 1.0, sin))
        quats = w0 * q0 + w1 * q1
        quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    out = np.repeat(np.eye(4)[None], k, axis=0)
    out[:, :3, :3] = G.quat_to_R(quats)
    out[:, :3, 3] = pos
    return out


def smooth_pq(Y: np.ndarray, fps: float, window_s: float = SMOOTH_S) -> np.ndarray:
    """Savitzky–Golay smoothing of positions and (sign-continuous) quaternions, renormalised."""
    w = int(round(window_s * fps)) | 1
    if len(Y) < max(w, 5):
        return Y.copy()
    Y = Y.copy()
    Y[:, 3:] = G.quat_make_continuous(Y[:, 3:])
    Y = savgol_filter(Y, w, 3, axis=0, mode="interp")
    Y[:, 3:] /= np.linalg.norm(Y[:, 3:], axis=1, keepdims=True)
    return Y


def snap_coaxial(T: np.ndarray, on_axle: bool = False) -> tuple[np.ndarray, float]:
    """(T with its +Z axis set to the reference's +Z when the tilt is small, tilt in degrees). ``on_axle``: the
    reference is an axle (a shaft; ProductSpec.axles), so a bore on it can only sit on its axis: a lateral offset
    up to SNAP_LATERAL_M is tracker error (seed-0 demo: gear2 read 3.9 mm off shaft2's axis) and is removed."""
    tilt = float(np.degrees(G.axis_tilt(np.eye(3), T[:3, :3])))
    p = T[:3, 3].copy()
    on_it = on_axle and np.linalg.norm(p[:2]) <= SNAP_LATERAL_M  # a bore on an axle cannot tilt either
    if tilt >= SNAP_TILT_DEG and not on_it:
        return T.copy(), tilt
    x = T[:3, 0]
    yaw = math.atan2(x[1], x[0])
    if on_it:
        p[:2] = 0.0
    return G.make_T(G.rot_z(yaw), p), tilt


def one_move_per_part(procs: list, merge_gap_s: float = 2.0) -> list:
    """Each part is moved once in an assembly. A later interval whose O+ was already placed is a disturbance of
    a mounted part, not a procedure: the part being inserted onto it jostles or hides it (its track relocks),
    or the hand brushes it; it is dropped. An interval of the same O+ as the procedure just before, within
    ``merge_gap_s`` once the disturbances between them are dropped, is that procedure going on (gear1, its shaft
    jostled as it lands, gear1 again: merged;
    tests/imitation/test_learn.py::test_same_part_again_after_a_dropped_disturbance_is_one_procedure).
    A disturbance of the O⊥ just before is not merged into the procedure ("the insertion went on"): a procedure is
    O+'s own motion (segmentation.algorithm1._trim), and the O⊥'s jostle after O+ has stopped is the tracker
    re-locking on it (a shaft re-found under the gear that landed on it would keep the gear's interval open 0.8 s
    past its release; tests/imitation/test_learn.py::test_each_part_moves_once_disturbances_dropped); an O+ hidden while
    it is still moving is covered by the segmentation's motion inferred inside losses."""
    out: list = []
    for proc in procs:
        if any(p.target == proc.target for p in out):
            prev = out[-1]
            if proc.target == prev.target and proc.t_start - prev.t_end <= merge_gap_s:
                out[-1] = dataclasses.replace(prev, i_end=proc.i_end, t_end=proc.t_end)
            continue
        out.append(proc)
    return out


def placed_pose(poses: np.ndarray, valid: np.ndarray, labels: list[str], j: int, placed_at: int, until: int,
                win: slice | np.ndarray, s: int) -> np.ndarray | None:
    """T_cam_part of part ``j`` placed on the plate by an earlier procedure (ending at frame ``placed_at``), in
    the frames ``win``: what goes onto it hides it, and its track can drift then (seed 0: shaft2 under gear2 read
    48 mm off; gear1's support shaft1 read 12 mm off as the gear landed). It has not moved on the plate since:
    the consensus (within 3 mm of the median) of its plate-relative pose over all its valid frames from the
    placement (plus a settle window ``s``) to ``until``, composed with the plate's pose in ``win``. None when
    the plate is not a separate part, or too few frames see both."""
    labels = list(labels)
    if "baseplate" not in labels or labels[j] == "baseplate":
        return None
    jb = labels.index("baseplate")
    since = np.arange(min(len(valid), int(placed_at) + s), min(len(valid), int(until) + 1))
    both = since[valid[since, j] & valid[since, jb]]
    plate_ok = valid[win, jb]
    if len(both) < 5 or plate_ok.sum() < 3:
        return None
    rel = G.invert(poses[both, jb]) @ poses[both, j]
    d = np.linalg.norm(rel[:, :3, 3] - np.median(rel[:, :3, 3], axis=0), axis=1)
    return mean_pose(poses[win, jb][plate_ok]) @ mean_pose(rel[d <= 0.003] if (d <= 0.003).sum() >= 3 else rel)


def _nearest_valid(valid: np.ndarray, frames: np.ndarray, i: int, k: int) -> np.ndarray:
    """The (at most) ``k`` of ``frames`` nearest frame ``i`` where ``valid`` (T,) holds."""
    ok = frames[valid[frames]]
    return ok[np.argsort(np.abs(ok - i), kind="stable")[:k]]


def refine_references(procs: list, poses: np.ndarray, valid: np.ndarray, labels: list[str], fps: float,
                      bounds: dict[str, np.ndarray] | None = None, tol_m: float = SUPPORT_TOL_M) -> list:
    """O⊥ checked in 3-D (beyond the paper's step 11, which reads pixel energies only).

    Pixel positions of stacked parts are ambiguous (a gear 2 cm up a shaft can project onto the baseplate's
    centre), and a part lost while being placed has no rest pixel at all. With the tracked poses: O+'s origin
    (its bottom-face centre) at rest after the procedure lies inside the CAD bounding box (grown by ``tol_m``)
    of the part it was put onto — a shaft's foot inside the plate's hole, a gear's bottom on a shaft's
    sleeve. Of several candidates the tightest (smallest box) is the support: a gear's bottom also lies in the
    plate's box (the peg makes it tall) and in the box of a gear below it on the same shaft. No candidate:
    the segmentation's O⊥.
    ``bounds[name]`` (2, 3) is the part's CAD box in its own frame (default: from assets/cad).
    """
    labels = list(labels)
    bounds = bounds if bounds is not None else cad_bounds()
    s = max(1, int(round(SETTLE_S * fps)))
    out: list = []
    for proc in procs:
        jt = labels.index(proc.target)
        # where O+ rests: the median over its last valid second within 2 s of the end — once the hand has withdrawn
        # and the tracker re-locked (gear1 read 9 mm off its shaft in the first 0.3 s as the hand withdrew; a
        # shaft's tracker dragged onto the other shaft was found again on its own seat 0.8 s after the end:
        # test_o_perp_is_read_where_o_plus_rests_once_its_track_has_settled); none that soon: its first valid second
        e = int(proc.i_end)
        later = e + np.flatnonzero(valid[e : e + int(round(2 * fps)), jt])[-int(round(fps)):]
        if not len(later):
            later = e + np.flatnonzero(valid[e:, jt])[: int(round(fps))]
        cands = set()
        if len(later):
            p_t = np.median(poses[later, jt, :3, 3], axis=0)
            # a candidate support is static during this procedure, but O+ landing on it often hides it (a gear
            # around a shaft): read its pose in the valid frames nearest the end, from the start of the
            # procedure to a few settle windows after it
            near = np.arange(max(0, int(proc.i_start) - s), min(len(valid), int(proc.i_end) + 3 * s))
            plate = (_nearest_valid(valid[:, labels.index("baseplate")], near, int(proc.i_end), s)
                     if "baseplate" in labels else near[:0])
            for j, name in enumerate(labels):
                if j == jt or name not in bounds:
                    continue
                ok = _nearest_valid(valid[:, j], near, int(proc.i_end), s)
                T_cand = mean_pose(poses[ok, j]) if len(ok) else None
                # a part placed by an earlier procedure: its consensus pose on the plate (placed_pose), composed
                # with the plate's pose near the end — also when it is hidden all through this procedure (a shaft
                # covered by the gear and the hand from the gear's lift to after its release;
                # tests/imitation/test_learn.py::test_support_placed_earlier_is_read_from_its_consensus_on_the_plate)
                placed = [int(q.i_end) for q in procs if q.target == name and int(q.i_end) <= int(proc.i_start)]
                if placed:
                    win = ok if len(ok) else plate  # hidden: the plate's frames near the end
                    T_placed = placed_pose(poses, valid, labels, j, max(placed), int(proc.i_end), win, 0)
                    T_cand = T_placed if T_placed is not None else T_cand
                if T_cand is None:
                    continue
                x = G.transform_points(G.invert(T_cand), p_t)
                lo, hi = bounds[name]
                if np.all(x >= lo - tol_m) and np.all(x <= hi + tol_m):
                    cands.add(name)
        # the tightest support wins: a gear's bottom lies in the shaft's box, the plate's box (with its peg)
        # and the box of a gear below it on the same shaft; the shaft is the smallest of them
        ref = min(cands, key=lambda c: box_volume(bounds, c)) if cands else proc.reference
        out.append(dataclasses.replace(proc, reference=ref) if ref != proc.reference else proc)
    return out


def resolve_chain(procs: list, poses: np.ndarray, valid: np.ndarray, labels: list[str], fps: float) -> list:
    """The procedure chain from Algorithm 1's intervals: O⊥ checked in 3-D, then each part moved once (a
    disturbance of the procedure's O⊥ merged into it — which needs the 3-D O⊥: by pixels a gear on a shaft can
    read as on the baseplate), then O⊥ checked again at the merged ends (a gear whose first piece ended in the air,
    before it reached its shaft: tests/imitation/test_learn.py::test_o_perp_is_checked_again_at_the_merged_end)."""
    bounds = cad_bounds()
    merged = one_move_per_part(refine_references(procs, poses, valid, labels, fps, bounds))
    again = refine_references(merged, poses, valid, labels, fps, bounds)
    # at a merged end the support may be hidden (a gear around it): of the two answers keep the tighter support,
    # the same rule refine_references applies among candidates
    chain = [b if box_volume(bounds, b.reference) <= box_volume(bounds, a.reference) else a
             for a, b in zip(merged, again)]
    # then the ends of insertions the hole hid (hidden_insertion_end), each up to the next procedure's start
    starts = sorted(int(p.i_start) for p in chain)
    out = []
    for p in chain:
        until = next((a for a in starts if a > int(p.i_start)), len(valid))
        e = hidden_insertion_end(p, poses, valid, labels, fps, until)
        out.append(dataclasses.replace(p, i_end=e, t_end=e / fps) if e != int(p.i_end) else p)
    return out


# A hole hides what goes into it: the tracker sees a shaft's bottom stop at the plate's top (its model is the whole
# shaft, the plate in front of its lower part is not), 10 mm above the seat, while the hand pushes it home.
RIM_MIN_M = 0.003  # a rim this high above the seat around O+'s footprint hides the end of its insertion
RIM_RING_M = 0.003  # how far beyond O+'s radius that rim is looked for in O⊥'s CAD
MIN_APPROACH_M_S = 0.005  # slower than this towards the seat as the track stopped: no evidence it went on
# A hand comes to rest smoothly (minimum jerk): with d to go at speed v the time left is 2 d / v if it slowed evenly,
# 3 d / v over the stroke's last tenth; 2.2 a third of the stroke from home (a 35 mm insertion's last 10 mm), and the
# speed read over the 0.1 s before is a little higher than at that point
SMOOTH_STOP = 2.5


@functools.lru_cache(maxsize=32)
def rim_height(target: str, reference: str) -> float:
    """Height (m) above ``target``'s CAD seat on ``reference`` of the reference's surface just around the target's
    footprint: the depth of the hole it goes into (a shaft: 10 mm of plate; a gear onto a shaft: 0)."""
    import trimesh

    spec = load_assembly()
    if target not in spec.parts or reference not in spec.parts:
        return 0.0
    T = G.invert(spec.T_base_part_mounted(target)) @ spec.T_base_part_mounted(reference)
    v_ref = G.transform_points(T, np.asarray(trimesh.load(spec.parts[reference].mesh, force="mesh").vertices))
    v_tgt = np.asarray(trimesh.load(spec.parts[target].mesh, force="mesh").vertices)
    r = float(np.linalg.norm(v_tgt[:, :2], axis=1).max())
    d = np.linalg.norm(v_ref[:, :2], axis=1)
    ring = (d >= r) & (d <= r + RIM_RING_M)
    return max(0.0, float(v_ref[ring, 2].max())) if ring.any() else 0.0


def hidden_insertion_end(proc, poses: np.ndarray, valid: np.ndarray, labels: list[str], fps: float,
                         until: int) -> int:
    """The end of ``proc`` when O+'s track stopped at the mouth of the hole it goes into: on O⊥'s axis (within
    ``SNAP_LATERAL_M``), above its CAD seat by at least ``RIM_MIN_M`` and at most the rim's height (rim_height) plus
    that, and coming down as it stopped. The part went on out of sight (a shaft's track stops at the plate's top
    while the hand pushes it the last 10 mm home in 0.1-0.8 s); at the speed v it came down with, coming smoothly
    to rest at the seat, that takes τ = SMOOTH_STOP d / v after the track stopped. The end moves there, but not
    past ``until`` (the next
    procedure's start) nor past the first frame O+ is seen within RIM_MIN_M of its seat
    (tests/imitation/test_learn.py::test_a_shaft_whose_track_stops_at_its_hole_ends_when_pushed_home)."""
    labels = list(labels)
    b = int(proc.i_end)
    rim = rim_height(proc.target, proc.reference)
    if rim < RIM_MIN_M or proc.reference not in labels:
        return b
    jt, jr = labels.index(proc.target), labels.index(proc.reference)
    s = max(1, int(round(SETTLE_S * fps)))
    win = np.arange(max(0, int(proc.i_start) - s), min(len(valid), b + 3 * s))
    ref_ok = win[valid[win, jr]]
    if len(ref_ok) < 3:
        return b
    spec = load_assembly()
    T_cam_seat = (mean_pose(poses[ref_ok, jr]) @ G.invert(spec.T_base_part_mounted(proc.reference))
                  @ spec.T_base_part_mounted(proc.target))
    before = np.arange(max(0, b - int(round(fps))), b)
    before = before[valid[before, jt]]
    if len(before) < 4 or before[-1] < b - s:
        return b
    x = G.transform_points(G.invert(T_cam_seat), poses[before, jt, :3, 3])
    d = float(np.median(x[-3:, 2]))
    if not (RIM_MIN_M <= d <= rim + RIM_MIN_M) or np.linalg.norm(np.median(x[-3:, :2], axis=0)) > SNAP_LATERAL_M:
        return b
    # where the track stopped: the first frame after the last one more than a millimetre above where it stays; the
    # speed it came down with: over the last 0.1 s or more before that (the hand hides the part on and off there:
    # from the last frame seen before such a gap)
    above = np.flatnonzero(x[:, 2] > d + 0.001)
    if not len(above):
        return b
    k = min(int(above[-1]) + 1, len(before) - 1)
    k0 = max(0, int(np.searchsorted(before, before[k] - max(1, round(0.1 * fps)), side="right")) - 1)
    dt = (before[k] - before[k0]) / fps
    v = (x[k0, 2] - x[k, 2]) / dt if dt > 0 else 0.0
    if v < MIN_APPROACH_M_S:
        return b
    end = min(int(round(before[k] + SMOOTH_STOP * d / v * fps)), int(until))
    after = np.arange(b, min(end, len(valid)))
    after = after[valid[after, jt]]
    if len(after):
        home = G.transform_points(G.invert(T_cam_seat), poses[after, jt, :3, 3])[:, 2] < RIM_MIN_M
        if home.any():
            end = min(end, int(after[np.argmax(home)]) + 1)
    return max(b, end)


def procedure_chain(rep, fps: float, config=None, K=None) -> tuple:
    """(Segmentation, chain) of a Representation: Algorithm 1 on the pixel tracks (with the in-hand predictions,
    Representation.motion), then :func:`resolve_chain` on the measured poses. What ``learn`` runs and what
    ``bench segmentation`` scores. ``K``: the camera's intrinsics (3, 3); the segmentation's metric distances are
    turned into its pixels at the parts' depth (None: the default camera's scale). Raises SegmentationError."""
    labels = [str(x) for x in rep.labels]
    motion_px, _, known = rep.motion()
    scale = None if K is None else pixels_per_metre(rep.poses, rep.valid, np.asarray(K, float))
    # the in-hand prediction is where the motion is known but not measured (Representation.carried, not recomputed)
    seg = detect_procedures(motion_px, known, labels, fps, config, predicted=known & ~rep.valid, px_per_m=scale)
    return seg, resolve_chain(seg.procedures, rep.poses, rep.valid, labels, fps)


def box_volume(bounds: dict[str, np.ndarray], name: str) -> float:
    """Volume (m³) of a part's CAD box (the support rule's measure of tightness); inf when unknown."""
    return float(np.prod(bounds[name][1] - bounds[name][0])) if name in bounds else np.inf


@functools.lru_cache(maxsize=1)
def cad_bounds() -> dict[str, np.ndarray]:
    """CAD bounding box (2, 3) of every part in its own frame (metres), from the meshes in assets/cad (cached:
    treat as read-only)."""
    import trimesh

    return {n: np.asarray(trimesh.load(p.mesh, force="mesh").bounds, float) for n, p in load_assembly().parts.items()}


def _own_yaw(R_from: np.ndarray, R_to: np.ndarray) -> float:
    """Angle about the part's own +Z that best turns R_from towards R_to (the z-component of R_fromᵀ R_to)."""
    M = R_from.T @ R_to
    return math.atan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1])


def _nearest_equivalent(T: np.ndarray, R_near: np.ndarray, period: float) -> np.ndarray:
    """T turned about its own +Z by a multiple of ``period`` (any angle if 0; none if 2π) to be nearest R_near."""
    if period >= 2 * math.pi - 1e-9:
        return T
    phi = _own_yaw(T[:3, :3], R_near)
    turn = phi if period == 0 else period * round(phi / period)
    return T @ G.make_T(G.rot_z(turn), np.zeros(3))


MAX_CARRY_TURN_DEG = 10.0  # a person carries a part onto its mate without turning it more than this off the way


def steady_orientation(Y: np.ndarray, max_dev_deg: float = MAX_CARRY_TURN_DEG,
                       q_end: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
    """(Y, replaced): the demo trajectory (n, 7) with its orientations replaced by the slerp from the first to
    the last one (or ``q_end``, the measured goal's), in step with the distance travelled, when any of them
    strays more than ``max_dev_deg`` from that slerp. The part is mostly hidden in the hand then, and its
    orientation estimate swings (seed-0 demo: shafts 28-35°, gear3 120° within a procedure) while the person
    (pipeline/sim/demonstrator.py: tilt ≤ 3°) barely turned it; a DMP would make the robot act them out."""
    q = Y[:, 3:]
    q_end = q[-1] if q_end is None else np.asarray(q_end, float) * (1.0 if np.dot(q_end, q[-1]) >= 0 else -1.0)
    d = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(Y[:, :3], axis=0), axis=1))]
    s = d / d[-1] if d[-1] > 1e-9 else np.linspace(0.0, 1.0, len(Y))
    ref = G.slerp(q[0], q_end, s)
    dev = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(ref * q, axis=1)), 0.0, 1.0)))
    if dev.max() <= max_dev_deg:
        return Y, False
    out = Y.copy()
    out[:, 3:] = ref
    return out, True


def _snapped_goal(T_goal_obs: np.ndarray, R_near: np.ndarray, proc) -> tuple[np.ndarray, float]:
    """The observed goal turned about the part's axis to the symmetric equivalent nearest ``R_near`` (where the path
    arrives), then snapped coaxial (snap_coaxial); (T_goal, observed tilt in degrees)."""
    T_goal_obs = _nearest_equivalent(T_goal_obs, R_near, yaw_period(proc.target))
    return snap_coaxial(T_goal_obs, on_axle=proc.reference in load_assembly().axles)


def borrow_shape(Y_shape: np.ndarray, y0: np.ndarray, y1: np.ndarray, n: int) -> np.ndarray:
    """A path (n, 7) pq from ``y0`` to ``y1`` with the shape of another procedure's path ``Y_shape`` (its own
    reference frame, whose +z is up like ours: every O⊥ stands on the table). The shape is how that path left the
    straight line between its ends (the lift over the other parts, the descent onto the seat), resampled to n
    frames at the same phase; the orientation turns from y0's to y1's along that path's progress (its distance
    covered). Used where a person carried a part with every fingertip hidden (learn: the skill says so)."""
    Y_shape = np.asarray(Y_shape, float)
    m = len(Y_shape)
    p = Y_shape[:, :3]
    u = np.linspace(0.0, 1.0, m)
    seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    prog = seg / seg[-1] if seg[-1] > 0 else u  # starts and ends at rest, as the path does
    dev = p - (p[0] + prog[:, None] * (p[-1] - p[0]))
    t = np.linspace(0.0, 1.0, n)
    dev_n = np.stack([np.interp(t, u, dev[:, k]) for k in range(3)], axis=1)
    s = np.interp(t, u, prog)
    pos = np.asarray(y0[:3], float) + s[:, None] * (np.asarray(y1[:3], float) - y0[:3]) + dev_n
    quat = G.slerp(np.asarray(y0[3:], float), np.asarray(y1[3:], float), s)
    return np.concatenate([pos, quat], axis=1)


def unwrap_symmetry(Ts: np.ndarray, period: float) -> np.ndarray:
    """A pose track (T, 4, 4) of a symmetric part made continuous about its own axis: the tracker may report
    any of the equivalent poses (a gear's turn by whole tooth pitches, a shaft's any turn), and switches
    between them; a DMP would learn those jumps as motion (seed-0 demo: shafts turned 178°, gear3 179° within
    a procedure, and the gripper had to follow: IK failed in transport). Each pose becomes the equivalent
    nearest the previous one; a shaft's own turn is frozen at the first frame's."""
    out = np.array(Ts, float, copy=True)
    for k in range(1, len(out)):
        out[k] = _nearest_equivalent(out[k], out[k - 1][:3, :3], period)
    return out


def chain_entry(poses: np.ndarray, valid: np.ndarray, labels: list[str], proc, fps: float,
                motion: tuple[np.ndarray, np.ndarray] | None = None, ref_placed_at: int | None = None,
                shape: ChainEntry | None = None) -> ChainEntry:
    """Goal and object-centric trajectory for one segmented procedure (``proc``: target, reference, i_start,
    i_end); poses (T, n, 4, 4) camera-from-part, valid (T, n). ``motion`` (poses, known): the same with the
    predictions of a part hidden in the hand filled in (Representation.motion); used for O+'s trajectory
    during the procedure only — the goal and O⊥ come from measurements. O+ seen in less than 30 % of its
    procedure: UnseenMotion if it was seen at rest before and after (then ``shape``, a seen procedure's entry of
    the same demo, gives the path its shape: borrow_shape), else ChainError."""
    labels = list(labels)
    jt, jr = labels.index(proc.target), labels.index(proc.reference)
    n_frames = len(valid)
    a, b = int(proc.i_start), int(min(proc.i_end, n_frames - 1))
    s = max(1, int(round(SETTLE_S * fps)))
    win = slice(max(0, a - s), min(n_frames, b + s))
    ref_ok = valid[win, jr]
    # a reference placed earlier in this demo (``ref_placed_at``: the end of its own procedure): its consensus pose
    # on the plate since then (placed_pose; seed 0: shaft2 under gear2 read 48 mm off, and gear3's goal with it).
    # It also stands in for a reference hidden through this whole procedure: a thin shaft seen from 1.3 m shows
    # about 100 px, fewer behind the hand that brings the gear, and the tracker may not hold it there
    # (test_a_seated_reference_hidden_through_the_procedure_is_taken_from_where_it_was_placed).
    T_placed = None if ref_placed_at is None else placed_pose(poses, valid, labels, jr, ref_placed_at, b, win, s)
    if T_placed is None and ref_ok.sum() < 3:
        raise ChainError(f"{proc.reference} (O⊥ of {proc.target}) tracked in only {int(ref_ok.sum())} frames")
    T_cam_ref = T_placed if T_placed is not None else mean_pose(poses[win, jr][ref_ok])
    # An axle stands in its hole with 0.2 mm of play: its axis is the baseplate's +Z. The tracker's estimate of a
    # thin shaft's axis can be off by 20° (seed 0, shaft2 under gear2), which would tilt the whole demo in its
    # frame (gear2's start read 85 mm below the plate); take the axis from the plate when the plate is seen.
    if proc.reference in load_assembly().axles and "baseplate" in labels:
        jb = labels.index("baseplate")
        plate_ok = valid[win, jb]
        if plate_ok.sum() >= 3:
            z = mean_pose(poses[win, jb][plate_ok])[:3, 2]
            T_cam_ref = G.make_T(G.align_axis(T_cam_ref[:3, :3], z), T_cam_ref[:3, 3])
    T_ref_cam = G.invert(T_cam_ref)

    # The rising edge is where the energy crosses the threshold, when O+ already moves; a DMP starts at rest,
    # so the demo trajectory starts one settle window earlier, while the hand closes on the resting part.
    a0 = max(0, a - s)
    traj_poses, traj_known = motion if motion is not None else (poses, valid)
    seg_ok = traj_known[a0 : b + 1, jt]
    if seg_ok.sum() < 0.3 * (b + 1 - a0):
        msg = f"{proc.target} tracked in only {int(seg_ok.sum())} of {b + 1 - a0} frames of its procedure"
        ok_before, later = valid[: a + 1, jt], b + np.flatnonzero(valid[b:, jt])[:s]
        if shape is None or not ok_before.any() or len(later) < 2:
            raise (UnseenMotion if ok_before.any() and len(later) >= 2 else ChainError)(msg)
        # seen at rest before and after, hidden in between (in the hand, with no fingertip seen): the path's shape
        # is borrowed from a procedure of the same demo that was seen (borrow_shape)
        last = np.flatnonzero(ok_before)[-min(s, int(ok_before.sum())):]
        T_rest = mean_pose(poses[last, jt])
        T_goal, tilt = _snapped_goal(T_ref_cam @ mean_pose(poses[later, jt]), (T_ref_cam @ T_rest)[:3, :3], proc)
        Y = borrow_shape(shape.demo_Y, G.T_to_pq(T_ref_cam @ T_rest), G.T_to_pq(T_goal), b + 1 - a0)
        return ChainEntry(target=proc.target, reference=proc.reference, i_start=a, i_end=b,
                          demo_T=np.arange(len(Y)) / fps, demo_Y=Y, T_ref_target_goal=T_goal, T_cam_target_rest=T_rest,
                          T_cam_ref=T_cam_ref, goal_tilt_deg=tilt, filled_frames=int((~seg_ok).sum()),
                          orientation_steadied=True, shape_from=f"{shape.target}→{shape.reference}")
    Ts = fill_track(traj_poses[a0 : b + 1, jt], seg_ok)
    before = slice(a0, a + 1)
    ok_before = valid[before, jt]
    T_rest = mean_pose(poses[before, jt][ok_before]) if ok_before.any() else Ts[0]
    # Before the rising edge O+ is at rest: its samples there are pure tracker noise, whose second derivative
    # would become a large spurious forcing at the DMP's start (measured: 9 mm reproduction error vs 1.2 mm).
    Ts[: a - a0] = T_rest
    Ts = unwrap_symmetry(Ts, yaw_period(proc.target))  # from the rest pose on
    Y = G.T_to_pq(T_ref_cam[None] @ Ts)
    Y = smooth_pq(Y, fps)

    # The goal: O+ at rest just after the release. A part lost while being placed (the hand hides it) is read
    # where it is seen again, resting where it was put (the first frames it is tracked after the release).
    later = b + np.flatnonzero(valid[b:, jt])[:s]
    T_goal_obs = (T_ref_cam @ mean_pose(poses[later, jt])) if len(later) >= 2 else G.pq_to_T(Y[-1])
    T_goal, tilt = _snapped_goal(T_goal_obs, G.pq_to_T(Y[-1])[:3, :3], proc)
    # orientations between the measured rest (start) and the measured goal (end); the hidden part's in between
    Y, turned = steady_orientation(Y, q_end=G.R_to_quat(T_goal[:3, :3]))

    return ChainEntry(target=proc.target, reference=proc.reference, i_start=a, i_end=b,
                      demo_T=np.arange(len(Y)) / fps, demo_Y=Y, T_ref_target_goal=T_goal,
                      T_cam_target_rest=T_rest, T_cam_ref=T_cam_ref, goal_tilt_deg=tilt,
                      filled_frames=int((~seg_ok).sum()), orientation_steadied=turned)
