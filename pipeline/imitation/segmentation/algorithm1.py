"""Algorithm 1 of the reference paper: procedure changepoints with O+ and O⊥ from pixel trajectories.

    .venv/bin/python -c "import numpy as np; from pipeline.imitation.segmentation import detect_procedures; \
r = np.load('runs/d0/repr/representation.npz'); \
print(detect_procedures(r['pixels'], r['valid'], list(r['labels']), fps=30).procedures)"

Data flow (one column per part until the sum)::

    pixels (T, n, 2), valid (T, n)
      │ fill gaps <= max_gap_s; split at longer losses          (no derivative across a loss)
      │ median → Savitzky–Golay derivative, per known run       → velocity (T, n, 2)
      │ Eq. (16) per part (step 1; energy.py)                   → energy_raw_per_part (T, n)
      │ noise floor per part (tracker noise × filter gain)      → noise_floor (n,)
      │ motion runs per part; drop bumps, jitter (occlusion.py) → energy_per_part, moving (T, n)
      │ Σ parts of energy while moving (step 2)                 → energy_total (T,)
      │ threshold raised step by step (steps 3–9)               → intervals [i_start, i_end)
      │ O+ (step 10); edges cut to O+'s own motion (_trim)      → intervals of O+
      └ O⊥ (step 11 or energy + proximity; reference.py)        → Segmentation

Intervals are half-open frame ranges: ``i_end`` is the first frame at rest after the falling edge, which is
where the goal pose is read; ``t = i / fps``. Energies are in (mass unit) · px² / s². (The tests named in the
comments are in tests/imitation/test_segmentation.py.)
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from pipeline.imitation.segmentation.config import CONTINUATION_FACTOR, KineticEnergyConfig
from pipeline.imitation.segmentation.energy import EnergyFeatures, _bridge, _filter_half_frames, energy_features
from pipeline.imitation.segmentation.occlusion import (
    _clearance_frames,
    _loss_after,
    _motion_mask,
    _onset_after_grasp,
    _onset_frames,
    _position_near,
    _rest_position,
    hand_busy,
)
from pipeline.imitation.segmentation.reference import _choose_reference
from pipeline.imitation.segmentation.result import Procedure, Segmentation, SegmentationError
from pipeline.intervals import runs as _runs

log = logging.getLogger(__name__)


def _find_changepoints(w_total: np.ndarray, threshold: float, pause: int) -> list[tuple[int, int]]:
    """Algorithm 1, step 5: binarise W̄ > Ŵ; rising edges start, falling edges end a procedure. Idle gaps
    shorter than ``pause`` frames are a slow phase inside one procedure (a re-grasp, a velocity minimum), not rest."""
    return _runs(_bridge(w_total > threshold, pause))


def _assign_targets(ivs: list[tuple[int, int]], e_moving: np.ndarray, merge: bool,
                    observed: np.ndarray | None = None) -> list[tuple[int, int, int]]:
    """Algorithm 1, step 10: O+ = argmax of accumulated (moving) energy; optionally merge consecutive intervals
    with the same O+ (one procedure cut by a pause or a tracking loss: the chain moves each part once).

    ``observed`` (T, n): frames where a part's pixel was measured or followed in the hand. The energy counted for
    O+ is the one of those frames when any part has some: a motion inferred inside a loss (a part re-found far
    from where it was lost, occlusion._hidden_moves) is no evidence of which part the hand moved while another
    part is seen moving then — one hand moves one part. (A gear seated beside the next gear's shaft, hidden by the
    hand bringing that gear and re-locked 19 cm away on a distractor, would take that gear's interval as its own:
    test_a_part_re_found_far_away_while_another_is_seen_moving_is_not_o_plus.)

    With ``merge``, the chain's assumption is used here too: a part whose procedure is over (a later interval had
    another O+) is placed and does not move again, so it is no O+ candidate; an interval in which only placed
    parts moved is a disturbance (a mounted shaft jostled or re-locked as a gear lands on it), not a procedure:
    it is left out, and the interval after it may go on the procedure before it (a gear going onto its shaft, the
    shaft jostled as it lands, the gear re-found after 3 s under the hand: one procedure;
    test_a_placed_part_is_no_o_plus_again_and_its_jostle_does_not_split_a_procedure). Nor is a placed part's seen
    energy the seen motion that outweighs a hidden part's inferred one (a gear hidden 8.8 s while its seated shaft
    was re-locked beside the hand had no procedure:
    test_a_placed_parts_seen_jitter_does_not_take_a_hidden_parts_interval)."""
    out: list[tuple[int, int, int]] = []
    placed: set[int] = set()
    for a, b in ivs:
        acc = e_moving[a:b].sum(axis=0)
        seen = None if observed is None else (e_moving[a:b] * observed[a:b]).sum(axis=0)
        if merge:  # a placed part is no candidate, and what it is seen doing says nothing of the hand's part
            acc[list(placed)] = 0.0
            if seen is not None:
                seen[list(placed)] = 0.0
        if seen is not None and seen.max(initial=0.0) > 0:
            acc = seen
        if merge and not acc.max(initial=0.0) > 0:
            continue
        tgt = int(np.argmax(acc))
        if merge and out and out[-1][2] == tgt:
            out[-1] = (out[-1][0], b, tgt)
        else:
            if merge and out:
                placed.add(out[-1][2])
            out.append((a, b, tgt))
    return out


def _fallback_threshold(w_total: np.ndarray, e_moving: np.ndarray, cfg: KineticEnergyConfig, fps: float, pause: int,
                        step: float, observed: np.ndarray | None = None) -> tuple[list[tuple[int, int, int]], float]:
    """(intervals of at least t̂, threshold) at the lowest Ŵ with the most such intervals; shorter ones dropped."""
    best: list[tuple[int, int, int]] = []
    best_thr = 0.0
    for k in range(int(np.ceil(1.0 / cfg.threshold_step_fraction))):
        ivs = [(a, b) for a, b in _find_changepoints(w_total, k * step, pause) if (b - a) / fps >= cfg.t_hat_s]
        if not ivs:
            break
        found = _assign_targets(ivs, e_moving, cfg.merge_same_target, observed)
        if len(found) > len(best):
            best, best_thr = found, k * step
    return best, best_thr


def _trim(a: int, b: int, tgt: int, moving: np.ndarray, f: EnergyFeatures, cfg: KineticEnergyConfig,
          fps: float, predicted: np.ndarray | None = None,
          measured: np.ndarray | None = None) -> tuple[int, int, int]:
    """[a, b) cut to O+'s own motion (``trim_to_target``). A procedure is O+'s motion (the ground truth's lift to
    release); what other parts show at its edges is the tracker, not the assembly: a shaft hidden under the gear
    coming down onto it is re-found ~1 cm off and slides back for 0.7 s after the gear has stopped, and Algorithm
    1's sum would keep the interval open 0.8 s past the release
    (test_a_neighbour_sliding_after_o_plus_stopped_does_not_extend_the_procedure).
    Then O+'s own edges: O+ came to rest (energy at its noise floor) within ``settle_radius_px`` of where it rests
    after the procedure, and what its track does after that goes nowhere — the in-hand prediction following the
    opening hand for 0.4 s after the release (test_o_plus_track_wandering_after_it_came_to_rest_is_not_motion), a
    tracker re-locking on it — so the procedure ends at that rest; symmetrically at the start (the hand nudging the
    part before the lift).
    At the end a stretch where O+ was ``predicted`` (followed with the fingertips while hidden in the hand) counts
    as a loss: once the hand has let go, the prediction follows the hand, not the part (a gear predicted ~3 cm off
    its seat, then dragged along by the withdrawing hand until the part is seen again;
    test_prediction_in_the_hand_after_the_release_is_not_the_part)."""
    own = np.flatnonzero(moving[a:b, tgt])
    if not len(own):
        return a, b, tgt
    a, b = a + int(own[0]), a + int(own[-1]) + 1
    if cfg.settle_radius_px <= 0:
        return a, b, tgt
    a0, b0 = a, b
    s, r = int(round(cfg.settle_s * fps)), cfg.settle_radius_px
    known, pos, e, mid = f.known[:, tgt], f.position[:, tgt], f.energy[:, tgt], (a + b) // 2
    speed = np.linalg.norm(f.velocity[:, tgt], axis=1)
    end, start = _position_near(pos, b, s, True), _position_near(pos, a, s, False)
    off_end, off_start = np.linalg.norm(pos - end, axis=1), np.linalg.norm(pos - start, axis=1)  # NaN: unknown
    losses = _runs(~known[a:b])
    hidden = ~known if predicted is None else ~known | predicted[:, tgt]
    if measured is not None:  # a short gap bridged by interpolation is no measurement either: between the prediction
        hidden |= ~measured[:, tgt]  # leaving with the hand and the part re-found it is a fake motion
    ends = _runs(hidden[a:b])  # at the end, a predicted stretch is a loss too
    # re-found "where it then rests": within a tracker re-lock's reach of that rest (a shaft re-found 7 mm above its
    # seat, the tracker converging onto it over 0.2 s; with the settle radius alone the procedure would last until
    # the re-lock had settled, 0.7 s past the release:
    # test_o_plus_re_found_a_re_lock_away_from_its_rest_still_ends_inside_the_loss)
    relock = max(r, CONTINUATION_FACTOR * cfg.min_displacement_px)
    # (after the filters' transient: the median and Savitzky–Golay windows straddle the jump from the in-hand
    # prediction, which followed the withdrawing hand, to the part re-found where it was let go)
    settle = a + (ends[-1][1] if ends else 0) + _filter_half_frames(cfg, fps)
    # … and then at rest: a part re-found still being pushed home (seen moving for longer than a re-lock takes to
    # converge, half of t̂) ends where that seen motion ends (test_a_part_re_found_still_moving_ends_where_seen)
    seen_moving = int(((e > f.noise_floor[tgt]) & known)[min(settle, b):b].sum())
    # … and re-found within that reach: a part seen again farther from its rest than a re-lock converges from was
    # seen being pushed home, however briefly (a hurried person's shaft re-found 23 mm above its seat and pushed
    # home in 0.17 s, ended 0.4 s before it was re-found: test_a_part_re_found_far_from_its_seat_ends_where_seen)
    refound_far = bool(ends) and a + ends[-1][1] < b and bool(off_end[a + ends[-1][1]] > relock)
    if (ends and a + ends[-1][1] < b and not refound_far and np.all(off_end[min(settle, b - 1) : b] <= relock)
            and seen_moving < 0.5 * cfg.t_hat_s * fps):
        # lost while still moving, re-found where it then rests: it came to rest inside the loss. At least
        # τ = 2 d / v after it was last seen moving; and a part hidden by the hand is seen again once the hand has
        # let go and withdrawn, hand_clearance_s after the release (a shaft lost going into its hole, or a gear
        # hidden for the last 3 s onto its shaft, is re-found 0.4-0.45 s after the release;
        # test_o_plus_lost_while_arriving_ends_inside_the_loss)
        l0, l1 = a + ends[-1][0], a + ends[-1][1]
        clear = l1 - _clearance_frames(cfg, fps)
        # followed in the hand, or hidden from the procedure's start (a gear hidden for its whole 5.2 s transport,
        # re-found 3 mm from its seat and re-locked onto it over 0.2 s, which would count as motion and end the
        # procedure 0.7 s late: test_a_part_hidden_for_its_whole_transport_ends_before_its_re_lock): no kinematic
        # estimate
        if l0 == a or (predicted is not None and predicted[l0:l1, tgt].any()):
            b = max(l0, clear)
            # the prediction follows the fingertips: once it leaves the place where the part is re-found the hand has
            # let go, at least the quickest fingers' opening (hand_release_s) before — a slow person's hand clears
            # the part later than hand_clearance_s after the release
            # (test_a_part_let_go_ends_before_the_prediction_leaves_with_the_hand)
            if predicted is not None:
                near = np.flatnonzero(predicted[l0:l1, tgt] & (off_end[l0:l1] <= relock))
                if len(near):
                    b = min(b, max(l0 + 1, l0 + int(near[-1]) + 1 - int(round(cfg.hand_release_s * fps))))
        else:
            b = max(l0 + _onset_frames(float(np.linalg.norm(pos[l1] - pos[l0 - 1])), speed[l0 - 1], fps, l1 - l0),
                    clear)
    else:
        # … after the last frame it was farther than that: a pause on the way is no arrival (a gear held 0.5 s 1.6 cm
        # above its seat before the last descent would end its procedure at that pause, 1.8 s early:
        # test_a_pause_on_the_way_is_not_the_arrival)
        rest = known & (e <= f.noise_floor[tgt]) & (off_end <= relock)
        away = np.flatnonzero(off_end[mid:b] > relock)  # (NaN, unseen: no evidence either way)
        lo = mid + (int(away[-1]) + 1 if len(away) else 0)
        if len(near := np.flatnonzero(rest[lo:b])):
            b = lo + int(near[0])
    if losses and (l1 := a + losses[0][1]) < b and losses[0][0] > 0 and np.all(off_start[a : a + losses[0][0]] <= r):
        l0 = a + losses[0][0]
        a = l1 - _onset_after_grasp(float(np.linalg.norm(pos[l1] - pos[l0 - 1])), speed[l1], fps, l1 - l0, cfg)
    else:
        # … before the first frame it was farther than a re-lock: a part lifted and put down again beside where it
        # stood, then grasped anew, left at that lift (test_a_part_put_down_and_grasped_again_is_one_procedure)
        rest = known & (e <= f.noise_floor[tgt]) & (off_start <= r)
        away = np.flatnonzero(off_start[a:mid] > relock)
        hi = a + int(away[0]) if len(away) else mid
        if len(near := np.flatnonzero(rest[a:hi])):
            a = a + int(near[-1]) + 1
    return (a, b, tgt) if b > a else (a0, b0, tgt)  # (a part seen only inside one loss: no edge evidence)


def pixels_per_metre(poses: np.ndarray, valid: np.ndarray, K: np.ndarray) -> float:
    """Image scale (px per metre, sideways) at the depth the parts were seen at: mean focal length / median depth of
    every valid pose. A camera twice as far, or with half the focal length, shows a part's motion half as many
    pixels; the segmentation's metric distances follow it (tests/imitation/test_segmentation.py pins it)."""
    z = np.asarray(poses)[..., 2, 3][np.asarray(valid, bool)]
    z = z[np.isfinite(z) & (z > 0)]
    if len(z) == 0:
        raise ValueError("pixels_per_metre: no valid pose with a positive depth")
    return float(0.5 * (K[0][0] + K[1][1]) / np.median(z))


