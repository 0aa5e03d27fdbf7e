"""Kinetic-energy segmentation (Algorithm 1) on synthetic pixel trajectories made here.

The synthetic demo: seven parts rest, then are moved one at a time along min-jerk paths with a lift arc,
ending next to / on their reference, with white tracker noise. It carries the disturbances the paper glosses
over: a hand bump of a resting part, occlusion jitter, a brief and a long tracking loss, a 0.3 s pause.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace

import numpy as np
import pytest

from pipeline.imitation.segmentation import KineticEnergyConfig, SegmentationError, detect_procedures, plot_energy

FPS = 30.0
LABELS = ["baseplate", "shaft1", "shaft2", "gear0", "gear1", "gear2", "gear3"]
REST_UV = {
    "baseplate": (320, 300),
    "shaft1": (100, 120),
    "shaft2": (150, 400),
    "gear0": (520, 100),
    "gear1": (560, 250),
    "gear2": (520, 400),
    "gear3": (420, 440),
}
# (O+, O⊥, offset of O+ from O⊥ at the end in px, motion s, rest after s). The pixel offsets mimic the CAD
# assembly: gears sit on their shaft's axis, a few px up the image per centimetre of height.
ORDER = [
    ("gear0", "baseplate", (-40, -10), 1.6, 1.0),
    ("shaft1", "baseplate", (-5, -15), 1.5, 1.0),
    ("gear1", "shaft1", (0, -5), 1.5, 0.3),
    ("shaft2", "baseplate", (30, 8), 1.8, 1.0),
    ("gear2", "shaft2", (0, -5), 1.7, 1.0),
    ("gear3", "shaft2", (0, -10), 1.6, 1.0),
]


@dataclass(frozen=True)
class Demo:
    pixels: np.ndarray  # (T, n, 2)
    valid: np.ndarray  # (T, n)
    gt: list[tuple[int, int, str, str]]  # (i_start, i_end, O+, O⊥), half-open frames


def min_jerk(n: int) -> np.ndarray:
    """Min-jerk phase s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ sampled at n frames, shape (n,)."""
    tau = np.linspace(0.0, 1.0, n)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def make_demo(seed: int = 0, noise_px: float = 0.5, disturbances: bool = True, order=ORDER) -> Demo:
    """A synthetic demonstration; ground truth = the frames each O+ is in motion."""
    rng = np.random.default_rng(seed)
    n = len(LABELS)
    col = {lab: j for j, lab in enumerate(LABELS)}
    now = {lab: np.array(REST_UV[lab], float) for lab in LABELS}
    gt, t = [], int(1.0 * FPS)
    blocks = [(None, None, t)]
    for tgt, ref, off, dur_s, rest_s in order:
        k = int(round(dur_s * FPS))
        goal = now[ref] + np.array(off, float)
        s = min_jerk(k)[:, None]
        arc = -60.0 * 16 * (np.linspace(0, 1, k) * (1 - np.linspace(0, 1, k))) ** 2  # lift, zero slope at ends
        path = now[tgt] + s * (goal - now[tgt]) + np.c_[np.zeros(k), arc]
        blocks.append((tgt, path, k))
        gt.append((t, t + k, tgt, ref))
        now[tgt] = goal
        t += k
        blocks.append((None, None, int(round(rest_s * FPS))))
        t += int(round(rest_s * FPS))
    T = t
    pixels = np.zeros((T, n, 2))
    cur = {lab: np.array(REST_UV[lab], float) for lab in LABELS}
    i = 0
    for tgt, path, k in blocks:
        for lab in LABELS:
            pixels[i : i + k, col[lab]] = cur[lab]
        if tgt is not None:
            pixels[i : i + k, col[tgt]] = path
            cur[tgt] = path[-1]
        i += k
    noise = rng.normal(scale=noise_px, size=pixels.shape)
    valid = np.ones((T, n), bool)
    if disturbances and len(gt) == 6:
        g3, g2, s1 = col["gear3"], col["gear2"], col["shaft1"]
        # hand bump of resting gear3 between procedures 1 and 2: 4 px in 0.2 s, then it rests there
        b0 = gt[0][1] + 10
        bump = np.array([4.0, 1.0]) * min_jerk(6)[:, None]
        pixels[b0 : b0 + 6, g3] += bump
        pixels[b0 + 6 :, g3] += bump[-1]
        # a second bump of gear3 during procedure 2 (shaft1 moving), back and forth within 0.2 s
        b1 = gt[1][0] + 15
        pixels[b1 : b1 + 6, g3] += np.array([0.0, 5.0]) * np.sin(np.linspace(0, np.pi, 6))[:, None]
        # occlusion jitter while the hand works at the reference: the occluded neighbour jitters more than O⊥
        a, b = gt[2][1] - 30, gt[2][1]
        noise[a:b, g2] *= 8.0
        noise[a:b, s1] *= 4.0
        # brief loss (4 frames, interpolated) of shaft1 in mid-flight, with NaN pixels
        m = (gt[1][0] + gt[1][1]) // 2
        valid[m : m + 4, s1] = False
        pixels[m : m + 4, s1] = np.nan
        # long loss (1 s) of resting gear3 during procedure 4; it re-appears 6 px off (tracker re-init bias)
        a = gt[3][0] + 5
        valid[a : a + 30, g3] = False
        pixels[a + 30 :, g3] += np.array([6.0, 0.0])
        # long loss (0.4 s) of gear2 in mid-flight: its own procedure must not split
        m = (gt[4][0] + gt[4][1]) // 2
        valid[m : m + 12, g2] = False
    return Demo(pixels=pixels + noise, valid=valid, gt=gt)


def iou(a: tuple[int, int], b: tuple[int, int]) -> float:
    inter = max(0, min(a[1], b[1]) - max(a[0], b[0]))
    return inter / (max(a[1], b[1]) - min(a[0], b[0]))


def run(demo: Demo, **cfg):
    return detect_procedures(demo.pixels, demo.valid, LABELS, FPS, KineticEnergyConfig(**cfg))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_intervals_and_chain_recovered_with_disturbances(seed):
    demo = make_demo(seed)
    seg = run(demo)
    got = [(p.i_start, p.i_end, p.target, p.reference) for p in seg.procedures]
    assert [g[2:] for g in got] == [g[2:] for g in demo.gt]
    for (a, b, *_), (ga, gb, *_) in zip(got, demo.gt):
        assert iou((a, b), (ga, gb)) > 0.9
    # the bumped / occluded / re-appearing resting parts never start a motion run of their own. Regression:
    # Savitzky–Golay edge blips on both sides of gear3's long loss were bridged into a "motion" run.
    assert not seg.moving[:, LABELS.index("gear3")][: demo.gt[5][0]].any()
    assert not seg.moving[:, LABELS.index("gear2")][: demo.gt[4][0]].any()


def test_short_real_pause_separates_two_procedures():
    demo = make_demo(3)
    seg = run(demo)
    p3, p4 = seg.procedures[2], seg.procedures[3]
    assert (p3.target, p4.target) == ("gear1", "shaft2")
    assert p4.i_start > p3.i_end  # the 0.3 s rest between them stays a separation


def test_energy_rule_keeps_paper_behaviour_available():
    seg = run(make_demo(0), reference_rule="energy")
    assert [p.target for p in seg.procedures] == [o[0] for o in ORDER]
    # O+ is untouched by the rule; O⊥ is the second largest accumulated energy (Algorithm 1, step 11)
    for p in seg.procedures:
        others = {k: v for k, v in p.energy.items() if k != p.target}
        assert p.reference == max(others, key=others.get)


def test_stacked_reference_resolved_to_the_support():
    seg = run(make_demo(0))
    last = seg.procedures[-1]
    # gear3 ends nearer to gear2 (5 px) than to shaft2 (10 px), but gear2 sits on shaft2's axis
    assert last.final_distance_px["gear2"] < last.final_distance_px["shaft2"]
    assert last.reference == "shaft2"


def test_support_beside_its_reference_is_not_substituted():
    # shaft1 stands 10 px off the baseplate's centre (beside it, not on its axis); gear1 ends 5 px over shaft1
    # and 15 px from the baseplate, so both are candidates, but only a co-axial sleeve yields to its support
    order = [ORDER[0], ("shaft1", "baseplate", (-3, -10), 1.5, 1.0), *ORDER[2:]]
    seg = run(make_demo(0, order=order))
    p = seg.procedures[2]
    assert p.target == "gear1" and set(p.reference_candidates) == {"shaft1", "baseplate"}
    assert p.reference == "shaft1"


def test_power_form_of_eq16_also_segments():
    demo = make_demo(0)
    seg = run(demo, energy_form="power")
    assert [p.target for p in seg.procedures] == [o[0] for o in ORDER]
    for p, (ga, gb, *_) in zip(seg.procedures, demo.gt):
        assert iou((p.i_start, p.i_end), (ga, gb)) > 0.8


def test_outputs_for_fig3(tmp_path):
    demo = make_demo(0)
    seg = run(demo)
    T, n = demo.valid.shape
    assert seg.energy_per_part.shape == (T, n) and seg.energy_total.shape == (T,) and seg.active.shape == (T,)
    assert np.isfinite(seg.energy_per_part).all() and (seg.energy_per_part >= 0).all()
    assert seg.active.sum() == sum(p.i_end - p.i_start for p in seg.procedures)
    for p in seg.procedures:
        assert p.t_start == pytest.approx(p.i_start / FPS) and p.t_end - p.t_start >= 0.5
        assert set(p.final_distance_px) == set(LABELS) - {p.target}
        json.dumps(p.to_dict(), allow_nan=False)
    plot_energy(seg, tmp_path / "energy.png")
    assert (tmp_path / "energy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_zero_motion_raises_clear_error():
    demo = make_demo(0, order=[])
    with pytest.raises(SegmentationError, match="no procedure found"):
        run(demo)
    still = np.broadcast_to(np.array([[100.0, 100.0]] * len(LABELS)), (90, len(LABELS), 2))
    with pytest.raises(SegmentationError, match="no procedure found"):
        detect_procedures(still, np.ones((90, len(LABELS)), bool), LABELS, FPS)


def test_expected_procedures_mismatch_is_reported():
    demo = make_demo(0)
    with pytest.raises(SegmentationError, match="expected 5 procedures, found 6: gear0→baseplate") as err:
        detect_procedures(demo.pixels, demo.valid, LABELS, FPS, expected_procedures=5)
    assert len(err.value.segmentation.procedures) == 6  # still there for a plot


def test_noise_free_input_has_no_zero_threshold_problem():
    demo = make_demo(0, noise_px=0.0, disturbances=False)
    seg = run(demo)
    assert [(p.target, p.reference) for p in seg.procedures] == [o[:2] for o in ORDER]


def test_config_validation_lists_valid_values():
    with pytest.raises(ValueError, match="valid: energy, energy\\+proximity"):
        KineticEnergyConfig(reference_rule="nearest")
    with pytest.raises(ValueError, match="t_hat_s must be > 0"):
        KineticEnergyConfig(t_hat_s=0)
    with pytest.raises(ValueError, match="masses must be > 0"):
        KineticEnergyConfig(masses={"gear0": -1.0})
    with pytest.raises(ValueError, match="unknown parts"):
        run(make_demo(0), masses={"gear9": 1.0})
    assert replace(KineticEnergyConfig(), t_hat_s=0.7).t_hat_s == 0.7


def test_burst_that_survives_every_threshold_is_dropped():
    """A part re-initialised onto a wrong spot and sliding back (seed 300, shaft2) gives a short burst of
    energy stronger than any procedure: no threshold leaves only intervals >= t̂ and the paper's rule fails.
    By its assumption 2 the burst is not a procedure: the fallback drops it and keeps the three procedures."""
    from pipeline.imitation.segmentation import _fallback_threshold

    T, n = 400, 3
    e = np.zeros((T, n))
    for j, (a, b) in enumerate([(20, 80), (120, 170), (220, 290)]):  # three procedures of 1.7-2.3 s
        e[a:b, j] = 100.0 * np.sin(np.linspace(0, np.pi, b - a)) ** 2
    e[340:349, 0] = 5000.0 * np.sin(np.linspace(0, np.pi, 9)) ** 2  # the burst: 0.3 s, 50× stronger
    cfg = KineticEnergyConfig()
    w = e.sum(axis=1)
    found, thr = _fallback_threshold(w, e, cfg, FPS, pause=3, step=cfg.threshold_step_fraction * w.max())
    assert [(t, a // 10, b // 10) for a, b, t in found] == [(0, 2, 8), (1, 12, 17), (2, 22, 29)]
    assert thr == 0.0


def test_motion_that_begins_while_the_part_is_hidden_starts_in_the_loss():
    """The hand closing on a part hides it at the lift (seed 501, gear1: re-found 0.33 s later already at
    90 px/s): the motion began inside the loss, so the interval starts there, not where the part is seen again —
    but not before the fingers closed on it (hand_grasp_s after the loss began: seeds 903, 904, 909, 911 lost the
    part 0.4 s before its lift)."""
    demo = make_demo(0, disturbances=False)
    a, b, tgt, _ = demo.gt[2]
    j = LABELS.index(tgt)
    def lost_from(before):  # lost from `before` frames before its lift to 12 frames into it
        valid = demo.valid.copy()
        valid[a - before : a + 12, j] = False
        pixels = demo.pixels.copy()
        pixels[~valid] = np.nan
        return pixels, valid

    p = detect_procedures(*lost_from(12), LABELS, FPS).procedures[2]
    assert p.target == tgt and abs(p.i_start - a) <= 3 and abs(p.i_end - b) <= 3
    p = detect_procedures(*lost_from(3), LABELS, FPS).procedures[2]  # hidden later than the prior: a bit late
    assert p.target == tgt and 0 <= p.i_start - a <= int(round(KineticEnergyConfig().hand_grasp_s * FPS))
    cfg = KineticEnergyConfig(infer_in_losses=False)
    late = detect_procedures(*lost_from(3), LABELS, FPS, cfg).procedures[2]
    assert late.i_start >= a + 12  # seen only from the loss's end


def test_a_neighbour_sliding_after_o_plus_stopped_does_not_extend_the_procedure():
    """A mounted part re-found a few px off as O+ lands on it slides back to where it was (seed 501: shaft2 under
    gear2, 0.7 s after gear2 stopped): the procedure ends where O+ stops moving."""
    demo = make_demo(0, disturbances=False)
    a, b, tgt, ref = demo.gt[4]
    k = LABELS.index(ref)
    pixels = demo.pixels.copy()
    slide = min_jerk(36)[:, None] * np.array([0.0, 20.0])  # 20 px in 1.2 s, as O+ settles
    pixels[b - 8 : b + 28, k] += slide
    pixels[b + 28 :, k] += slide[-1]
    p = detect_procedures(pixels, demo.valid, LABELS, FPS).procedures[4]
    assert p.target == tgt and abs(p.i_end - b) <= 3 and abs(p.i_start - a) <= 3
    untrimmed = detect_procedures(pixels, demo.valid, LABELS, FPS, KineticEnergyConfig(trim_to_target=False))
    assert untrimmed.procedures[4].i_end >= b + 15


def test_o_plus_track_wandering_after_it_came_to_rest_is_not_motion():
    """The in-hand prediction follows the opening hand for a moment after the release and comes back as the part
    is re-found where it was let go (seed 300, shaft1: at rest 2 frames, then 0.4 s and 4 px away and back,
    bridged into its motion run): the procedure ends at the rest."""
    from pipeline.imitation.segmentation import EnergyFeatures, _trim

    T = 100
    pos = np.zeros((T, 1, 2))
    pos[10:40, 0, 0] = 50.0 * min_jerk(30)
    pos[40:, 0, 0] = 50.0
    pos[42:60, 0, 1] = 4.0 * np.sin(np.linspace(0, np.pi, 18))  # the wander
    vel = np.gradient(pos, axis=0) * FPS
    energy = 0.5 * (vel**2).sum(axis=2)
    energy[40:42] = 0.0  # the rest between the arrival and the wander (a dip below the floor)
    f = EnergyFeatures(velocity=vel, position=pos, known=np.ones((T, 1), bool), energy=energy,
                       noise_floor=np.array([5.0]))
    moving = np.zeros((T, 1), bool)
    moving[10:60] = True  # the wander's run bridged into the motion run
    a, b, _ = _trim(0, T, 0, moving, f, KineticEnergyConfig(), FPS)
    assert 10 <= a <= 13 and 37 <= b <= 41  # (the slowest min-jerk frames at its ends are below the floor too)
    assert _trim(0, T, 0, moving, f, KineticEnergyConfig(settle_radius_m=0), FPS)[:2] == (10, 60)


def test_o_plus_lost_while_arriving_ends_inside_the_loss():
    """A shaft going into its hole is lost before it stops and re-found where it rests (seed 300, shaft2): the
    procedure ends inside the loss, not when the tracker sees the part again."""
    demo = make_demo(0, disturbances=False)
    a, b, tgt, _ = demo.gt[3]
    j = LABELS.index(tgt)
    valid = demo.valid.copy()
    valid[b - 4 : b + 16, j] = False  # lost 4 frames before it stops, re-found 0.5 s later
    pixels = demo.pixels.copy()
    pixels[~valid] = np.nan
    pixels[b + 16 : b + 20, j] += np.array([0.0, 1.5])  # re-found a little off, settling back
    p = detect_procedures(pixels, valid, LABELS, FPS).procedures[3]
    assert p.target == tgt and b - 4 <= p.i_end <= b + 3


def test_a_placed_part_is_no_o_plus_again_and_its_jostle_does_not_split_a_procedure():
    """seed 302: gear3 [moving], shaft2 (placed earlier) jostled, gear3 re-found after 3 s under the hand: one
    gear3 procedure, no "shaft2" interval; without the rule the jostle is a procedure of its own."""
    from pipeline.imitation.segmentation import _assign_targets

    e = np.zeros((100, 2))  # parts 0 (shaft2) and 1 (gear3)
    e[0:20, 0] = 5.0  # shaft2's own procedure
    e[40:60, 1] = 9.0  # gear3 ...
    e[62:70, 0] = 3.0  # shaft2 jostled as gear3 lands on it
    e[80:81, 1] = 1.0  # gear3 re-found
    ivs = [(0, 20), (40, 60), (62, 70), (80, 81)]
    assert _assign_targets(ivs, e, merge=True) == [(0, 20, 0), (40, 81, 1)]
    assert _assign_targets(ivs, e, merge=False) == [(0, 20, 0), (40, 60, 1), (62, 70, 0), (80, 81, 1)]


def test_part_hidden_for_most_of_its_motion_still_makes_its_procedure():
    """seed 311: gear2 hidden by the hand from its lift to above shaft2 and seen moving for only 0.2 s there; it was
    re-found 178 px from where it was lost, so it moved while hidden: a procedure, starting inside the loss."""
    demo = make_demo(0, disturbances=False)
    a, b, tgt, _ = demo.gt[4]
    j = LABELS.index(tgt)
    valid = demo.valid.copy()
    valid[a - 3 : b - 10, j] = False  # seen again 10 frames before it stops
    pixels = demo.pixels.copy()
    pixels[~valid] = np.nan
    p = [q for q in detect_procedures(pixels, valid, LABELS, FPS).procedures if q.target == tgt]
    assert len(p) == 1 and a - 3 <= p[0].i_start < b - 10 and abs(p[0].i_end - b) <= 3
    blind = detect_procedures(pixels, valid, LABELS, FPS, KineticEnergyConfig(infer_in_losses=False)).procedures
    assert tgt not in [q.target for q in blind]  # 0.33 s seen < t̂: no motion without the loss's evidence


def test_prediction_in_the_hand_after_the_release_is_not_the_part():
    """seed 306: gear1 followed with the fingertips while hidden in the hand; after the release the prediction
    follows the withdrawing hand until the part is seen again on its seat. The procedure ends about the hand's
    clearance time before the part re-appears, not when the prediction stops."""
    demo = make_demo(0, disturbances=False)
    a, b, tgt, _ = demo.gt[2]
    j = LABELS.index(tgt)
    pixels = demo.pixels.copy()
    predicted = np.zeros(demo.valid.shape, bool)
    predicted[a + 10 : b + 15, j] = True
    pixels[b : b + 15, j] += min_jerk(15)[:, None] * np.array([15.0, -10.0])  # the hand withdrawing
    cfg = KineticEnergyConfig()
    p = detect_procedures(pixels, demo.valid, LABELS, FPS, cfg, predicted=predicted).procedures[2]
    clearance = int(round(cfg.hand_clearance_s * FPS))
    assert p.target == tgt and abs(p.i_end - (b + 15 - clearance)) <= 1 and abs(p.i_start - a) <= 3


def test_a_loss_inside_a_motion_counts_as_motion_only_as_long_as_a_procedure_lasts():
    """A short loss inside a motion run keeps W̄ at the floor (the part goes on moving while hidden); a part hidden
    for longer than a procedure lasts (seed 408: shaft1 hidden 23 s in its hole) is not moving all that time, so
    its loss adds nothing (it had merged two procedures into one interval)."""
    from pipeline.imitation.segmentation import EnergyFeatures, _motion_mask

    T = 400
    pos = np.zeros((T, 1, 2))
    pos[:, 0, 0] = np.linspace(0.0, 200.0, T)  # moving all the time it is seen
    known = np.ones((T, 1), bool)
    known[50:70] = False  # 0.7 s hidden
    known[100:300] = False  # 6.7 s hidden
    vel = np.where(known[..., None], 15.0, 0.0) * np.array([1.0, 0.0])
    energy = np.where(known, 112.5, 0.0)
    f = EnergyFeatures(velocity=vel, position=np.where(known[..., None], pos, np.nan), known=known, energy=energy,
                       noise_floor=np.array([5.0]))
    keep, _, fill = _motion_mask(f, 0, KineticEnergyConfig(), FPS)
    assert keep[:330].all()
    assert (fill[50:70] == 5.0).all() and (fill[100:300] == 0.0).all()


def test_a_part_moved_only_while_hidden_makes_its_procedure_end_there():
    """seed 408: shaft1 carried above its hole (seen), paused there, pushed in under the hand (lost all the while)
    and re-found seated 18 px lower. The hidden push is part of its procedure: it ends the hand's clearance before
    the part is seen again, not at the pause; a re-found offset at the tracker's bias (6 px) is no motion."""
    order = [(*o[:4], 3.0) if o[0] == "shaft1" else o for o in ORDER]  # 3 s before gear1 is taken
    demo = make_demo(0, disturbances=False, order=order)
    a, b, tgt, _ = demo.gt[1]  # shaft1
    j = LABELS.index(tgt)
    pause, hidden = 45, 30  # 1.5 s still above the hole, then 1 s lost
    cfg = KineticEnergyConfig()
    clearance = int(round(cfg.hand_clearance_s * FPS))

    def with_push(push_px):
        pixels, valid = demo.pixels.copy(), demo.valid.copy()
        l0, l1 = b + pause, b + pause + hidden
        pixels[l1:, j] += np.array([0.0, push_px])  # the part rests lower from then on
        valid[l0:l1, j] = False
        pixels[~valid] = np.nan
        return detect_procedures(pixels, valid, LABELS, FPS, cfg).procedures, l1

    procs, l1 = with_push(18.0)
    p = [q for q in procs if q.target == tgt]
    assert len(p) == 1 and abs(p[0].i_start - a) <= 3 and abs(p[0].i_end - (l1 - clearance)) <= 1
    assert [q.target for q in procs] == [g[2] for g in demo.gt]
    procs, _ = with_push(6.0)
    p = [q for q in procs if q.target == tgt]
    assert len(p) == 1 and abs(p[0].i_end - b) <= 3


