"""HandCarry's rules (pipeline/representation/carry.py) on a scripted hand and a stand-in tracker.

The fingertips and the tracker's fits are scripted here, so each rule is checked on its own: a part the hand
takes is followed and reported once its resting place is seen empty; a part the hand only covers is not; the
fingers opening ends the carry where the part was let go.
"""

from types import SimpleNamespace

import numpy as np

from pipeline import geometry as G
from pipeline.representation.carry import HandCarry

K = G.intrinsics_matrix(600.0, 600.0, 319.5, 239.5)
CFG = SimpleNamespace(min_visible=0.3, valid_quality=0.6, lost_quality=0.5)


class StandIn:
    """What HandCarry reads of a PartTracker; ``empty_origin`` scripts what the depth shows at the old place."""

    def __init__(self, T):
        self.T, self.T_prev, self.valid, self.quality, self.visible = T.copy(), None, True, 0.9, 0.9
        ring = 0.01 * np.c_[np.cos(np.linspace(0, 6.28, 16)), np.sin(np.linspace(0, 6.28, 16)), np.zeros(16)]
        self.cfg = CFG
        self.model = SimpleNamespace(centre=np.zeros(3), radius=0.01, surface_pts=[ring], nearest_view=lambda T: 0)
        self.empty_origin = False

    def evaluate(self, frame, T):
        return (0.0, 1.0, None) if self.empty_origin else (0.0, 0.1, None)  # hidden under the hand, or gone

    def depth_fit(self, frame, T):
        return (0.0, 1.0) if self.empty_origin else (0.0, 0.1)

    def _finish(self, frame, T, learn):
        self.T, self.valid = T.copy(), True


def run(script, in_view_when_hidden=0.05):
    """script: list of (tips dict, tracker valid?, origin empty?) per frame → (carry, tracker, predicted list).
    ``in_view_when_hidden``: the fraction of the part's surface in view at the pose the tracker was started from
    while it is not measured (a part in the hand: little)."""
    T0 = G.make_T(np.eye(3), [0.0, 0.0, 0.9])
    t = StandIn(T0)
    carry = HandCarry(K)
    trackers = {"gear1": t}
    out = []
    carry.after_track(None, None, None, trackers)  # frame 0: valid at rest
    for tips, valid, empty in script:
        carry.tips = lambda rgb, depth, uv, tips=tips: dict(tips)
        carry.before_track(None, None, trackers)
        t.valid, t.empty_origin = valid, empty
        if not valid:
            t.quality = 0.0  # hidden: the tracker keeps the pose it was started from
            t.visible = in_view_when_hidden
        carry.after_track(None, None, None, trackers)
        out.append(carry.predicted.get("gear1"))
    return carry, t, out


def tips_at(z, x=0.0, half_gap=0.012):
    return {0: np.array([x - half_gap, 0.0, z]), 1: np.array([x + half_gap, 0.0, z])}


def test_a_taken_part_follows_the_fingertips_and_is_let_go_where_the_fingers_open():
    lift = [(tips_at(0.9 - 0.01 * k, x=0.005 * k), False, True) for k in range(1, 11)]
    release = [(tips_at(0.8, x=0.05, half_gap=0.03), False, True)] * 3
    carry, t, out = run([(tips_at(0.9), False, False)] + lift + release)
    assert out[0] is None  # not reported before its resting place is seen empty
    for k, T in enumerate(out[1:11], start=1):
        assert T is not None and np.allclose(T[:3, 3], [0.005 * k, 0.0, 0.9 - 0.01 * k], atol=1e-9)
    assert "gear1" not in carry.active  # the fingers opened for three frames: released
    assert np.allclose(t.T[:3, 3], [0.05, 0.0, 0.8], atol=1e-9)  # the tracker goes on from there


def test_a_part_the_hand_only_covers_is_never_carried():
    hover = [(tips_at(0.9 - 0.01 * k), False, False) for k in range(40)]  # hand moves away; place never empty
    carry, t, out = run(hover)
    assert all(T is None for T in out) and "gear1" not in carry.active  # dropped after confirm_within_s (1 s)
    assert np.allclose(t.T[:3, 3], [0.0, 0.0, 0.9])  # and the tracker is back where the part rested


