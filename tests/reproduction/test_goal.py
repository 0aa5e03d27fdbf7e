"""What the transport passes over (goal.path_floor / above_floor): pure CAD geometry, no simulation."""

import numpy as np
import pytest
from gt_helpers import synthetic_skill

from pipeline import geometry as G
from pipeline.product import load_assembly
from pipeline.reproduction.goal import above_floor, clear_height, engage_height, path_floor
from pipeline.reproduction.grasp import part_vertices

MARGIN = 0.006


def _shaft1_after_shaft2():
    spec = load_assembly()
    proc = synthetic_skill(["shaft1"]).procedures[0]
    T_goal_shaft2 = G.invert(spec.T_base_part_mounted("shaft1")) @ spec.T_base_part_mounted("shaft2")
    return spec, proc, T_goal_shaft2


def test_the_transport_passes_above_a_mounted_shaft_beside_its_path():
    """shaft1 carried to its hole past shaft2 (55 mm tall, 5 cm from the hole): the height kept at the goal
    counts only what stands within the fingers' reach, so shaft1 came in 16 mm above its seat and hit shaft2
    (63.5 N in transport). Along a straight low path over shaft2 the lifted part's bottom clears shaft2's top
    wherever its disc grown by the fingers' reach is over shaft2, and the floor never climbs faster than the
    path moves across (45°)."""
    spec, proc, T_s2 = _shaft1_after_shaft2()
    floor = path_floor(spec, proc, ["shaft2"], MARGIN)
    approach = max(engage_height(proc, proc.goal_pose, MARGIN), clear_height(spec, proc, ["shaft2"], MARGIN))
    assert approach < 0.03  # shaft2 is out of reach of the goal: the goal's own height does not clear it
    top = T_s2[2, 3] + 0.055
    g = proc.goal_pose
    start, end = g[:3, 3] + 2.0 * T_s2[:3, 3] + [0, 0, 0.01], g[:3, 3] + [0, 0, 0.01]
    v = part_vertices("shaft2")
    reach = 0.006 + 0.03 + np.linalg.norm(v[v[:, 2] > 0.055 - 1e-6, :2], axis=1).max()  # to its top's rim
    zs, xys = [], []
    for s in np.linspace(0.0, 1.0, 401):
        T = above_floor(G.make_T(np.eye(3), start + s * (end - start)), g, floor, approach)
        xy = T[:2, 3] - g[:2, 3]
        if np.linalg.norm(xy - T_s2[:2, 3]) < reach:
            assert T[2, 3] - g[2, 3] >= top + MARGIN - 1e-4  # (0.1 mm: the rim's facets between vertices)
        zs.append(T[2, 3]), xys.append(xy)
    assert max(zs) - g[2, 3] >= top  # it did go over shaft2
    dz, dxy = np.abs(np.diff(zs)), np.linalg.norm(np.diff(xys, axis=0), axis=1)
    assert np.all(dz <= dxy + 1e-9)
    assert zs[-1] - g[2, 3] == pytest.approx(floor.height(np.zeros(2)))  # ends above the goal, then goes down


def test_the_floor_is_free_away_from_the_plate_and_the_goal_height_with_nothing_beside():
    """Far from the plate nothing raises the part; at the goal with nothing mounted the floor is the plate's
    top around the hole (the engage height) or the 45° slope of gear0's 15 mm peg, 4.4 cm away."""
    spec, proc, _ = _shaft1_after_shaft2()
    floor = path_floor(spec, proc, [], MARGIN)
    assert floor.height(np.array([0.4, 0.0])) == 0.0
    engage = engage_height(proc, proc.goal_pose, MARGIN)
    assert engage <= floor.height(np.zeros(2)) <= engage + 0.010
    T_low = G.make_T(np.eye(3), proc.goal_pose[:3, 3] + [0.4, 0.0, 0.001])
    np.testing.assert_allclose(above_floor(T_low, proc.goal_pose, floor, 0.0), T_low)


def test_a_descent_onto_the_floor_brakes_instead_of_stopping():
    """A DMP coming down at 0.37 m/s onto the floor: the hard raise stops it within one 120 Hz period; blended over
    1 cm it brakes at a few m/s² (a 1 kg gripper then reads a few newtons), never goes below the floor, and far
    above it follows the DMP exactly."""
    spec, proc, _ = _shaft1_after_shaft2()
    floor = path_floor(spec, proc, [], MARGIN)
    g = proc.goal_pose
    h = g[2, 3] + floor.height(np.zeros(2))
    dt, v = 1 / 120, 0.37
    zs = h + 0.08 - v * dt * np.arange(60)  # straight down onto the goal's axis, through the floor
    out = {}
    for blend in (0.0, 0.01):
        z = np.array([above_floor(G.make_T(np.eye(3), [*g[:2, 3], zi]), g, floor, 0.0, blend)[2, 3] for zi in zs])
        assert np.all(z >= h - 1e-12)
        out[blend] = np.abs(np.diff(z, 2)).max() / dt ** 2
        assert z[0] == pytest.approx(zs[0], abs=1e-5)  # 8 cm above: the DMP's own height
    assert out[0.0] > 20.0 and out[0.01] < 5.0