def test_a_short_far_motion_soon_after_the_parts_own_motion_continues_its_procedure():
    """seed 309: shaft1 paused 1.5 s above its hole, then was pushed in 13 px in 0.37 s (shorter than t̂): the
    same procedure going on. A 4 px nudge after the pause (a hand bump) does not extend it."""
    order = [(*o[:4], 3.0) if o[0] == "shaft1" else o for o in ORDER]
    demo = make_demo(0, disturbances=False, order=order)
    a, b, tgt, _ = demo.gt[1]
    j = LABELS.index(tgt)

    def with_push(push_px):
        pixels = demo.pixels.copy()
        p0 = b + 45
        pixels[p0 : p0 + 11, j] += min_jerk(11)[:, None] * np.array([0.0, push_px])
        pixels[p0 + 11 :, j] += np.array([0.0, push_px])
        return [q for q in detect_procedures(pixels, demo.valid, LABELS, FPS).procedures if q.target == tgt], p0 + 11

    p, end = with_push(13.0)
    assert len(p) == 1 and abs(p[0].i_start - a) <= 3 and abs(p[0].i_end - end) <= 3
    p, _ = with_push(4.0)
    assert len(p) == 1 and abs(p[0].i_end - b) <= 3


def test_o_plus_re_found_a_re_lock_away_from_its_rest_still_ends_inside_the_loss():
    """seed 303: shaft1 lost going into its hole, re-found 4.6 px above its seat and converging onto it over 6
    frames (the tracker re-locking): the procedure ends inside the loss, not when the re-lock has settled."""
    demo = make_demo(0, disturbances=False)
    a, b, tgt, _ = demo.gt[3]
    j = LABELS.index(tgt)
    valid = demo.valid.copy()
    valid[b - 4 : b + 16, j] = False
    pixels = demo.pixels.copy()
    pixels[~valid] = np.nan
    pixels[b + 16 : b + 22, j] += np.linspace(4.6, 0.0, 6)[:, None] * np.array([0.0, -1.0])
    cfg = KineticEnergyConfig()
    p = detect_procedures(pixels, valid, LABELS, FPS, cfg).procedures[3]
    # the hand's clearance before it is seen again (b + 16 − 12 frames), not b + 22
    assert p.target == tgt and p.i_end == b + 16 - int(round(cfg.hand_clearance_s * FPS))


