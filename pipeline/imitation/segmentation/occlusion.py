"""Motion of each part, with what the hand hides: the input Algorithm 1, step 2 sums over.

The paper sums Eq. (16) over all parts. On a tracked demo a part is often lost under the hand that moves it, and
a resting part jitters when the hand covers it or is bumped. Per part, this module keeps the runs of energy that
are real motions (seen for >= t̂ and displacing the part), rejects bumps and occlusion jitter, and infers the motion
inside losses: a motion seen from a loss's end began inside it, and a part re-found at rest far from where it was
lost moved while hidden (:func:`_hidden_moves`). The hand's timing (its grasp closing, its release and withdrawal)
bounds when a hidden motion can have begun and ended. (The tests named in the comments are in
tests/imitation/test_segmentation.py.)
"""

from __future__ import annotations

import numpy as np

from pipeline.imitation.segmentation.config import (
    CONTINUATION_FACTOR,
    HIDDEN_MOVE_FACTOR,
    KineticEnergyConfig,
)
from pipeline.imitation.segmentation.energy import EnergyFeatures, _bridge, _energy
from pipeline.intervals import runs as _runs


def _clearance_frames(cfg: KineticEnergyConfig, fps: float) -> int:
    """Frames from the release to the part seen again as the hand withdraws (``hand_clearance_s``): the latest a
    motion hidden by the hand can have ended before the part is re-found (_motion_mask, _hidden_moves, _trim)."""
    return int(round(cfg.hand_clearance_s * fps))


def _grasp_frames(cfg: KineticEnergyConfig, fps: float) -> int:
    """Frames from a resting part's loss under the reaching hand to its lift (``hand_grasp_s``): the earliest a
    motion hidden by the hand can have begun (_motion_mask, _hidden_moves, _trim)."""
    return int(round(cfg.hand_grasp_s * fps))


def _onset_frames(d_px: float, v_px_s: float, fps: float, room: int) -> int:
    """Frames a motion seen only from its first known frame (``v_px_s`` fast, ``d_px`` from where the part rested
    before it was lost) has been going on: from rest at constant acceleration, d = ½ a τ² and v = a τ give
    τ = 2 d / v. At most ``room`` (the loss: the part rested where it was last seen); 0 without evidence."""
    if not (np.isfinite(d_px) and d_px > 0 and v_px_s > 0):
        return 0
    return int(min(room, np.ceil(2.0 * d_px / v_px_s * fps)))


def _onset_after_grasp(d_px: float, v_px_s: float, fps: float, loss: int, cfg: KineticEnergyConfig) -> int:
    """:func:`_onset_frames` for a motion seen first as the part is re-found after a ``loss`` frames long: it began
    inside the loss, but not before the fingers closed on the part (``hand_grasp_s`` after the loss began)."""
    return _onset_frames(d_px, v_px_s, fps, max(loss - _grasp_frames(cfg, fps), 1))


def hand_busy(f: EnergyFeatures, kept: np.ndarray, cfg: KineticEnergyConfig, fps: float) -> np.ndarray:
    """(T, n) bool: the frames of each part's kept motion that carried it somewhere — from where it was last seen
    before the run to where it is next seen after it, at least HIDDEN_MOVE_FACTOR × min_displacement_px (2.4 cm),
    or with no rest seen on a side. One hand moves one part, and what another part does shows the hand busy with it
    only then: a resting part that the hand, working beside it, covers and nudges, or that the tracker re-locks a
    centimetre off, moved less (a seated shaft re-found 1.3 cm off under the gear going onto it, creeping back to
    7 mm, while that gear was hidden 8.8 s: test_only_a_part_carried_somewhere_keeps_the_hand_busy)."""
    s = int(round(cfg.settle_s * fps))
    busy = np.zeros_like(kept, dtype=bool)
    for k in range(kept.shape[1]):
        pos = f.position[:, k]
        seen = np.flatnonzero(np.isfinite(pos).all(axis=1))
        for a, b in _runs(kept[:, k]):
            before, after = seen[seen < a][-s:], seen[seen >= b][:s]  # the last and the next frames it was seen
            d = (np.linalg.norm(np.median(pos[after], axis=0) - np.median(pos[before], axis=0))
                 if len(before) and len(after) else np.nan)
            busy[a:b, k] = not d < HIDDEN_MOVE_FACTOR * cfg.min_displacement_px  # NaN (a side unseen): busy
    return busy


def _rest_position(pos: np.ndarray, a: int, b: int) -> np.ndarray:
    """Median known position over frames [a, b) of one part, shape (2,); NaN if none."""
    seg = pos[max(a, 0) : max(b, 0)]
    seg = seg[np.isfinite(seg).all(axis=1)]
    return np.median(seg, axis=0) if len(seg) else np.full(2, np.nan)


