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
Fallback (``source = "cad"``), when the fingertips are not seen in enough frames: the part's centre at
mid-height with the fingers along the part's X axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from pipeline import geometry as G

# HSV windows (OpenCV: H in [0, 180)) of the fingertip marks; saturated and bright, unlike every part
# colour (shaft2's purple has S ≈ 0.67 and H ≈ 143, outside both windows).
THUMB_HSV = ((143, 200, 60), (160, 255, 255))  # magenta, H = 150
INDEX_HSV = ((82, 200, 60), (98, 255, 255))  # cyan, H = 90
TIP_RADIUS_M = 0.0105  # radius of the fingertip marks: the camera sees their surface, the tip centre is behind it
MIN_BLOB_PX = 4
SEARCH_RADIUS_PX = 90.0  # at grasp the fingertips are at the part: ~6 px per cm at the default camera
MIN_FRAMES = 3
CLOSED_TOL_M = 0.005


@dataclass
class Grasp:
    T_target_tcp: np.ndarray  # (4, 4)
    source: str  # "hand" | "cad"
    detail: dict = field(default_factory=dict)


def _blob_near(mask: np.ndarray, uv_near: np.ndarray, radius_px: float) -> np.ndarray | None:
    """Mask (H, W) bool of the largest mark-coloured blob whose centroid is within ``radius_px`` of ``uv_near``."""
    n, lab, stats, cents = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return None
    area = stats[1:, cv2.CC_STAT_AREA]
    d = np.linalg.norm(cents[1:] - uv_near[None], axis=1)
    ok = (area >= MIN_BLOB_PX) & (d <= radius_px)
    if not ok.any():
        return None
    k = int(np.argmax(np.where(ok, area, -1)))
    return lab == k + 1


def fingertips_in_frame(rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, uv_near: np.ndarray,
                        radius_px: float = SEARCH_RADIUS_PX) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Thumb and index tip centres (3,) in the camera frame, or None for a tip not seen (Eq. 3)."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    out: list[np.ndarray | None] = []
    for lo, hi in (THUMB_HSV, INDEX_HSV):
        blob = _blob_near(cv2.inRange(hsv, np.array(lo), np.array(hi)) > 0, uv_near, radius_px)
        if blob is None:
            out.append(None)
            continue
        vs, us = np.nonzero(blob)
        d = depth_m[vs, us]
        good = d > 0
        if good.sum() < 2:
            out.append(None)
            continue
        uv = np.array([us[good].mean(), vs[good].mean()])
        p = G.backproject(K, uv, float(np.median(d[good])))
        out.append(p + TIP_RADIUS_M * p / np.linalg.norm(p))  # from the visible surface to the sphere centre
    return out[0], out[1]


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
    if len(thumbs) < MIN_FRAMES:
        g = cad_grasp(cad_height_m)
        g.detail["frames_with_both_tips"] = len(thumbs)
        return g
    thumbs, indexes = np.array(thumbs), np.array(indexes)
    aperture = np.linalg.norm(indexes - thumbs, axis=1)
    closed = aperture <= aperture.min() + CLOSED_TOL_M
    thumb, index = np.median(thumbs[closed], axis=0), np.median(indexes[closed], axis=0)
    mid = 0.5 * (thumb + index)
    T = _tcp_in_part(mid, index - thumb)
    if T is None:  # tips one above the other: no finger line across the part
        return cad_grasp(cad_height_m)
    detail = {"thumb_tip_part": thumb.tolist(), "index_tip_part": index.tolist(),
              "aperture_m": float(np.linalg.norm(index - thumb)), "frames_with_both_tips": len(thumbs),
              "frames_closed": int(closed.sum())}
    return Grasp(T, "hand", detail)