def test_one_tracker_glitch_does_not_raise_every_parts_noise_floor():
    # seed 703: gear3's track jumped ~100 px for a few frames (peak energy 5e6 against ~1e5 for every real
    # motion); the floor's lower bound was a fraction of that overall peak, so every part's floor rose 50x and
    # the slow approach and insertion were cut from all six procedures. The bound now follows the typical peak.
    demo = make_demo(0)
    g3 = LABELS.index("gear3")
    a = demo.gt[1][1] + 10  # gear3 at rest, between procedures 2 and 3
    pixels = demo.pixels.copy()
    pixels[a : a + 4, g3] += np.array([300.0, 0.0])
    seg = detect_procedures(pixels, demo.valid, LABELS, FPS)
    clean = run(demo)
    assert seg.noise_floor[g3] < 2 * clean.noise_floor[g3]
    got = [(p.i_start, p.i_end, p.target, p.reference) for p in seg.procedures]
    assert [g[2:] for g in got] == [g[2:] for g in demo.gt]
    for (s, e, *_), (gs, ge, *_) in zip(got, demo.gt):
        assert iou((s, e), (gs, ge)) > 0.9


def test_a_part_hidden_for_its_whole_transport_still_makes_its_procedure():
    """seed 711: gear1 covered by the hand from before its lift until after its release, 5.2 s, and re-found on its
    shaft: a motion entirely inside the loss makes its procedure (from the loss to the hand's clearance before the
    part is seen again); a loss of 4 s or more must not be dismissed as no evidence of motion."""
    order = [(*o[:4], 3.0) if o[0] in ("shaft1", "gear1") else o for o in ORDER]  # 3 s of rest around gear1's
    demo = make_demo(0, disturbances=False, order=order)
    a, b, tgt, ref = demo.gt[2]  # gear1 → shaft1, 1.5 s of motion
    j = LABELS.index(tgt)
    valid = demo.valid.copy()
    l0, l1 = a - 45, b + 60  # lost 1.5 s before the lift until 2 s after the release: 5 s
    valid[l0:l1, j] = False
    pixels = demo.pixels.copy()
    pixels[~valid] = np.nan
    cfg = KineticEnergyConfig()
    procs = detect_procedures(pixels, valid, LABELS, FPS, cfg).procedures
    assert [(p.target, p.reference) for p in procs] == [g[2:] for g in demo.gt]
    p = procs[2]
    assert p.i_start == l0 + int(round(cfg.hand_grasp_s * FPS))  # the fingers close before the lift
    assert p.i_end == l1 - int(round(cfg.hand_clearance_s * FPS))


