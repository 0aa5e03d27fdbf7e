"""Where O+ goes and what stands around it: the goal pose T_ref_part and heights above the seat (CAD chain).

    >>> g = goal_pose(spec, proc, T_base_ref, T_base_part, seen, turn_rad=0.0)       # T_ref_part at the end
    >>> h = engage_height(proc, g, margin_m=0.006)     # first contact with the reference, above the seat
    >>> clear_height(spec, proc, mounted, margin_m=0.006)   # above the tops of the mounted neighbours
    >>> floor = path_floor(spec, proc, mounted, margin_m=0.006)   # what the transport passes over
    >>> T = above_floor(T_ref_part, g, floor, approach_m)          # a transport pose lifted above it

The goal is the learned one (the procedure's ``goal_pose``), refined to the CAD mounted pose when it is
near it, and turned about the assembly axis: to mesh with the mate (gears), or to the nearest equivalent
of the part's present yaw (a round part is symmetric; a gear by whole tooth pitches). Heights are along
the reference's +Z (the assembly axis), from the CAD chain of ``assets/cad/assembly.json`` and the parts
this robot has mounted so far (``mounted``). Pure functions: nothing here moves or observes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline import geometry as G
from pipeline.product import AssemblySpec, meshing_yaw, nearest_congruent
from pipeline.reproduction.grasp import part_shape, part_vertices

FINGER_REACH_M = 0.03  # how far beyond a held part's radius the fingers and its own error reach sideways


def goal_pose(spec: AssemblySpec, proc, T_base_ref: np.ndarray, T_base_part: np.ndarray,
              seen: dict[str, np.ndarray], turn_rad: float = 0.0, snap_to_cad: bool = True,
              overtravel_m: float = 0.012) -> np.ndarray:
    """T_ref_part (4, 4) at the end: the learned goal, refined to CAD and turned to mesh with the mate.

    ``T_base_part``: O+ now (on the table or in the hand); ``seen``: T_base_part of the parts looked at (the
    baseplate and the mate are used to mesh); ``turn_rad``: the turn about the axis at the goal that the grasp
    needs (``GraspPlan.goal_turn_rad``); ``overtravel_m``: how far above the CAD seat a learned goal may read
    and still be refined to it (as far as the insertion looks for the bottom)."""
    g = np.asarray(proc.goal_pose, float).copy()
    part = spec.parts.get(proc.target)
    if snap_to_cad and part is not None and part.reference == proc.reference:
        # Within 4 mm of the CAD mounted pose across the axis and 5° of tilt; along the axis from 4 mm below to
        # overtravel_m above: a standing shaft seen from above shows only its upper part, so its height reads
        # high, in the demo too (a shaft2 goal learned 9.8 mm high; inserted to that goal, the hole's 2 mm
        # chamfer was taken for the seat and the shaft let go leaning 21-26°). Pinned by
        # tests/reproduction/test_executor.py::test_learned_goal_read_high_along_the_axis_is_refined_to_the_cad_seat.
        nom = part.T_ref_part
        d = g[:3, 3] - nom[:3, 3]
        if (np.linalg.norm(d[:2]) < 0.004 and -0.004 < d[2] < overtravel_m
                and G.axis_tilt(g[:3, :3], nom[:3, :3]) < math.radians(5)):
            yaw = math.atan2(*(nom[:3, :3].T @ g[:3, :3])[[1, 0], 0])
            g = nom @ G.make_T(G.rot_z(yaw), np.zeros(3))
    # yaw: the nearest equivalent of the learned one to the part's present yaw (symmetric parts)
    R_rel = (T_base_ref[:3, :3] @ g[:3, :3]).T @ T_base_part[:3, :3]
    if part is not None and part.meshes_with and part.meshes_with in seen and "baseplate" in seen:
        T_base_plate = seen["baseplate"]
        yaw_mesh = meshing_yaw(spec, proc.target, G.invert(T_base_plate) @ seen[part.meshes_with])
        R_plate_now = T_base_plate[:3, :3].T @ T_base_part[:3, :3]
        yaw_now = math.atan2(R_plate_now[1, 0], R_plate_now[0, 0])
        yaw = nearest_congruent(yaw_now + turn_rad, yaw_mesh, 2 * math.pi / part.teeth)
        R_base_goal = T_base_plate[:3, :3] @ G.rot_z(yaw)
        g[:3, :3] = T_base_ref[:3, :3].T @ R_base_goal
    elif part is not None and part.reference is not None:
        # gears turn by whole tooth pitches (their look and collision are periodic), shafts freely
        turn = math.atan2(R_rel[1, 0], R_rel[0, 0]) + turn_rad
        pitch = 2 * math.pi / part.teeth if part.teeth else None
        g = g @ G.make_T(G.rot_z(pitch * round(turn / pitch) if pitch else turn), np.zeros(3))
    return g


def mounted_near_goal(spec: AssemblySpec, proc, mounted: list[str], T_base_goal: np.ndarray,
                      seen: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Parts already assembled, as T_goal_part (their CAD mounted poses on the observed baseplate, seen from the
    goal pose ``T_base_goal`` with the yaw the part will really have), for the pad clearance check."""
    out = {}
    if "baseplate" in seen:
        T_base_plate = seen["baseplate"]
    else:  # the reference's nominal place on the plate
        T_base_plate = seen[proc.reference] @ G.invert(spec.T_base_part_mounted(proc.reference))
    for name in mounted:
        if name != proc.target and name != proc.reference:
            out[name] = G.invert(T_base_goal) @ T_base_plate @ spec.T_base_part_mounted(name)
    return out


