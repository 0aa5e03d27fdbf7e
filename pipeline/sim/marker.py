"""The calibration board in the simulated cell: an ArUco grid board (``pipeline.reproduction.calibrate.BOARD``)
on a bracket fixed to the gripper, as a person would screw one on for a hand–eye calibration.

    >>> board = mount_board(cell)      # returns the body; it moves with the TCP (a fixed constraint)

The board is a textured quad (an OBJ written beside its texture, the texture OpenCV's own drawing of the board), a
visual body without mass or collision shape that follows the TCP link at the end of every control period (a
constraint to a massless body fought the arm's motors and left it short of its targets by up to 40°).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pybullet as p

from pipeline import geometry as G
from pipeline.reproduction.calibrate import BOARD
from pipeline.sim.bullet import set_base_T

_TEXTURE_PX = 1024  # the texture's side (a power of two: PyBullet's renderers crop other sizes)
_MARGIN_M = 0.01  # white border around the markers


def board_T_tcp(normal_tcp=(0.866, 0.0, -0.5), offset_tcp_m=(0.15, 0.0, 0.06)) -> np.ndarray:
    """T_tcp_board of the bracket: the board's centre ``offset_tcp_m`` from the TCP (beside the fingers), its face
    (+z) along ``normal_tcp`` (sideways and 30° up for a TCP pointing down)."""
    z = np.asarray(normal_tcp, float) / np.linalg.norm(normal_tcp)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return G.make_T(np.stack([x, np.cross(z, x), z], axis=1), offset_tcp_m)


def _assets(folder: Path) -> tuple[Path, Path]:
    import cv2

    side = BOARD.side_m + 2 * _MARGIN_M
    px = _TEXTURE_PX
    img = BOARD.cv_board().generateImage((px, px), marginSize=int(round(px * _MARGIN_M / side)))
    png, obj = folder / "board.png", folder / "board.obj"
    cv2.imwrite(str(png), cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    h = side / 2
    obj.write_text(f"v {-h} {-h} 0\nv {h} {-h} 0\nv {h} {h} 0\nv {-h} {h} 0\n"
                   "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\nf 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n")
    return png, obj


def mount_board(cell, T_tcp_board: np.ndarray | None = None) -> int:
    """Add the board to ``cell`` fixed to the robot's TCP link; returns its body id."""
    T_tcp_board = board_T_tcp() if T_tcp_board is None else np.asarray(T_tcp_board, float)
    c, robot = cell.client, cell.robot
    with tempfile.TemporaryDirectory() as tmp:
        png, obj = _assets(Path(tmp))
        vis = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), physicsClientId=c)
        tex = p.loadTexture(str(png), physicsClientId=c)
    body = p.createMultiBody(0.0, -1, vis, physicsClientId=c)
    p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=c)

    def follow() -> None:  # the bracket is rigid: the board is where the TCP link puts it, every control period
        set_base_T(body, robot.link_T_world(robot.tcp_link) @ T_tcp_board, c)

    follow()
    robot.add_control_hook(follow)
    return body