def test_glimpses_of_a_part_moved_under_the_hand_do_not_split_its_hidden_motion():
    """seed 703: gear0 lowered 22 px onto its seat under the hand, glimpsed for 8 and 3 frames on the way down: no
    single loss moved it 15 px. Glimpses shorter than t̂ belong to the loss, which then moved it 18 px."""
    order = [(*o[:4], 3.0) if o[0] == "shaft1" else o for o in ORDER]
    demo = make_demo(0, disturbances=False, order=order)
    a, b, tgt, _ = demo.gt[1]  # shaft1
    j = LABELS.index(tgt)
    pixels, valid = demo.pixels.copy(), demo.valid.copy()
    l0, l1 = b + 30, b + 90  # 1 s above the hole, then 2 s under the hand
    valid[l0:l1, j] = False
    for g0, g1, down in ((l0 + 15, l0 + 23, 6.0), (l0 + 35, l0 + 38, 12.0)):  # glimpses on the way down
        valid[g0:g1, j] = True
        pixels[g0:g1, j] += np.array([0.0, down])
    pixels[l1:, j] += np.array([0.0, 18.0])
    pixels[~valid] = np.nan
    cfg = KineticEnergyConfig()
    procs = detect_procedures(pixels, valid, LABELS, FPS, cfg).procedures
    assert [q.target for q in procs] == [g[2] for g in demo.gt]
    p = procs[1]
    assert abs(p.i_start - a) <= 3 and abs(p.i_end - (l1 - int(round(cfg.hand_clearance_s * FPS)))) <= 1