def test_a_slow_person_s_grasp_is_confirmed_late_and_still_carried():
    """The slowest fingers close in 0.6 s, and a slow lift clears the part's place only 0.8 s after it began: the
    confirmation's second counts from when the fingertips leave where they took the part, so a resting place seen
    empty 1.7 s (50 frames) after the carry began is a carry."""
    close = [(tips_at(0.9), False, False)] * 25
    lift = [(tips_at(0.9 - 0.002 * k), False, k >= 25) for k in range(1, 31)]
    carry, t, out = run(close + lift)
    assert all(T is None for T in out[:49]) and out[49] is not None and "gear1" in carry.active
    assert np.allclose(out[-1][:3, 3], [0.0, 0.0, 0.84], atol=1e-9)


def test_a_part_measured_still_while_the_fingertips_leave_it_is_let_go():
    """The fingers' opening is not seen (same gap: one tip hidden behind the part in life), but the part is measured
    at rest on its seat while the tips move off it: the hand has let go, and the carry does not follow the hand
    when the part is covered again."""
    lift = [(tips_at(0.9 - 0.01 * k, x=0.005 * k), False, True) for k in range(1, 11)]
    seat = [(tips_at(0.8, x=0.05), True, True)] * 3
    withdraw = [(tips_at(0.8 - 0.006 * k, x=0.05), True, True) for k in range(1, 4)]
    covered = [(tips_at(0.77 - 0.01 * k, x=0.05), False, True) for k in range(1, 6)]
    carry, t, out = run([(tips_at(0.9), False, False)] + lift + seat + withdraw + covered)
    assert all(T is not None for T in out[1:11])
    assert "gear1" not in carry.active and all(T is None for T in out[-5:])
    assert np.allclose(t.T[:3, 3], [0.05, 0.0, 0.8], atol=1e-9)  # the tracker keeps the seat


def test_a_carry_that_fits_nothing_for_half_a_second_ends():
    """One fingertip seen (the opening never is) and the part left at its seat too little in view to be measured:
    at the predicted pose the view is clear (30 % of the surface in view) and no part fits, frame after frame —
    the hand holds nothing. After 0.5 s the carry ends instead of following the hand into the next procedure; a
    part hidden in the hand (little of it in view) is followed as long as it takes."""
    lift = [({1: np.array([0.012 + 0.005 * k, 0.0, 0.9 - 0.01 * k])}, False, True) for k in range(1, 40)]
    carry, _, out = run([(tips_at(0.9), False, False)] + lift, in_view_when_hidden=0.3)
    assert "gear1" not in carry.active and out[1] is not None
    assert sum(T is not None for T in out) == 14  # ends at the 15th frame without a fit (0.5 s at 30 frames/s)
    carry, _, out = run([(tips_at(0.9), False, False)] + lift, in_view_when_hidden=0.05)
    assert "gear1" in carry.active and all(T is not None for T in out[1:])


def test_no_fingertip_near_the_part_starts_nothing():
    carry, t, out = run([(tips_at(0.9, x=0.2), False, True)] * 5)
    assert all(T is None for T in out) and not carry.active


def test_representation_keeps_the_prediction_apart_and_merges_it_for_motion(tmp_path):
    from pipeline.io.representation import Representation

    rep = Representation.empty(["gear0", "gear1"], np.arange(4) / 30)
    rep.valid[:, 0] = True
    rep.pixels[:, 0], rep.poses[:, 0] = [10.0, 20.0], np.eye(4)
    rep.valid[[0, 3], 1] = True
    rep.pixels[[0, 3], 1] = [[100.0, 50.0], [130.0, 50.0]]
    rep.poses[[0, 3], 1] = np.eye(4)
    rep.carried_pixels[1:3, 1] = [[110.0, 50.0], [120.0, 50.0]]  # hidden in the hand in frames 1-2
    rep.carried_poses[1:3, 1] = np.eye(4)
    rep.save(tmp_path / "r.npz")
    back = Representation.load(tmp_path / "r.npz")
    assert not back.valid[1:3, 1].any() and np.isnan(back.pixels[1:3, 1]).all()  # measurements stay honest
    px, poses, known = back.motion()
    assert known[:, 1].all() and np.allclose(px[:, 1, 0], [100, 110, 120, 130]) and np.isfinite(poses[1:3, 1]).all()
    assert back.carried[:, 1].tolist() == [False, True, True, False]
