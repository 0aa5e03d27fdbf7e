"""What the executor believes during one procedure: the frames of Eq. (21), as each phase refines them.

    >>> b = Belief("gear1", T_base_ref=seen["shaft1"], goal=g, seen=seen)   # after the first look
    >>> b.T_base_tcp, b.T_part_tcp = servo.T_measured(), plan.T_part_tcp    # the part in the hand
    >>> b.tcp_pose(T_ref_part)    # Eq. (21): T_base_tcp = T_base_ref · T_ref_part · T_part_tcp

Frames are named ``T_a_b``, the pose of frame b in frame a: ``base`` the robot base, ``ref`` O⊥ (the
reference part), ``part`` O+ (the part moved), ``tcp`` the tool centre point between the pads. One name
per frame: the grasp, or the part as seen in the hand, is always ``T_part_tcp`` (the TCP in O+'s frame;
Eq. 21's T_target_tcp). Beside the Belief are the priors that turn a camera estimate into what is
believed: the part to pick stands on the table (:func:`on_table`), a held round part is centred between
the jaws (:func:`jaw_centred`) and keeps the grasp's depth (:func:`in_hand_pose`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline import geometry as G
from pipeline.reproduction.observer import snap_axis


@dataclass
class Belief:
    """The executor's estimates for one procedure (O+ = ``target``), all (4, 4) in the robot-base frame but
    ``goal`` and ``T_part_tcp``. Each phase of Algorithm 2 reads it and refines it (closed loop)."""

    target: str
    T_base_ref: np.ndarray  # O⊥ as believed: fused over the procedure, priors applied
    goal: np.ndarray  # T_ref_part at the end (goal.goal_pose: learned, refined to CAD, turned to mesh)
    seen: dict[str, np.ndarray]  # T_base_part of every part looked at; seen["baseplate"] fused over the case
    T_part_tcp: np.ndarray | None = None  # the TCP in O+'s frame: the grasp, then as seen in the hand
    T_base_tcp: np.ndarray | None = None  # the TCP (forward kinematics) when O+ was last looked at in the hand
    T_part_tcp_grasp: np.ndarray | None = None  # the grasp as executed (its depth is kept, see in_hand_pose)
    turn_rad: float = 0.0  # O+'s turn about its axis at the goal that the grasp needs (GraspPlan.goal_turn_rad)
    engage_m: float = 0.0  # above the seat where O+ first meets O⊥, plus the margin (set with the transport plan)
    approach_m: float = 0.0  # above the seat where the transport ends: clears the mounted neighbours too
    floor: object = None  # goal.PathFloor: what the transport passes over (set with the transport plan)

    @property
    def T_base_part(self) -> np.ndarray:
        """O+ now: in the hand T_base_tcp · T_part_tcp⁻¹; before the grasp as seen (on the table)."""
        if self.T_part_tcp is None or self.T_base_tcp is None:
            return self.seen[self.target]
        return self.T_base_tcp @ G.invert(self.T_part_tcp)

    @property
    def T_base_goal(self) -> np.ndarray:
        """O+ at the goal, T_base_ref · goal."""
        return self.T_base_ref @ self.goal

    @property
    def T_base_plate(self) -> np.ndarray | None:
        return self.seen.get("baseplate")

    def tcp_pose(self, T_ref_part: np.ndarray) -> np.ndarray:
        """Eq. (21): the TCP pose that puts O+ at ``T_ref_part``, T_base_ref · T_ref_part · T_part_tcp."""
        return self.T_base_ref @ T_ref_part @ self.T_part_tcp


def on_table(T_base_part: np.ndarray, radius_m: float, points: np.ndarray | None) -> np.ndarray:
    """An upright part standing on the table is not below it: its bottom (its frame's origin) is raised to the
    height of the table around it, measured in the camera's ``points`` (n, 3, base frame) in a ring 5-30 mm beyond
    the part's radius (the lowest surface there; within 2 cm of the estimate). Seen from above, a standing shaft's
    height read 10.9 mm low: grasped there, the fingertips would have gone into the table. An estimate above the
    table is kept: lowering it is what could put the fingertips into the table (a two-sided correction did, at
    483 N, in an interference case that was not traced further). Pinned by
    tests/reproduction/test_executor.py::test_a_part_standing_on_the_table_is_put_on_the_table_seen_around_it."""
    T = T_base_part
    if points is None or not len(points):
        return T
    d = np.linalg.norm(points[:, :2] - T[:2, 3], axis=1)
    z = points[(d > radius_m + 0.005) & (d < radius_m + 0.03), 2]
    if len(z) < 30:
        return T
    lo = np.percentile(z, 10)
    z_table = float(np.median(z[z < lo + 0.004]))
    if not 0.0 < z_table - T[2, 3] < 0.02:
        return T
    T = T.copy()
    T[2, 3] = z_table
    return T


def jaw_centred(T_part_tcp: np.ndarray) -> np.ndarray:
    """The symmetric jaws centre a round part between the pads: along the closing axis (Y_tcp) its axis is at
    0 (measured < 0.2 mm, tests/sim/test_robot.py); only the other two directions can slip."""
    T_tcp_part = G.invert(T_part_tcp)
    T_tcp_part[1, 3] = 0.0
    return G.invert(T_tcp_part)


def in_hand_pose(T_base_tcp: np.ndarray, T_base_part: np.ndarray, upright_prior_rad: float,
                 T_part_tcp_grasp: np.ndarray | None = None) -> np.ndarray:
    """T_part_tcp measured in the hand (before jaw centring). The part's position in the TCP frame is kept as
    observed; its axis is taken along −Z_tcp when the estimate is within ``upright_prior_rad`` of it (the parallel
    pads hold it that way), so a tilt error of the estimate does not swing the part's position.

    ``T_part_tcp_grasp``: the grasp as executed; its depth along the approach axis is kept. The fingers closed
    sideways on a part resting on the table at the planned height: it does not move along that axis (< 1 mm on
    lifting, measured) unless knocked. Seen in the hand, half hidden by the fingers, a gear's estimate slid 10 mm
    along it (the gear was then let go 16 mm above its seat); believing estimates within 6 mm of the grasp instead
    let 2 of 4 gears go off their seat on two bench layouts (0 of 2 with the grasp's depth). No test pins it."""
    T_tcp_part = snap_axis(G.invert(T_base_tcp) @ T_base_part, np.array([0.0, 0.0, -1.0]), upright_prior_rad)
    if T_part_tcp_grasp is not None:
        T_tcp_part[2, 3] = G.invert(T_part_tcp_grasp)[2, 3]
    return G.invert(T_tcp_part)