def test_a_part_lost_mid_motion_and_re_found_far_away_at_rest_moved_until_the_hands_clearance():
    """seed 806: shaft1 carried down, lost 3.5 s before it is seen again seated in its hole: τ = 2 d / v from the
    speed at the loss's edge ended its procedure 76 frames early. Re-found at rest far away, it was moved by the hand
    until hand_clearance_s before it is seen again."""
    demo = make_demo(0, disturbances=False)
    a, b, tgt, _ = demo.gt[3]
    j = LABELS.index(tgt)
    valid = demo.valid.copy()
    lost_at = (a + b) // 2  # mid-transport, still fast and far from its rest
    valid[lost_at : b + 16, j] = False
    pixels = demo.pixels.copy()
    pixels[~valid] = np.nan
    assert np.linalg.norm(demo.pixels[b + 16, j] - demo.pixels[lost_at - 1, j]) > 30
    cfg = KineticEnergyConfig()
    p = detect_procedures(pixels, valid, LABELS, FPS, cfg).procedures[3]
    assert p.target == tgt and p.i_end == b + 16 - int(round(cfg.hand_clearance_s * FPS))


def _shaft1_with_long_rest():
    order = [(*o[:4], 3.0) if o[0] == "shaft1" else o for o in ORDER]
    demo = make_demo(0, disturbances=False, order=order)
    a, b, tgt, _ = demo.gt[1]
    return demo, a, b, LABELS.index(tgt)


def test_a_push_seen_as_short_steps_continues_the_procedure_as_a_whole():
    """seed 909: shaft2 pushed 11 px into its hole under the hand, its track held still and then jumping: four runs
    of 3-9 px, none far enough alone to continue the procedure. Far from where its kept motion left it, they do; steps
    that go back and forth (the same distance, no net push) do not."""
    demo, a, b, j = _shaft1_with_long_rest()

    def with_steps(signs):
        pixels, t, ends = demo.pixels.copy(), b + 20, []
        for sgn in signs:  # 4-frame step of 6 px, then held for 10 frames (> the 0.1 s pause: separate runs)
            step = sgn * 6.0 * min_jerk(4)[:, None] * np.array([0.0, 1.0])
            pixels[t : t + 4, j] += step
            pixels[t + 4 :, j] += step[-1]
            ends.append(t + 4)
            t += 14
        procs = [q for q in detect_procedures(pixels, demo.valid, LABELS, FPS).procedures if q.target == LABELS[j]]
        return procs, ends

    p, ends = with_steps([1, 1, 1, 1])
    # kept from the second step on (12 px from the procedure's end); the last step, within a tracker re-lock
    # (10 px) of the final rest after a held track, is what a re-lock looks like: the procedure ends at the third
    assert len(p) == 1 and abs(p[0].i_start - a) <= 3 and abs(p[0].i_end - ends[2]) <= 3
    p, _ = with_steps([1, -1, 1, -1])
    assert len(p) == 1 and abs(p[0].i_end - b) <= 3


def test_a_short_motion_lost_while_moving_continues_the_procedure_to_where_the_part_is_re_found():
    """seed 909: gear1 seen lowered 9 px onto shaft1 after a pause above it, then hidden by the hand and re-found
    9 px lower still: 18 px from where its kept motion left it, so the procedure goes on into the loss."""
    demo, a, b, j = _shaft1_with_long_rest()
    pixels, valid = demo.pixels.copy(), demo.valid.copy()
    p0, l1 = b + 30, b + 70  # 1 s above the hole; a 9 px descent seen for 10 frames, then lost until b + 70
    pixels[p0 : p0 + 10, j] += np.linspace(0.0, 9.0, 10)[:, None] * np.array([0.0, 1.0])
    pixels[p0 + 10 :, j] += np.array([0.0, 18.0])
    valid[p0 + 10 : l1, j] = False
    pixels[l1 : l1 + 8, j] = pixels[l1 + 8, j]  # at rest: no energy to bridge the run over the loss
    pixels[~valid] = np.nan
    p = [q for q in detect_procedures(pixels, valid, LABELS, FPS).procedures if q.target == LABELS[j]]
    assert len(p) == 1 and abs(p[0].i_start - a) <= 3 and p0 + 10 < p[0].i_end < l1


def test_a_pause_on_the_way_is_not_the_arrival():
    """seed 909: gear0 held for 0.5 s 10 px above its seat, lifted a little and lowered onto it: the procedure ends
    at the seat, not at the pause (within the relock radius of the seat, but the track went farther after it)."""
    demo, a, b, j = _shaft1_with_long_rest()
    pixels = demo.pixels.copy()
    t = b + 15  # the pause, 9 px above the seat; then 30 frames up 6 px and down 15 px
    pixels[t : t + 30, j] += np.c_[np.zeros(30), -6.0 * np.sin(np.pi * min_jerk(30)) + 9.0 * min_jerk(30)]
    pixels[t + 30 :, j] += np.array([0.0, 9.0])
    p = [q for q in detect_procedures(pixels, demo.valid, LABELS, FPS).procedures if q.target == LABELS[j]]
    assert len(p) == 1 and abs(p[0].i_start - a) <= 3 and abs(p[0].i_end - (t + 30)) <= 4