def _position_near(pos: np.ndarray, i: int, s: int, after: bool) -> np.ndarray:
    """Rest position just after (or before) frame i, falling back to the other side."""
    first, second = ((i, i + s), (i - s, i)) if after else ((i - s, i), (i, i + s))
    p = _rest_position(pos, *first)
    return p if np.isfinite(p).all() else _rest_position(pos, *second)


def _loss_before(known: np.ndarray, i: int) -> int:
    """First frame of the loss (run of unknown frames) that ends just before frame i; i if frame i-1 is known."""
    seen = np.flatnonzero(known[:i])
    return int(seen[-1]) + 1 if len(seen) else 0


def _loss_after(known: np.ndarray, i: int) -> int:
    """End (exclusive) of the loss that starts at frame i; i if frame i is known."""
    seen = np.flatnonzero(known[i:])
    return i + int(seen[0]) if len(seen) else len(known)


def _still_in_hand(k: int | None, i: int, until: int, others: np.ndarray | None, cfg: KineticEnergyConfig,
                   fps: float) -> bool:
    """Part whose own kept motion ended at frame ``k`` is still held by the hand at frame ``i``: within
    ``continuation_gap_s``, or within ``hold_s`` while no other part is seen moving from ``k`` to ``until``
    (``others`` (T,): another part's kept motion; one hand moves one part). False without an earlier motion."""
    if k is None:
        return False
    return i - k <= cfg.continuation_gap_s * fps or (
        others is not None and i - k <= cfg.hold_s * fps and not others[k:until].any())


