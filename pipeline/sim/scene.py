"""Random part layouts on the table (``general``) and among distractors/occluders (``clutter``).

    >>> from pipeline.sim.scene import sample_layout
    >>> layout = sample_layout(np.random.default_rng(0), "general")
    >>> layout.T_world_part["gear0"]          # (4, 4), resting on the table, random yaw

World frame: robot base at the origin, table top at z = 0, the work area in front of the robot.
Every part starts upright (assembly axis +Z), as a person lays them out on a bench.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import trimesh

from pipeline import geometry as G
from pipeline.product import CAD_DIR, PART_NAMES

WORK_AREA_X = (0.32, 0.72)  # metres, in front of the robot
WORK_AREA_Y = (-0.36, 0.36)
BASEPLATE_X = (0.48, 0.56)  # the baseplate lies near the middle of the work area
BASEPLATE_Y = (-0.05, 0.05)
MIN_GAP_M = 0.015  # free space between footprints


def part_radius(name: str) -> float:
    """Radius of the part's footprint circle (about its z axis), from the visual mesh."""
    mesh = trimesh.load(CAD_DIR / f"{name}.obj", force="mesh")
    return float(np.max(np.linalg.norm(mesh.vertices[:, :2], axis=1)))


@dataclass
class Distractor:
    """A box or cylinder that is not a part (clutter scenario)."""

    kind: str  # "box" | "cylinder"
    size: tuple[float, float, float]  # box: half extents; cylinder: (radius, height, 0)
    rgba: tuple[float, float, float, float]
    T_world: np.ndarray


@dataclass
class Layout:
    T_world_part: dict[str, np.ndarray]
    distractors: list[Distractor] = field(default_factory=list)


def _free(xy: np.ndarray, r: float, placed: list[tuple[np.ndarray, float]]) -> bool:
    return all(np.linalg.norm(xy - q) >= r + rq + MIN_GAP_M for q, rq in placed)


def sample_layout(rng: np.random.Generator, kind: str = "general", parts=PART_NAMES,
                  max_tries: int = 2000) -> Layout:
    """Non-overlapping upright poses for ``parts``; ``kind="clutter"`` adds 4–7 distractors."""
    if kind not in ("general", "clutter"):
        raise ValueError(f"unknown layout {kind!r}; valid: general, clutter")
    placed: list[tuple[np.ndarray, float]] = []
    poses: dict[str, np.ndarray] = {}
    for name in parts:
        r = part_radius(name)
        if name == "baseplate":
            r = 0.5 * math.hypot(0.20, 0.15)
        for _ in range(max_tries):
            if name == "baseplate":
                xy = np.array([rng.uniform(*BASEPLATE_X), rng.uniform(*BASEPLATE_Y)])
                yaw = rng.uniform(-0.35, 0.35)
            else:
                xy = np.array([rng.uniform(*WORK_AREA_X), rng.uniform(*WORK_AREA_Y)])
                yaw = rng.uniform(-math.pi, math.pi)
            if _free(xy, r, placed):
                break
        else:
            raise RuntimeError(f"could not place {name} without overlap in {max_tries} tries")
        placed.append((xy, r))
        poses[name] = G.make_T(G.rot_z(yaw), [xy[0], xy[1], 0.0])
    distractors = []
    if kind == "clutter":
        for _ in range(int(rng.integers(4, 8))):
            is_box = rng.random() < 0.6
            size = ((rng.uniform(0.012, 0.03), rng.uniform(0.012, 0.03), rng.uniform(0.01, 0.04)) if is_box
                    else (rng.uniform(0.01, 0.025), rng.uniform(0.02, 0.08), 0.0))
            r = math.hypot(size[0], size[1]) if is_box else size[0]
            for _ in range(max_tries):
                xy = np.array([rng.uniform(WORK_AREA_X[0] - 0.05, WORK_AREA_X[1] + 0.05),
                               rng.uniform(WORK_AREA_Y[0] - 0.05, WORK_AREA_Y[1] + 0.05)])
                if _free(xy, r, placed):
                    break
            else:
                continue
            placed.append((xy, r))
            h = size[2] if is_box else 0.5 * size[1]
            rgba = (*rng.uniform(0.1, 0.9, 3), 1.0)
            distractors.append(Distractor("box" if is_box else "cylinder", size, tuple(rgba),
                                          G.make_T(G.rot_z(rng.uniform(-math.pi, math.pi)), [xy[0], xy[1], h])))
    return Layout(poses, distractors)


def add_distractor(client: int, d: Distractor) -> int:
    """Create a distractor body (0.1 kg box or cylinder) in a PyBullet client; returns its body id."""
    import pybullet as p

    if d.kind == "box":
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=d.size, physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=d.size, rgbaColor=d.rgba, physicsClientId=client)
    else:
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=d.size[0], height=d.size[1], physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=d.size[0], length=d.size[1], rgbaColor=d.rgba,
                                  physicsClientId=client)
    q = G.R_to_quat(d.T_world[:3, :3])
    return p.createMultiBody(0.1, col, vis, d.T_world[:3, 3].tolist(), [q[1], q[2], q[3], q[0]],
                             physicsClientId=client)