def test_a_part_hidden_for_its_whole_transport_ends_before_its_re_lock():
    """seed 904: gear1 hidden for its whole 5.2 s transport, re-found 2 px from its seat and re-locked onto it over
    6 frames: that convergence is the tracker, not the part; the procedure ends the hand's clearance before it is
    seen again, as when it is re-found exactly on its seat."""
    order = [(*o[:4], 3.0) if o[0] in ("shaft1", "gear1") else o for o in ORDER]
    demo = make_demo(0, disturbances=False, order=order)
    a, b, tgt, _ = demo.gt[2]  # gear1 → shaft1
    j = LABELS.index(tgt)
    valid = demo.valid.copy()
    l0, l1 = a - 45, b + 60
    valid[l0:l1, j] = False
    pixels = demo.pixels.copy()
    pixels[l1 : l1 + 6, j] += np.linspace(2.3, 0.0, 6)[:, None] * np.array([-0.6, 0.8])  # the re-lock
    pixels[~valid] = np.nan
    cfg = KineticEnergyConfig()
    procs = detect_procedures(pixels, valid, LABELS, FPS, cfg).procedures
    assert [(p.target, p.reference) for p in procs] == [g[2:] for g in demo.gt]
    assert procs[2].i_start == l0 + int(round(cfg.hand_grasp_s * FPS))
    assert procs[2].i_end == l1 - int(round(cfg.hand_clearance_s * FPS))


@pytest.mark.parametrize("lost_at", [-5, 10])
def test_a_loss_too_short_for_the_hand_to_move_the_part_holds_no_hidden_move(lost_at):
    """seed 903: shaft2, covered by the hand reaching past it for shaft1, was re-initialised onto a wrong spot 170 px
    away for 1 s, then re-locked where it had rested all along. Its 0.4 s loss was read as a hidden move lasting
    the time left between the fingers closing and the hand's clearance, at 170 px per frame: O+ of shaft1's
    interval, and as "placed" it could not be the O+ of its own procedure later. The hand cannot close on a part,
    move it and withdraw in that time: no hidden move."""
    demo = make_demo(0, disturbances=False)
    a, b, tgt, _ = demo.gt[1]  # shaft1's procedure, before shaft2's own
    j = LABELS.index("shaft2")
    pixels, valid = demo.pixels.copy(), demo.valid.copy()
    l0 = a + lost_at
    valid[l0 : l0 + 12, j] = False
    pixels[l0 + 12 : l0 + 42, j] += np.array([170.0, -3.0])
    pixels[~valid] = np.nan
    procs = detect_procedures(pixels, valid, LABELS, FPS).procedures
    assert [(p.target, p.reference) for p in procs] == [g[2:] for g in demo.gt]
    assert abs(procs[1].i_start - a) <= 3 and abs(procs[1].i_end - b) <= 3


def test_a_camera_with_twice_the_pixels_per_metre_finds_the_same_procedures():
    """Distances that decide are metric: the same demo seen with twice the image scale (a camera half as far, or a
    1280-px camera with twice the focal length) — every motion, bump and re-lock twice as many pixels — segments the
    same once the scale is given (pixels_per_metre): every metric distance is twice as many pixels there."""
    from pipeline.imitation.segmentation import pixels_per_metre

    demo = make_demo(0)
    base = run(demo)
    cfg = KineticEnergyConfig()
    big = replace(demo, pixels=2.0 * (demo.pixels - 320.0) + 320.0)
    seg = detect_procedures(big.pixels, big.valid, LABELS, FPS, cfg, px_per_m=2 * cfg.px_per_m)
    assert [(p.target, p.reference) for p in seg.procedures] == [(p.target, p.reference) for p in base.procedures]
    for p, q in zip(seg.procedures, base.procedures):
        assert abs(p.i_start - q.i_start) <= 1 and abs(p.i_end - q.i_end) <= 1
    assert not seg.moving[:, LABELS.index("gear3")][: demo.gt[5][0]].any()
    wide = replace(cfg, px_per_m=2 * cfg.px_per_m)
    for name in ("min_displacement", "proximity_tie", "coaxial", "settle_radius"):
        assert getattr(wide, f"{name}_px") == pytest.approx(2 * getattr(cfg, f"{name}_px"))
        assert getattr(cfg, f"{name}_px") == pytest.approx(getattr(cfg, f"{name}_m") * 600 / 0.95)
    # the scale of a camera: focal length over the parts' median depth
    poses = np.broadcast_to(np.eye(4), (10, 2, 4, 4)).copy()
    poses[..., 2, 3] = [0.8, 1.2]
    valid = np.ones((10, 2), bool)
    valid[:, 1] = False
    assert pixels_per_metre(poses, valid, np.diag([600.0, 600.0, 1.0])) == pytest.approx(750.0)


def test_a_part_put_down_and_grasped_again_is_one_procedure():
    """A person lifts shaft1, puts it back down 2 px (3 mm) from where it stood, lets go, grasps it again 0.8 s later
    and carries it to the plate: one procedure from the first lift to the seat. The put-down's net displacement is
    below min_displacement, but the lift carried the part 50 px (8 cm) away: a motion, not a bump."""
    rng = np.random.default_rng(4)
    j = LABELS.index("shaft1")
    rest = np.array(REST_UV["shaft1"], float)
    goal = np.array(REST_UV["baseplate"], float) + (-5.0, -15.0)
    segs = [(30, None), (36, "down"), (24, None), (48, "carry"), (60, None)]
    T = sum(k for k, _ in segs)
    pixels = np.tile(np.array([REST_UV[lab] for lab in LABELS], float), (T, 1, 1))
    i, now = 0, rest.copy()
    for k, what in segs:
        if what == "down":  # up 50 px and back down beside where it stood
            s = np.linspace(0, 1, k)
            end = rest + (2.0, 0.0)
            path = rest + min_jerk(k)[:, None] * (end - rest) + np.c_[np.zeros(k), -50 * np.sin(np.pi * s)]
        elif what == "carry":
            path = now + min_jerk(k)[:, None] * (goal - now)
        else:
            path = np.tile(now, (k, 1))
        pixels[i:i + k, j] = path
        now = path[-1]
        i += k
    pixels += rng.normal(scale=0.5, size=pixels.shape)
    seg = detect_procedures(pixels, np.ones((T, len(LABELS)), bool), LABELS, FPS, KineticEnergyConfig())
    assert [(p.target, p.reference) for p in seg.procedures] == [("shaft1", "baseplate")]
    p = seg.procedures[0]
    assert abs(p.i_start - 30) <= 3 and abs(p.i_end - 138) <= 3, (p.i_start, p.i_end)