def _motion_mask(f: EnergyFeatures, j: int, cfg: KineticEnergyConfig, fps: float, mass: float = 1.0,
                 others: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kept motion runs, rejected runs and energy inferred inside losses of part j, each shape (T,).

    A run of energy above the part's noise floor is a motion only if it is seen for >= t̂ (the paper's assumption 2:
    no procedure is shorter) and displaces the part by >= min_displacement_px. A hand bumping a resting part
    (short) and apparent motion of a part occluded by the hand (long but the part ends where it was) fail the
    test, so they never become a procedure nor add to an O+ / O⊥ energy.
    A kept run that begins as the part re-appears from a loss (the hand closing on it hides it at the lift: a gear
    re-found 0.33 s after its lift, already moving at 14 cm/s) started inside the loss: the run is extended
    back by τ = 2 d / v (:func:`_onset_frames`) with the energy ramping up as (k/τ)², and symmetrically a run that
    ends as the part is lost while still moving and re-appears at rest elsewhere (``infer_in_losses``).
    A part seen at rest, lost, and re-found at rest far from there (HIDDEN_MOVE_FACTOR) moved while hidden with no
    motion seen at all (a shaft paused above its hole, pushed in under the hand and re-found seated 3 cm lower:
    test_a_part_moved_only_while_hidden_makes_its_procedure_end_there): the loss up to the hand's clearance before
    it is seen again is a motion run of its own, at the energy of the slowest motion that covers that distance in
    that time (:func:`_hidden_moves`).
    """
    above = f.known[:, j] & (f.energy[:, j] > f.noise_floor[j])
    above = _bridge(above, int(round(cfg.min_pause_s * fps)), also=~f.known[:, j])  # a loss does not end a run
    keep, reject = np.zeros_like(above), np.zeros_like(above)
    s = int(round(cfg.settle_s * fps))
    fill = np.zeros(len(above))
    known, pos, speed = f.known[:, j], f.position[:, j], np.linalg.norm(f.velocity[:, j], axis=1)
    last_end, last_left = None, np.full(2, np.nan)  # end of the last kept run, where it left the part
    for a, b in _runs(above):
        p_start, p_end = _position_near(pos, a, s, False), _position_near(pos, b, s, True)
        p_left = p_end  # where the run leaves the part: where it is re-found at rest if it was lost moving
        k_in = k_out = 0  # frames of motion inferred inside the loss before / after the run
        hidden_s = 0.0  # … where the part moved far while hidden: evidence of motion (HIDDEN_MOVE_FACTOR)
        if cfg.infer_in_losses and (l0 := _loss_before(known, a)) < a:  # seen first already moving
            rest = _rest_position(pos, l0 - s, l0)
            d = float(np.linalg.norm(pos[a] - rest))
            k_in = _onset_after_grasp(d, speed[a], fps, a - l0, cfg)
            if k_in and d >= HIDDEN_MOVE_FACTOR * cfg.min_displacement_px:
                p_start, hidden_s = rest, hidden_s + k_in / fps
        if cfg.infer_in_losses and (l1 := _loss_after(known, b)) > b and l1 < len(known):  # lost while moving
            rest = _rest_position(pos, l1, l1 + s)
            d = float(np.linalg.norm(rest - pos[b - 1]))
            k_out = _onset_frames(d, speed[b - 1], fps, l1 - b)
            if k_out:
                p_left = rest
            if k_out and d >= HIDDEN_MOVE_FACTOR * cfg.min_displacement_px:
                if l1 - b <= cfg.max_hidden_motion_s * fps:
                    # re-found at rest far from where it was lost: the hand moved it while hiding it, and let go
                    # no later than hand_clearance_s before it is seen again (the bound _trim uses too). τ = 2d/v
                    # alone rests on the speed in the last frame before the loss, an SG derivative at a loss's
                    # edge: for a shaft pushed into its hole under the hand and hidden 3.5 s, 1.6 mm more at the
                    # edge gives τ = 0.4 s instead of 3 s, and its procedure would end 2.5 s early
                    # (test_a_part_lost_mid_motion_and_re_found_far_away_at_rest_moved_until_the_hands_clearance)
                    k_out = max(k_out, l1 - _clearance_frames(cfg, fps) - b)
                p_end, hidden_s = rest, hidden_s + k_out / fps
        disp = np.linalg.norm(p_end - p_start)
        moved = not np.isfinite(disp) or disp >= cfg.min_displacement_px  # unseen on a side: no evidence of a bump
        # … or carried far and back: a person who lifts a part and puts it down again where it stood before grasping
        # it anew carries it lift_away_m or more (seen in the image) for a net few millimetres; a bump strays a few
        # millimetres, the track of a part covered by the hand up to ~3 cm (a shaft while a gear is put onto it)
        # (test_a_part_put_down_and_grasped_again_is_one_procedure)
        seen = known[a:b]
        if not moved and seen.any() and np.isfinite(p_start).all():
            away = np.linalg.norm(pos[a:b][seen] - p_start, axis=1).max()
            moved = bool(away >= cfg.lift_away_m * cfg.px_per_m)
        # a loss inside the run is no evidence of motion; one the part left displaced is (a gear hidden by the hand
        # from its lift to above its shaft, seen moving for 0.2-0.3 s there: a run shorter than t̂, kept;
        # test_part_hidden_for_most_of_its_motion_still_makes_its_procedure)
        seen_s = f.known[a:b, j].sum() / fps + hidden_s
        ok = seen_s >= cfg.t_hat_s and moved
        # shorter than t̂ but far (CONTINUATION_FACTOR) soon after a motion of the same part: the same procedure going
        # on after a pause — t̂ bounds procedures, not their pieces (a shaft paused 1.5 s above its hole, then
        # pushed in 2-3 cm in 0.5 s, mostly under the hand, seen moving 0.37 s:
        # test_a_short_far_motion_soon_after_the_parts_own_motion_continues_its_procedure). Far from where that
        # motion left it, not only from where this run began: a slow push under the hand is seen as steps, a held
        # track and a jump (a shaft pushed 1.7 cm into its hole in four runs of 5-14 mm:
        # test_a_push_seen_as_short_steps_continues_the_procedure_as_a_whole), and a run lost while moving leaves
        # the part where it is re-found (a gear seen lowered 1.4 cm onto its shaft, then hidden by the hand and
        # re-found 1.4 cm lower still:
        # test_a_short_motion_lost_while_moving_continues_the_procedure_to_where_the_part_is_re_found)
        # … or later, up to hold_s, while no other part is seen moving (``others`` (T,): another part's kept motion):
        # the hand still holds this part, however long it holds it still (a person waiting above the hole)
        if not ok and _still_in_hand(last_end, a, b, others, cfg, fps):
            far = CONTINUATION_FACTOR * cfg.min_displacement_px
            ok = bool(disp >= far or np.linalg.norm(p_left - last_left) >= far)
        if ok:
            last_end, last_left = b, p_left
        (keep if ok else reject)[a:b] = True
        if not (ok and cfg.infer_in_losses):
            continue
        # a loss inside the run (bridged above): the part went on moving while hidden, at an unknown speed. Its
        # energy there is unknown, not zero: the floor keeps W̄ > 0, so the run stays one interval. With zeros,
        # the frame the part is re-found in (a gear hidden by the hand for the last 3 s of its way onto its shaft)
        # is a 1-frame interval, and Algorithm 1 raises Ŵ until the slow insertions of every procedure are cut off
        # (test_a_loss_inside_a_motion_counts_as_motion_only_as_long_as_a_procedure_lasts pins both branches).
        for p, q in _runs(~known[a:b]):  # … but a part hidden for longer than a procedure lasts is not moving
            if q - p <= cfg.max_hidden_motion_s * fps:  # all that time (a shaft covered for 23 s in its hole)
                fill[a + p : a + q] = f.noise_floor[j]
        fill[a - k_in : a] = f.energy[a, j] * (np.arange(1, k_in + 1) / (k_in + 1)) ** 2  # the onset ramp
        keep[a - k_in : a] = True
        fill[b : b + k_out] = f.energy[b - 1, j] * (np.arange(k_out, 0, -1) / (k_out + 1)) ** 2
        keep[b : b + k_out] = True
    if cfg.infer_in_losses:
        for a, b, e in _hidden_moves(f, j, keep, cfg, fps, mass, others):
            keep[a:b], fill[a:b] = True, e
    return keep, reject, fill


def _hidden_moves(f: EnergyFeatures, j: int, keep: np.ndarray, cfg: KineticEnergyConfig, fps: float,
                  mass: float, others: np.ndarray | None = None) -> list[tuple[int, int, float]]:
    """(start, end, energy) of motions of part j that happened inside a loss: the part rested before it (no kept
    run ends where the loss begins; a kept run where it is re-found may reach back into the loss, not over all of
    it), and is re-found >= HIDDEN_MOVE_FACTOR × min_displacement_px from where it was lost — farther than the
    tracker's re-initialisation bias. The motion starts ``hand_grasp_s`` after it is lost (the hand closed on it or
    pushed it) and ends ``hand_clearance_s`` before it is seen again (the hand let go, then withdrew; a loss too
    short for both holds no move: the tracker re-initialised a covered part 27 cm off for a moment,
    test_a_loss_too_short_for_the_hand_to_move_the_part_holds_no_hidden_move), at the constant speed that covers the
    distance in that time (for the "power" form, no speed is known: the noise floor). A loss longer than
    ``max_hidden_motion_s`` is no evidence of when the part moved, unless no other part is seen moving during it
    (``others`` (T,): another part carried somewhere, ``hand_busy``): one hand moves one part, so it was this one
    (a slow person's gear lost as the hand closed on it and re-found seated 9.9 s later, nothing else moving:
    without it no procedure at all; test_a_part_hidden_longer_than_a_procedure_while_nothing_else_moves_moved_then).
    Glimpses — the part seen for less than t̂ between two losses — are part of the loss: no rest is read from
    them (a gear lowered 3.5 cm onto its seat under the hand and glimpsed for 0.27 s and 0.1 s on the way down: no
    single loss moved it 2.4 cm, and its procedure would end 2.2 s early;
    test_glimpses_of_a_part_moved_under_the_hand_do_not_split_its_hidden_motion)."""
    known, pos, s = f.known[:, j], f.position[:, j], int(round(cfg.settle_s * fps))
    clear = _clearance_frames(cfg, fps)
    lost = ~known
    for a, b in _runs(known):
        if a > 0 and b < len(known) and b - a < cfg.t_hat_s * fps:
            lost[a:b] = True
    out = []
    for l0, l1 in _runs(lost):
        alone = others is not None and not others[l0:l1].any()
        if l0 == 0 or l1 >= len(known) or keep[l0 - 1] or ((l1 - l0) > cfg.max_hidden_motion_s * fps and not alone):
            continue
        if keep[l1] and keep[l0:l1].all():  # seen moving as it is re-found, inferred back over the whole loss
            continue
        # … still in the hand as it is lost (its own motion ended soon before, or it was held still since with
        # nothing else moving, as _motion_mask's continuation): a shorter shift is its procedure going on, as a seen
        # one would be (CONTINUATION_FACTOR), and no grasp comes first (a shaft held above its hole, pushed 3.5 cm
        # in under the hand and re-found 2.3 cm lower, the tracker holding it high:
        # test_a_held_part_pushed_in_under_the_hand_moved_inside_the_loss)
        ended = np.flatnonzero(keep[:l0])
        held = _still_in_hand(int(ended[-1]) + 1 if len(ended) else None, l0, l1, others, cfg, fps)
        d = float(np.linalg.norm(_rest_position(pos, l1, l1 + s) - _rest_position(pos, l0 - s, l0)))
        if not d >= (CONTINUATION_FACTOR if held else HIDDEN_MOVE_FACTOR) * cfg.min_displacement_px:
            continue
        start, end = l0 + (0 if held else _grasp_frames(cfg, fps)), l1 - clear
        if end <= start:  # no time for the hand to close on it, move it and withdraw: a re-initialisation elsewhere
            continue
        v = np.array([[d / ((end - start) / fps), 0.0]])
        e = float(_energy(v, np.zeros_like(v), mass, cfg, fps)[0])  # ("power": 0 without an acceleration)
        out.append((start, end, max(e, float(f.noise_floor[j]))))
    return out