def detect_procedures(
    pixels: np.ndarray,
    valid: np.ndarray,
    labels: list[str],
    fps: float,
    config: KineticEnergyConfig | None = None,
    expected_procedures: int | None = None,
    predicted: np.ndarray | None = None,
    px_per_m: float | None = None,
) -> Segmentation:
    """Algorithm 1: procedure intervals with O+ and O⊥ from pixel trajectories.

    ``px_per_m``: the camera's image scale at the parts' depth (:func:`pixels_per_metre`), which turns the config's
    metric distances into pixels; None keeps the config's (the default camera's).

    ``predicted`` (T, n) bool, optional: frames where a part's pixels are not measured but predicted (it was hidden
    in the hand and followed with the fingertips: Representation.carried); they are used as motion, and at a
    procedure's end like a loss (_trim).

    pixels: (T, n, 2) float (u, v) px; valid: (T, n) bool; labels: (n,) part names; fps: frames per second.
    ``expected_procedures`` only turns a different count into a clear SegmentationError (the caller decides).
    """
    cfg = config or KineticEnergyConfig()
    if px_per_m is not None:
        cfg = replace(cfg, px_per_m=float(px_per_m))
    log.debug("kinetic-energy segmentation with %s", cfg)
    labels = [str(x) for x in labels]
    if len(labels) != np.shape(valid)[1] or len(set(labels)) != len(labels):
        raise ValueError(f"labels must be {np.shape(valid)[1]} unique names, got {labels}")
    mass = cfg.mass_vector(labels)
    f = energy_features(pixels, valid, fps, cfg, mass)
    T, n = f.energy.shape
    masks = [_motion_mask(f, j, cfg, fps, float(mass[j])) for j in range(n)]
    # again with what the other parts do: a part's motion goes on after a long hold, and a long loss holds its hidden
    # move, only while the hand is busy with no other part (occlusion.hand_busy: another part carried somewhere)
    busy = hand_busy(f, np.stack([k for k, _, _ in masks], axis=1), cfg, fps)
    masks = [_motion_mask(f, j, cfg, fps, float(mass[j]), others=np.delete(busy, j, axis=1).any(axis=1))
             for j in range(n)]
    moving = np.stack([k for k, _, _ in masks], axis=1)
    cleaned = np.where(np.stack([r for _, r, _ in masks], axis=1), 0.0, f.energy) + np.stack([e for *_, e in masks], 1)
    e_moving = cleaned * moving
    w_total = e_moving.sum(axis=1)  # Algorithm 1, step 2, over moving parts only
    if not w_total.max(initial=0.0) > 0:
        raise SegmentationError(
            f"no procedure found: no part moved >= {cfg.min_displacement_px} px for >= "
            f"{cfg.t_hat_s} s above tracker noise (is the demonstration empty?)"
        )
    # Algorithm 1, steps 3–9. The paper starts at Ŵ = min(W̄) and steps by min(W̄); on raw energy min(W̄) is
    # noise, so every frame is active and one demo-long interval passes the t̂ test. W̄ here is exactly 0 at rest,
    # so we start at Ŵ = 0 (strict >) and step by a fraction of max(W̄), which needs no positive minimum.
    pause, step = int(round(cfg.min_pause_s * fps)), cfg.threshold_step_fraction * w_total.max()
    observed = np.asarray(valid, bool) & np.isfinite(np.asarray(pixels, float)).all(axis=2)
    accepted: list[tuple[int, int, int]] | None = None
    threshold = 0.0
    for k in range(int(np.ceil(1.0 / cfg.threshold_step_fraction))):
        threshold = k * step
        found = _assign_targets(_find_changepoints(w_total, threshold, pause), e_moving, cfg.merge_same_target,
                                observed)
        if not found:
            break
        if all((b - a) / fps >= cfg.t_hat_s for a, b, _ in found):  # steps 6–9
            accepted = found
            break
    if accepted is None:
        # A short burst that survives every threshold (a tracker re-initialised onto a wrong spot, then
        # corrected) makes the paper's rule fail outright. By the paper's assumption 2 an interval shorter than
        # t̂ is never a procedure, so drop such bursts: take the lowest threshold that keeps the most intervals
        # of at least t̂, and warn.
        accepted, threshold = _fallback_threshold(w_total, e_moving, cfg, fps, pause, step, observed)
        if not accepted:
            raise SegmentationError(f"no energy threshold gives procedures that last >= t̂ = {cfg.t_hat_s} s")
        log.warning("no energy threshold gives only intervals >= t̂ = %.2f s; kept the %d longer ones at Ŵ = %.3g "
                    "and dropped shorter bursts (tracking artefacts)", cfg.t_hat_s, len(accepted), threshold)
    if cfg.trim_to_target:
        accepted = [_trim(a, b, tgt, moving, f, cfg, fps, predicted, observed) for a, b, tgt in accepted]
    s = int(round(cfg.settle_s * fps))
    procedures: list[Procedure] = []
    for a, b, tgt in accepted:
        acc = cleaned[a:b].sum(axis=0)
        end = np.array([_position_near(f.position[:, j], b, s, True) for j in range(n)])  # (n, 2)
        if not np.isfinite(end[tgt]).all() and (i1 := _loss_after(f.known[:, tgt], b)) < T:
            end[tgt] = _rest_position(f.position[:, tgt], i1, i1 + s)  # O+ hidden at its end: where it is re-found
        dist = np.linalg.norm(end - end[tgt], axis=1)
        ref, cands = _choose_reference(tgt, acc, e_moving[a:b].sum(axis=0), dist, procedures, labels, cfg)
        procedures.append(
            Procedure(
                target=labels[tgt],
                reference=labels[ref],
                i_start=a,
                i_end=b,
                t_start=a / fps,
                t_end=b / fps,
                energy={lab: float(acc[j]) for j, lab in enumerate(labels)},
                final_distance_px={lab: float(dist[j]) for j, lab in enumerate(labels) if j != tgt},
                reference_candidates=cands,
            )
        )
    active = np.zeros(T, bool)
    for p in procedures:
        active[p.i_start : p.i_end] = True
    seg = Segmentation(
        procedures=procedures,
        labels=tuple(labels),
        fps=float(fps),
        energy_raw_per_part=f.energy,
        energy_per_part=cleaned,
        moving=moving,
        energy_total=w_total,
        noise_floor=f.noise_floor,
        threshold=float(threshold),
        active=active,
        config=cfg,
    )
    if expected_procedures is not None and len(procedures) != expected_procedures:
        found_s = "; ".join(f"{p.target}→{p.reference} {p.t_start:.1f}–{p.t_end:.1f} s" for p in procedures)
        err = SegmentationError(f"expected {expected_procedures} procedures, found {len(procedures)}: {found_s}")
        err.segmentation = seg
        raise err
    return seg
