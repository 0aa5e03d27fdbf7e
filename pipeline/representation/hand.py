"""The demonstrator's fingertips in a colour frame: the thumb and index tips, back-projected with depth (Eq. 3).

    >>> from pipeline.representation.hand import fingertips_in_frame
    >>> thumb, index = fingertips_in_frame(rgb, depth_m, K, uv_near)     # (3,) camera frame, or None each

The paper localises the hand with a keypoint network (HandTailor; keypoints 4 and 8 are the thumb and index
tips). Our simulated hand carries a magenta thumb tip and a cyan index tip (pipeline/sim/hand.py), so a colour
localiser finds the same two keypoints. Used by ``learn`` for the grasp (pipeline/imitation/grasp.py) and by the
tracker to follow a part hidden in the hand (pipeline/representation/carry.py). Only camera data is used.
"""

from __future__ import annotations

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


def mark_masks(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(thumb, index) mark masks (H, W) bool of a colour frame."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    return tuple(cv2.inRange(hsv, np.array(lo), np.array(hi)) > 0 for lo, hi in (THUMB_HSV, INDEX_HSV))


def fingertips_in_frame(rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, uv_near: np.ndarray,
                        radius_px: float = SEARCH_RADIUS_PX, masks: tuple | None = None,
                        ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Thumb and index tip centres (3,) in the camera frame, or None for a tip not seen (Eq. 3).
    ``masks``: :func:`mark_masks` of ``rgb`` when the caller has them already (several searches per frame)."""
    out: list[np.ndarray | None] = []
    for mask in masks if masks is not None else mark_masks(rgb):
        blob = _blob_near(mask, uv_near, radius_px)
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
