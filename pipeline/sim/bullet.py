"""Small PyBullet helpers shared by the cell, the synthetic-data renderer and scoring.

Pitfall this module exists for: ``getBasePositionAndOrientation`` returns the pose of the base's
*centre of mass* (the URDF inertial frame), not of the URDF link frame. Parts have their link
frame at the centre of the bottom face, so every pose read or written goes through here.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from pipeline import geometry as G


def _T_from_pq_xyzw(pos, q_xyzw) -> np.ndarray:
    return G.make_T(np.array(p.getMatrixFromQuaternion(q_xyzw)).reshape(3, 3), pos)


def quat_wxyz_to_xyzw(q) -> list[float]:
    return [float(q[1]), float(q[2]), float(q[3]), float(q[0])]


def T_com_in_link(body: int, client: int = 0) -> np.ndarray:
    info = p.getDynamicsInfo(body, -1, physicsClientId=client)
    return _T_from_pq_xyzw(info[3], info[4])


def get_base_T(body: int, client: int = 0) -> np.ndarray:
    """World pose (4x4) of the base *link frame* of ``body``."""
    pos, q = p.getBasePositionAndOrientation(body, physicsClientId=client)
    return _T_from_pq_xyzw(pos, q) @ G.invert(T_com_in_link(body, client))


def set_base_T(body: int, T_world_link: np.ndarray, client: int = 0) -> None:
    """Teleport ``body`` so that its base link frame is at ``T_world_link``."""
    T_com = np.asarray(T_world_link, float) @ T_com_in_link(body, client)
    q = G.R_to_quat(T_com[:3, :3])
    p.resetBasePositionAndOrientation(body, T_com[:3, 3].tolist(), quat_wxyz_to_xyzw(q),
                                      physicsClientId=client)


def load_urdf_at(path, T_world_link: np.ndarray, client: int = 0, fixed: bool = False) -> int:
    """Load a URDF and place its base link frame at ``T_world_link``."""
    body = p.loadURDF(str(path), useFixedBase=fixed, physicsClientId=client)
    set_base_T(body, T_world_link, client)
    return body
