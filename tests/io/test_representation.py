"""The representation reader: the in-hand prediction merged into the motion, less the carries contradicted later."""

from __future__ import annotations

import numpy as np

from pipeline.io.representation import CARRY_RETURN_M, Representation

F_PX, Z_M = 600.0, 1.0  # a pinhole camera, f = 600 px, centre (320, 240), the part 1 m away
CARRY_RETURN_PX = CARRY_RETURN_M * F_PX / Z_M


def _poses(uv: np.ndarray) -> np.ndarray:
    """Poses (…, 4, 4) of a part seen at pixels ``uv`` (…, 2), 1 m away."""
    uv = np.asarray(uv, float)
    T = np.broadcast_to(np.eye(4), (*uv.shape[:-1], 4, 4)).copy()
    T[..., 0, 3], T[..., 1, 3], T[..., 2, 3] = (uv[..., 0] - 320) / F_PX * Z_M, (uv[..., 1] - 240) / F_PX * Z_M, Z_M
    return T


def _see(rep: Representation, sl, uv) -> None:
    rep.pixels[sl, 0] = uv
    rep.poses[sl, 0] = _poses(rep.pixels[sl, 0])


def _rep(T: int = 120) -> Representation:
    """One part resting at (100, 100), measured every frame."""
    rep = Representation.empty(["gear1"], np.arange(T) / 30.0)
    rep.valid[:] = True
    _see(rep, slice(None), (100.0, 100.0))
    return rep


def _carry(rep: Representation, a: int, b: int, to_uv: tuple[float, float]) -> None:
    """The part unmeasured in [a, b) and predicted along a straight line from its rest to ``to_uv``."""
    rep.valid[a:b] = False
    rep.pixels[a:b] = np.nan
    rep.poses[a:b] = np.nan
    s = np.linspace(0.0, 1.0, b - a)[:, None]
    rep.carried_pixels[a:b, 0] = (1 - s) * 100.0 + s * np.array(to_uv)
    rep.carried_poses[a:b, 0] = _poses(rep.carried_pixels[a:b, 0])


def test_a_carry_that_leaves_without_the_part_is_dropped():
    # seed 711: after shaft1's release the withdrawing hand was followed as shaft1 (335 px), the carry gave up,
    # and shaft1 was re-found in its hole where it had been all along
    rep = _rep()
    _carry(rep, 20, 60, (400.0, 50.0))
    rep.valid[60:90] = False  # not seen as the carry ends; re-found later back at its rest
    rep.pixels[60:90] = np.nan
    rep.poses[60:90] = np.nan
    assert not rep.carried.any()
    pixels, _, known = rep.motion()
    assert not known[20:90, 0].any() and known[90:, 0].all()


def test_a_real_carry_and_a_carry_ended_by_the_part_re_found_are_kept():
    rep = _rep()
    _carry(rep, 20, 60, (400.0, 50.0))
    _see(rep, slice(60, None), (400.0, 50.0))  # a transport: re-found where the hand took it
    assert rep.carried[20:60, 0].all()
    rep = _rep()
    _carry(rep, 20, 34, (140.0, 80.0))  # the hand withdrawing after the release; the part re-found on its seat
    assert rep.carried[20:34, 0].all()  # right as the carry ends: left to the segmentation (a loss at the end)
    rep = _rep()
    _carry(rep, 20, 60, (100.0 + 0.5 * CARRY_RETURN_PX, 100.0))  # it never strayed from the rest: nothing to drop
    rep.valid[60:70] = False
    assert rep.carried[20:60, 0].all()