def tops_near_goal(spec: AssemblySpec, proc, mounted: list[str], reach_m: float = 0.0,
                   skip: tuple[str, ...] = ()) -> list[float]:
    """Heights above the seat (along the axis) of the tops of the parts mounted so far whose footprint overlaps
    the target's at the goal, grown by ``reach_m``, from the CAD chain (``skip``: parts left out)."""
    out = []
    T_plate_goal = spec.T_base_part_mounted(proc.target)
    r = part_shape(proc.target).radius_m + reach_m
    for name in mounted:
        if name == proc.target or name in skip:
            continue
        T = G.invert(T_plate_goal) @ spec.T_base_part_mounted(name)
        if np.linalg.norm(T[:2, 3]) < r + part_shape(name).radius_m:
            out.append(float(T[2, 3] + part_shape(name).height_m))
    return out


def supports(spec: AssemblySpec, proc) -> list[str]:
    """Parts of the CAD chain (besides the reference) whose top is the target's seat under its footprint:
    gear3 rests on gear2. Without them in place the target cannot be mounted: it would be let go above a seat
    that is not there (gear3 without gear2: 12 mm below where it should rest). Pinned by
    tests/reproduction/test_executor.py::test_a_gear_whose_support_failed_is_not_attempted."""
    out = []
    T_plate_goal = spec.T_base_part_mounted(proc.target)
    r = part_shape(proc.target).radius_m
    for name in spec.parts:
        if name in (proc.target, proc.reference, "baseplate"):
            continue
        T = G.invert(T_plate_goal) @ spec.T_base_part_mounted(name)
        if (np.linalg.norm(T[:2, 3]) < 0.5 * (r + part_shape(name).radius_m)
                and abs(T[2, 3] + part_shape(name).height_m) < 0.001):
            out.append(name)
    return out


def contact_heights(spec: AssemblySpec, proc, mounted: list[str]) -> tuple[float, ...]:
    """Heights above the seat of the tops of mounted neighbours that overlap the target's footprint at the
    goal (a mating gear's teeth): where the insertion may meet something besides its reference."""
    return tuple(top for top in tops_near_goal(spec, proc, mounted, skip=(proc.reference,)) if top > 0.0)


def clear_height(spec: AssemblySpec, proc, mounted: list[str], margin_m: float) -> float:
    """Height above the seat that clears the tops of the parts mounted near the goal (within the fingers'
    reach, ``FINGER_REACH_M``), with the engage margin: the transport's end and the move onto the axis stay
    above it (a shaft coming onto its axis 6 mm above the plate hits the 10 mm tall gear1 beside its hole).
    Pinned by tests/reproduction/test_executor.py::test_approach_height_clears_the_mounted_neighbours."""
    return max([0.0, *tops_near_goal(spec, proc, mounted, FINGER_REACH_M)]) + margin_m