def test_a_part_let_go_ends_before_the_prediction_leaves_with_the_hand():
    """gear3 is hidden in the hand (followed with the fingertips: predicted) from mid-transport; it is let go on its
    seat, the fingers open for 0.2 s, the prediction then leaves with the withdrawing hand, and the part is seen
    again 1 s after its release (a slow person). The procedure ends about when the prediction left, less the
    quickest opening of the fingers — not hand_clearance_s before the part was seen again (12 frames too late)."""
    demo = make_demo(0, disturbances=False, order=[*ORDER[:-1], (*ORDER[-1][:4], 2.5)])
    g = LABELS.index("gear3")
    a, e = demo.gt[5][0], demo.gt[5][1]
    pixels, valid = demo.pixels.copy(), demo.valid.copy()
    predicted = np.zeros_like(valid)
    m = (a + e) // 2
    predicted[m:e + 30, g] = True
    seat = pixels[e + 35, g].copy()
    pixels[e:e + 6, g] = seat  # the fingers open on the seated part
    pixels[e + 6:e + 30, g] = seat + np.linspace(0, 1, 24)[:, None] * np.array([40.0, -70.0])  # the hand leaves
    seg = detect_procedures(pixels, valid, LABELS, FPS, KineticEnergyConfig(), predicted=predicted)
    p = seg.procedures[-1]
    # (the prediction stays within a re-lock's reach of the seat for ~3 frames of its departure)
    assert p.target == "gear3" and abs(p.i_end - e) <= 6, (p.i_end, e)
    late = detect_procedures(pixels, valid, LABELS, FPS, KineticEnergyConfig(hand_release_s=0.0), predicted=predicted)
    assert late.procedures[-1].i_end > p.i_end
    # the prediction gives up 5 frames before the part is seen again: that short gap is bridged by interpolation
    # between the hand far away and the part on its seat — no motion of the part, and no measurement either
    predicted[e + 25:e + 30, g], valid[e + 25:e + 30, g] = False, False
    pixels[e + 25:e + 30, g] = np.nan
    seg = detect_procedures(pixels, valid, LABELS, FPS, KineticEnergyConfig(), predicted=predicted)
    assert abs(seg.procedures[-1].i_end - e) <= 6, (seg.procedures[-1].i_end, e)


def _lost_then_pushed_home(part, seat, rise_px, push_frames, noise_px, seed):
    """``part`` carried (min-jerk, 40 frames from frame 30) to ``rise_px`` above ``seat``, hidden by the hand for the
    second half of that transport (frames 45-70), then seen pushed home in ``push_frames`` and at rest: the single
    procedure found."""
    rng = np.random.default_rng(seed)
    g = LABELS.index(part)
    T = 30 + 40 + push_frames + 60
    pixels = np.tile(np.array([REST_UV[lab] for lab in LABELS], float), (T, 1, 1))
    start, seat = np.array(REST_UV[part], float), np.asarray(seat, float)
    above = seat + (0.0, -rise_px)
    pixels[30:70, g] = start + min_jerk(40)[:, None] * (above - start)
    pixels[70:70 + push_frames, g] = above + np.linspace(0, 1, push_frames)[:, None] * (seat - above)
    pixels[70 + push_frames:, g] = seat
    pixels += rng.normal(scale=noise_px, size=pixels.shape)
    valid = np.ones((T, len(LABELS)), bool)
    valid[45:70, g] = False
    pixels[45:70, g] = np.nan
    (p,) = detect_procedures(pixels, valid, LABELS, FPS, KineticEnergyConfig()).procedures
    return p


def test_a_part_re_found_far_from_its_seat_ends_where_seen():
    """A hurried person's shaft, hidden by the hand from its transport to 2 cm above its hole, is seen again there
    and pushed home in 0.17 s (5 frames, shorter than a re-lock's convergence may take): re-found farther from its
    rest than a re-lock reaches (2 × min displacement), that motion is real and the procedure ends where it ends —
    not 0.4 s before the part was seen again."""
    # 22 mm above the seat at the default camera (> 2 x 7.9 mm)
    p = _lost_then_pushed_home("shaft2", np.array(REST_UV["baseplate"]) + (20.0, -4.0), 14.0, 5, 0.3, seed=6)
    assert p.target == "shaft2" and abs(p.i_end - 75) <= 3, p.i_end


def test_a_part_re_found_still_moving_ends_where_seen():
    """gear3 is lost mid-transport and re-found above its seat while the hand still pushes it home (12 px in 0.53 s):
    its motion is seen after the loss, so the procedure ends where that motion ends — not inside the loss, as for
    a part re-found already at rest."""
    p = _lost_then_pushed_home("gear3", np.array(REST_UV["shaft2"]) + (0.0, -10.0), 12.0, 16, 0.5, seed=5)
    assert p.target == "gear3" and abs(p.i_end - 86) <= 3, p.i_end


def test_a_part_re_found_far_away_while_another_is_seen_moving_is_not_o_plus():
    """gear1 is seated; the hand bringing shaft2 covers it for 1 s and the tracker re-finds it 260 px away on a
    distractor while shaft2 is seen moving: a hidden move of gear1 inside the loss with more energy than shaft2's
    seen motion. One hand moves one part: shaft2's procedure stays shaft2's, whole, not merged into gear1's."""
    demo = make_demo(0, disturbances=False)
    (a2, b2, g1, _), (a3, b3, s2, _) = demo.gt[2], demo.gt[3]
    j = LABELS.index(g1)
    pixels, valid = demo.pixels.copy(), demo.valid.copy()
    l0, l1 = a3 + 15, a3 + 45
    valid[l0:l1, j] = False
    pixels[l1:, j] += np.array([250.0, 80.0])  # re-locked on something else
    pixels[~valid] = np.nan
    procs = detect_procedures(pixels, valid, LABELS, FPS, KineticEnergyConfig()).procedures
    assert [p.target for p in procs] == [g[2] for g in demo.gt]
    got = {p.target: (p.i_start, p.i_end) for p in procs}
    assert iou(got[s2], (a3, b3)) > 0.9 and iou(got[g1], (a2, b2)) > 0.9


def test_a_part_held_still_above_its_hole_then_pushed_in_is_one_procedure():
    """shaft1 held still 3 s above its hole (longer than continuation_gap_s), then pushed in 13 px in 0.37 s while
    no other part moves: the same procedure. If another part is seen moving meanwhile (here gear3 carried away and
    back), the hand has let go of shaft1 and the late push is no continuation; nor after more than hold_s."""
    order = [(*o[:4], 9.0) if o[0] == "shaft1" else o for o in ORDER]
    demo = make_demo(0, disturbances=False, order=order)
    a, b, tgt, _ = demo.gt[1]
    j, g3 = LABELS.index(tgt), LABELS.index("gear3")

    def with_push(hold_frames, other_moves=False):
        pixels = demo.pixels.copy()
        p0 = b + hold_frames
        pixels[p0 : p0 + 11, j] += min_jerk(11)[:, None] * np.array([0.0, 13.0])
        pixels[p0 + 11 :, j] += np.array([0.0, 13.0])
        if other_moves:
            k = 30
            out_back = np.r_[min_jerk(k), 1.0 - min_jerk(k)][:, None] * np.array([60.0, 0.0])
            pixels[b + 10 : b + 10 + 2 * k, g3] += out_back
        procs = detect_procedures(pixels, demo.valid, LABELS, FPS).procedures
        return [q for q in procs if q.target == tgt], p0 + 11

    p, end = with_push(90)
    assert len(p) == 1 and abs(p[0].i_start - a) <= 3 and abs(p[0].i_end - end) <= 3
    p, _ = with_push(90, other_moves=True)
    assert len(p) == 1 and abs(p[0].i_end - b) <= 3
    p, _ = with_push(int(KineticEnergyConfig().hold_s * FPS) + 30)
    assert len(p) == 1 and abs(p[0].i_end - b) <= 3


