"""Grasp pose from the demonstration (paper, Sec. IV-B): where the person's thumb and index finger held O+.

    >>> from pipeline.imitation.grasp import grasp_from_demo
    >>> g = grasp_from_demo(frames, K, T_cam_part_rest, uv_part, cad_height_m=0.012)
    >>> g.T_target_tcp, g.source            # (4, 4), "hand" or "cad"

The paper takes the hand pose at t_start from a hand-keypoint network (HandTailor's keypoints 4 and 8)
and uses the midpoint of thumb tip and index tip as the grasp point. Our simulated hand carries a
magenta thumb tip and a cyan index tip (pipeline/sim/hand.py), so a colour localiser near O+ finds the
same two keypoints in the colour image; depth back-projects them (Eq. 3). Only camera data is used.

Gripper pose (TCP frame: +Z approach, fingers along ±Y):
  * position: the fingertip midpoint, in O+'s frame;
  * approach: along O+'s assembly axis, from above (TCP +Z = −Z of the part), as the paper's robot
    grasps along the assembly direction;
  * finger line: the thumb→index direction projected onto the part's XY plane (the person pinched
    across the part, so the gripper's fingers close across it the same way).
Fallback (``source = "cad"``), when the fingertips (closed on the part) are not seen in 3 frames: the part's centre at
mid-height with the fingers along the part's X axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline import geometry as G
from pipeline.representation.hand import fingertips_in_frame

MIN_FRAMES = 3
CLOSED_TOL_M = 0.005


@dataclass
class Grasp:
    T_target_tcp: np.ndarray  # (4, 4)
    source: str  # "hand" | "cad"
    detail: dict = field(default_factory=dict)


def _tcp_in_part(mid: np.ndarray, finger_dir: np.ndarray) -> np.ndarray | None:
    z = np.array([0.0, 0.0, -1.0])  # approach along the assembly axis, from above
    y = np.asarray(finger_dir, float).copy()
    y[2] = 0.0
    if np.linalg.norm(y) < 1e-6:
        return None
    y /= np.linalg.norm(y)
    return G.make_T(np.column_stack([np.cross(y, z), y, z]), mid)


def cad_grasp(height_m: float) -> Grasp:
    """Fallback grasp annotated on the CAD: centre of the part at mid-height, fingers along the part's X."""
    T = _tcp_in_part(np.array([0.0, 0.0, 0.5 * height_m]), np.array([1.0, 0.0, 0.0]))
    return Grasp(T, "cad", {"reason": "fingertips not seen near the part"})


def grasp_from_demo(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], K: np.ndarray,
                    cad_height_m: float) -> Grasp:
    """Grasp from the frames around t_start: [(rgb, depth_m, T_cam_part (4, 4), uv_part (2,))], the part's pose
    and pixel from the tracker in that frame; ``cad_height_m`` is used only by the fallback.

    The tips are expressed in the part's frame of the same image, so frames just after the lift count too
    (the part moves rigidly with the hand). The hand is still closing before the lift, so only the frames
    whose tip distance is within ``CLOSED_TOL_M`` of the smallest one are kept (the closed grasp), and their
    median is taken (robust to a bad frame).
    """
    thumbs, indexes = [], []
    for rgb, depth, T_cam_part, uv in frames:
        th, ix = fingertips_in_frame(rgb, depth, K, uv)
        if th is not None and ix is not None:
            T_part_cam = G.invert(T_cam_part)
            thumbs.append(G.transform_points(T_part_cam, th))
            indexes.append(G.transform_points(T_part_cam, ix))
    thumbs, indexes = np.array(thumbs).reshape(-1, 3), np.array(indexes).reshape(-1, 3)
    aperture = np.linalg.norm(indexes - thumbs, axis=1)
    closed = aperture <= aperture.min(initial=np.inf) + CLOSED_TOL_M
    # the closed grasp seen in fewer than MIN_FRAMES frames is no evidence of where the hand held the part: a finger
    # line from 2 frames of a hand still closing on a gear missed its grasp in 2 of 20 execute cases
    # (tests/imitation/test_learn.py::test_grasp_from_a_closed_hand_seen_in_fewer_than_3_frames_falls_back_to_cad)
    if closed.sum() < MIN_FRAMES:
        g = cad_grasp(cad_height_m)
        g.detail.update(frames_with_both_tips=len(thumbs), frames_closed=int(closed.sum()))
        if len(thumbs):
            g.detail["reason"] = f"the closed hand seen in fewer than {MIN_FRAMES} frames"
        return g
    thumb, index = np.median(thumbs[closed], axis=0), np.median(indexes[closed], axis=0)
    mid = 0.5 * (thumb + index)
    T = _tcp_in_part(mid, index - thumb)
    if T is None:  # tips one above the other: no finger line across the part
        return cad_grasp(cad_height_m)
    detail = {"thumb_tip_part": thumb.tolist(), "index_tip_part": index.tolist(),
              "aperture_m": float(np.linalg.norm(index - thumb)), "frames_with_both_tips": len(thumbs),
              "frames_closed": int(closed.sum())}
    return Grasp(T, "hand", detail)