def engage_height(proc, g: np.ndarray, margin_m: float) -> float:
    """How far above the seat the part first meets the reference (CAD of the reference near the goal axis),
    plus ``margin_m``."""
    v = part_vertices(proc.reference)
    r = part_shape(proc.target).radius_m + 0.002
    near = np.linalg.norm(v[:, :2] - g[:2, 3], axis=1) < r
    top = float(v[near, 2].max()) if np.any(near) else g[2, 3]
    return max(top - g[2, 3], 0.0) + margin_m


@dataclass(frozen=True)
class PathFloor:
    """What the transport passes over, as heights above the seat in the target's goal frame: the CAD vertices
    (``xy`` (n, 2), ``top`` (n,) with the margin) of the parts mounted so far, the baseplate and the reference
    (but where O+ goes onto it: the engage height). The carried part's bottom stays ``top`` above a vertex while
    it (grown by the fingers' reach, ``reach_m``) is over it, and the floor falls off at 45° beyond: no step at a
    footprint's edge, and the arm climbs no faster than it moves across."""

    xy: np.ndarray
    top: np.ndarray
    reach_m: float

    def height(self, xy: np.ndarray) -> float:
        """Height above the seat (m) the carried part's bottom keeps at ``xy`` (m, goal frame); 0 where free."""
        if not len(self.top):
            return 0.0
        d = np.linalg.norm(self.xy - np.asarray(xy, float)[:2], axis=1)
        return max(0.0, float(np.max(self.top - np.maximum(d - self.reach_m, 0.0))))


def path_floor(spec: AssemblySpec, proc, mounted: list[str], margin_m: float) -> PathFloor:
    """The :class:`PathFloor` for carrying ``proc.target`` with ``mounted`` assembled: a shaft carried to its hole
    past the other shaft, 55 mm tall 5 cm away, must pass above it, where the height kept at the goal only
    counts what stands within the fingers' reach (``clear_height``). Pinned by
    tests/reproduction/test_goal.py::test_the_transport_passes_above_a_mounted_shaft_beside_its_path."""
    T_plate_goal = spec.T_base_part_mounted(proc.target)
    r = part_shape(proc.target).radius_m
    xy, top = [], []
    for name in dict.fromkeys(["baseplate", proc.reference, *mounted]):
        if name == proc.target or name not in spec.parts:
            continue
        T = G.invert(T_plate_goal) @ spec.T_base_part_mounted(name)
        v = part_vertices(name) @ T[:3, :3].T + T[:3, 3]
        keep = v[:, 2] > 0.0
        if name == proc.reference:  # where O+ goes onto it is the engage height's (the insertion's) business
            keep &= np.linalg.norm(v[:, :2], axis=1) >= r + 0.002
        xy.append(v[keep, :2])
        top.append(v[keep, 2] + margin_m)
    return PathFloor(np.concatenate(xy), np.concatenate(top), r + FINGER_REACH_M)


def above_floor(T_ref_part: np.ndarray, g: np.ndarray, floor: PathFloor, approach_m: float,
                blend_m: float = 0.0) -> np.ndarray:
    """``T_ref_part`` (a transport pose of O+ in O⊥'s frame) raised along O⊥'s +Z to keep O+ ``approach_m`` above
    the goal ``g``'s seat and above the :class:`PathFloor` where it is (the demo's own descent onto the axis is
    replaced by the compliant insertion).

    ``blend_m`` > 0: the raise is a smooth maximum, h + b·ln(1 + e^((z − h)/b)), never below the floor and within
    b·ln 2 of the plain one, so a descent onto the floor brakes over about 2·b instead of stopping in one control
    period: a hard maximum stopped a 0.37 m/s descent within 17 ms (26 m/s²; the 1 kg gripper read 27 N at the
    wrist). Pinned by tests/reproduction/test_goal.py::test_a_descent_onto_the_floor_brakes_instead_of_stopping."""
    T = np.asarray(T_ref_part, float).copy()
    xy = (g[:3, :3].T @ (T[:3, 3] - g[:3, 3]))[:2]
    h = g[2, 3] + max(approach_m, floor.height(xy))
    T[2, 3] = max(T[2, 3], h) if blend_m <= 0 else h + blend_m * float(np.logaddexp(0.0, (T[2, 3] - h) / blend_m))
    return T