def test_a_part_hidden_longer_than_a_procedure_while_nothing_else_moves_moved_then():
    """gear2 lost as the hand closes on it and re-found seated 7 s later (longer than max_hidden_motion_s: a slow
    person, no fingertip seen), nothing else moving meanwhile: it moved then, and its procedure spans the loss. With
    another part seen moving during that loss (gear3 carried out and back), the loss is no evidence: no procedure."""
    order = [(*o[:4], 9.0) if o[0] == "gear2" else o for o in ORDER]
    demo = make_demo(0, disturbances=False, order=order)
    a, b, tgt, _ = demo.gt[4]
    j, g3 = LABELS.index(tgt), LABELS.index("gear3")
    cfg = KineticEnergyConfig()
    l0, l1 = a - 3, a + int(7.0 * FPS)
    assert l1 - l0 > cfg.max_hidden_motion_s * FPS

    def run_with(other_moves):
        pixels, valid = demo.pixels.copy(), demo.valid.copy()
        valid[l0:l1, j] = False
        pixels[l1:, j] = np.median(pixels[l1:, j], axis=0)  # re-found at rest, the track still from its first frame
        if other_moves:
            k = 30
            pixels[b + 30 : b + 30 + 2 * k, g3] += np.r_[min_jerk(k), 1 - min_jerk(k)][:, None] * np.array([60.0, 0])
        pixels[~valid] = np.nan
        return detect_procedures(pixels, valid, LABELS, FPS, cfg).procedures

    procs = run_with(False)
    assert [p.target for p in procs] == [g[2] for g in demo.gt]
    p = next(q for q in procs if q.target == tgt)
    assert p.i_start <= a + 15 and p.i_end >= b
    assert tgt not in [p.target for p in run_with(True)]


def test_a_held_part_pushed_in_under_the_hand_moved_inside_the_loss():
    """shaft1 carried above its hole (seen), held still there 1.7 s, then pushed in under the hand (lost 1 s) and
    re-found 12 px lower — less than a hidden move of a resting part needs (HIDDEN_MOVE_FACTOR), more than a seen
    continuation does: still in the hand, it went on moving inside the loss. A 6 px offset (a re-lock) is not."""
    order = [(*o[:4], 3.0) if o[0] == "shaft1" else o for o in ORDER]
    demo = make_demo(0, disturbances=False, order=order)
    a, b, tgt, _ = demo.gt[1]
    j = LABELS.index(tgt)
    cfg = KineticEnergyConfig()
    assert 2.0 * cfg.min_displacement_px < 12.0 < 3.0 * cfg.min_displacement_px

    def with_push(push_px):
        pixels, valid = demo.pixels.copy(), demo.valid.copy()
        l0, l1 = b + 50, b + 80
        pixels[b + 20 : l0, j] = np.median(pixels[b + 20 : l0, j], axis=0)  # held still, the track still too
        pixels[l1:, j] = np.median(pixels[l1:, j], axis=0) + np.array([0.0, push_px])  # re-found at rest
        valid[l0:l1, j] = False
        pixels[~valid] = np.nan
        procs = detect_procedures(pixels, valid, LABELS, FPS, cfg).procedures
        return [q for q in procs if q.target == tgt], l0, l1

    p, l0, l1 = with_push(12.0)
    clearance = int(round(cfg.hand_clearance_s * FPS))
    assert len(p) == 1 and abs(p[0].i_start - a) <= 3 and abs(p[0].i_end - (l1 - clearance)) <= 1
    p, _, _ = with_push(6.0)
    assert len(p) == 1 and abs(p[0].i_end - b) <= 3


def test_a_placed_parts_seen_jitter_does_not_take_a_hidden_parts_interval():
    """_assign_targets: in an interval where the only energy seen is a placed part's (a seated shaft re-locked beside
    the hand), and the moved part's energy is inferred inside its loss, the moved part is O+: what a placed part is
    seen doing says nothing of which part the hand moved (a gear hidden for 8.8 s, its seated shaft re-found 1.3 cm
    off under it, had no procedure at all)."""
    from pipeline.imitation.segmentation.algorithm1 import _assign_targets

    T, n = 100, 3
    e, observed = np.zeros((T, n)), np.ones((T, n), bool)
    e[0:20, 0] = 5.0  # part 0 moved first, seen
    e[30:50, 1] = 5.0  # part 1 moved next, seen: part 0 is placed from here on
    e[60:90, 2] = 3.0  # part 2 moved hidden: its energy is inferred inside its loss
    observed[60:90, 2] = False
    e[70:75, 0] = 1.0  # part 0, placed, re-locked and seen jittering meanwhile
    found = _assign_targets([(0, 20), (30, 50), (60, 90)], e, True, observed)
    assert [t for *_, t in found] == [0, 1, 2]
    e[70:75, 1] = 1.0  # an unplaced part seen moving: that is where the hand is, not the hidden part
    assert [t for *_, t in _assign_targets([(0, 20), (30, 50), (60, 90)], e, True, observed)] == [0, 1]


def test_only_a_part_carried_somewhere_keeps_the_hand_busy():
    """occlusion.hand_busy: a kept motion that ends 30 cm from where it began is the hand's; one that ends where it
    began but for 7 mm (a re-lock a centimetre off, creeping back) is not; one with no rest seen after it counts."""
    from types import SimpleNamespace

    from pipeline.imitation.segmentation.occlusion import hand_busy

    cfg = KineticEnergyConfig()
    px = cfg.px_per_m
    T = 200
    pos = np.zeros((T, 3, 2))
    pos[100:, 0, 0] = 0.30 * px  # carried 30 cm
    pos[:, 1, 0] = 0.0
    pos[80:100, 1, 0] = np.nan  # covered by the hand, re-found 1.3 cm off, creeping back to 7 mm
    pos[100:120, 1, 0] = np.linspace(0.013, 0.007, 20) * px
    pos[120:, 1, 0] = 0.007 * px
    pos[100:, 2] = np.nan  # never seen again
    kept = np.zeros((T, 3), bool)
    kept[60:100, 0] = kept[100:120, 1] = kept[60:100, 2] = True
    busy = hand_busy(SimpleNamespace(position=pos), kept, cfg, FPS)
    assert busy[60:100, 0].all() and not busy[:, 1].any() and busy[60:100, 2].all()
    assert not busy[:60].any() and not busy[120:].any()
