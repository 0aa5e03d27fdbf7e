"""The demonstrator's visible hand and forearm (visual only: it occludes, it does not collide).

Hand frame H: origin at the grasp point (midpoint of thumb tip and index tip), +Z the approach
direction (into the part), +X from thumb tip to index tip. The palm sits behind the fingertips
(−Z) and the forearm runs from the palm towards the person's shoulder.

The fingertips carry distinct marks (thumb magenta, index cyan) so that `learn` can find them in
the colour image, as HandTailor's keypoints 4 and 8 are found in the paper.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from pipeline import geometry as G
from pipeline.sim.bullet import quat_wxyz_to_xyzw

SKIN = (0.87, 0.70, 0.58, 1.0)
SLEEVE = (0.20, 0.25, 0.35, 1.0)
THUMB_MARK = (1.0, 0.0, 1.0, 1.0)  # magenta
INDEX_MARK = (0.0, 1.0, 1.0, 1.0)  # cyan
PALM_BACK_M = 0.075  # palm centre behind the grasp point along −Z_H
FINGER_RADIUS_M = 0.008
TIP_RADIUS_M = 0.0105  # larger than the finger (8 mm) so that a coloured ring of the mark shows around it
FINGER_LENGTH_M = 0.06  # capsule length between the cap centres


def _visual_body(client: int, shape: int, radius=0.0, half=(0, 0, 0), length=0.0, rgba=SKIN) -> int:
    kw = dict(shapeType=shape, rgbaColor=rgba, physicsClientId=client)
    if shape == p.GEOM_BOX:
        kw["halfExtents"] = half
    elif shape == p.GEOM_SPHERE:
        kw["radius"] = radius
    else:
        kw.update(radius=radius, length=length)
    vis = p.createVisualShape(**kw)
    return p.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vis,
                             basePosition=[0, 0, -5], physicsClientId=client)


class Hand:
    """A kinematic hand: set its pose and finger aperture each step."""

    def __init__(self, client: int, shoulder_world=(0.55, -0.75, 0.40)):
        self.client = client
        self.shoulder = np.asarray(shoulder_world, float)
        self.palm = _visual_body(client, p.GEOM_BOX, half=(0.045, 0.012, 0.04))
        self.forearm = _visual_body(client, p.GEOM_CAPSULE, radius=0.028, length=0.20, rgba=SLEEVE)
        self.fingers = [_visual_body(client, p.GEOM_CAPSULE, radius=FINGER_RADIUS_M, length=FINGER_LENGTH_M)
                        for _ in range(2)]
        self.knuckles = _visual_body(client, p.GEOM_BOX, half=(0.03, 0.011, 0.03))  # the folded other fingers
        self.thumb_tip = _visual_body(client, p.GEOM_SPHERE, radius=TIP_RADIUS_M, rgba=THUMB_MARK)
        self.index_tip = _visual_body(client, p.GEOM_SPHERE, radius=TIP_RADIUS_M, rgba=INDEX_MARK)
        self.T_world_H = np.eye(4)
        self.aperture = 0.08
        self._placed = True  # the bodies show the last set() pose

    def bodies(self) -> list[int]:
        return [self.palm, self.forearm, *self.fingers, self.knuckles, self.thumb_tip, self.index_tip]

    def _place(self, body: int, T: np.ndarray) -> None:
        p.resetBasePositionAndOrientation(body, T[:3, 3].tolist(), quat_wxyz_to_xyzw(G.R_to_quat(T[:3, :3])),
                                          physicsClientId=self.client)

    def fingertips_world(self) -> tuple[np.ndarray, np.ndarray]:
        """Thumb-tip and index-tip centres in the world, (3,) each."""
        x = self.T_world_H[:3, 0]
        o = self.T_world_H[:3, 3]
        return o - 0.5 * self.aperture * x, o + 0.5 * self.aperture * x

    def set(self, T_world_H: np.ndarray, aperture_m: float, place: bool = True) -> None:
        """Hand frame and aperture. The hand is visual-only (no collision shapes), so a caller that sets it at
        every physics step may pass ``place=False`` and call :meth:`place` once before each render."""
        self.T_world_H = np.asarray(T_world_H, float)
        self.aperture = float(aperture_m)
        self._placed = False
        if place:
            self.place()

    def place(self) -> None:
        """Move the hand's bodies to the last :meth:`set` pose (no-op when they are there already)."""
        if self._placed:
            return
        self._placed = True
        R, o = self.T_world_H[:3, :3], self.T_world_H[:3, 3]
        x, z = R[:, 0], R[:, 2]
        palm_c = o - PALM_BACK_M * z
        self._place(self.palm, G.make_T(R, palm_c))
        self._place(self.knuckles, G.make_T(R, palm_c + 0.035 * z + 0.015 * R[:, 1]))
        thumb, index = self.fingertips_world()
        for body, tip, side in ((self.fingers[0], thumb, -1.0), (self.fingers[1], index, 1.0)):
            knuckle = palm_c + side * 0.035 * x + 0.03 * z
            # The capsule has a fixed length: put its far cap on the fingertip (whatever the aperture), so
            # the slightly larger mark sphere there stays visible; the near end disappears into the palm.
            d = tip - knuckle
            d /= np.linalg.norm(d)
            self._place(body, _capsule_T(tip - FINGER_LENGTH_M * d, tip))
        self._place(self.thumb_tip, G.make_T(np.eye(3), thumb))
        self._place(self.index_tip, G.make_T(np.eye(3), index))
        # forearm: from the wrist (behind the palm) towards the shoulder, 0.22 m long
        wrist = palm_c - 0.04 * z
        d = self.shoulder - wrist
        d /= np.linalg.norm(d)
        self._place(self.forearm, _capsule_T(wrist, wrist + 0.24 * d))

    def park(self) -> None:
        """Out of view (below the floor), until the next set()."""
        self._placed = True
        for b in self.bodies():
            p.resetBasePositionAndOrientation(b, [0, 0, -5], [0, 0, 0, 1], physicsClientId=self.client)


def _capsule_T(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose of a capsule (axis +Z in its frame) centred between a and b, axis along b − a."""
    d = b - a
    n = np.linalg.norm(d)
    z = d / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    return G.make_T(np.column_stack([x, np.cross(z, x), z]), 0.5 * (a + b))
