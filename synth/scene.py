"""One domain-randomised scene of the assembly cell, built into a PyBullet client from one rng.

    >>> scene = build_scene(client, cfg, np.random.default_rng([seed, i]))
    >>> scene.targets        # what gets annotated: the parts present and the hand, with their bodies
    >>> scene.camera         # CameraConfig near the demo camera (eye, target, fx jittered)

Per scene (all from the rng):

    camera jitter ─► table (colour / stripes or checkerboard / mats) ─► baseplate flat on the table
      ─► some parts mounted (assembly.json poses) ─► robot (30 %, maybe holding a part)
      ─► hand holding a part in the air (some) ─► loose parts + distractors dropped (physics)
      ─► hand hovering near a part (if not holding) ─► light direction

Physics uses simple proxies (boxes and cylinders of the part's bounding size), not the parts'
convex-piece URDFs: the 50-70 boxes of a gear cost ~6 ms a step; the proxies cost ~0.05 ms, and
a detector does not care how exactly a part came to rest. Visuals are the real meshes. Mass,
friction and gravity are random, as in the paper's generator. Call :func:`build_scene` after
``p.resetSimulation`` so each image starts from an empty world (images do not depend on each
other, which makes shards and worker counts give identical images).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache

import cv2
import numpy as np
import pybullet as p
import trimesh

from pipeline import geometry as G
from pipeline.product import PART_NAMES, load_assembly
from pipeline.sim.bullet import get_base_T, set_base_T
from pipeline.sim.camera import DEFAULT_EYE, DEFAULT_TARGET, CameraConfig, look_at
from pipeline.sim.hand import TIP_RADIUS_M, Hand
from pipeline.sim.robot import UR5Robot
from pipeline.sim.scene import WORK_AREA_X, WORK_AREA_Y
from synth.config import SynthConfig

PARK = (0.0, 0.0, -20.0)  # far beyond the camera's far plane


@dataclass(frozen=True)
class PartGeometry:
    """Bounding geometry of a part in its CAD frame (metres): AABB corners and proxy size."""

    lo: np.ndarray  # (3,)
    hi: np.ndarray  # (3,)

    @property
    def radius(self) -> float:
        return float(max(np.abs(self.lo[:2]).max(), np.abs(self.hi[:2]).max()))

    @property
    def height(self) -> float:
        return float(self.hi[2] - self.lo[2])

    def corners(self) -> np.ndarray:
        """(8, 3) AABB corners in the part frame."""
        return np.array([[x, y, z] for x in (self.lo[0], self.hi[0]) for y in (self.lo[1], self.hi[1])
                         for z in (self.lo[2], self.hi[2])])


@cache
def part_geometry(name: str) -> PartGeometry:
    mesh = trimesh.load(load_assembly().parts[name].mesh, force="mesh")
    return PartGeometry(np.asarray(mesh.bounds[0], float), np.asarray(mesh.bounds[1], float))


@dataclass
class Target:
    """Something to annotate: a class name, its body ids, world points bounding it (for the ROI)."""

    name: str
    bodies: list[int]
    bound_world: np.ndarray  # (k, 3)
    T_world: np.ndarray | None = None  # part pose (link frame) for the BOP-style ground truth


@dataclass
class Scene:
    camera: CameraConfig
    light_direction: np.ndarray
    targets: list[Target]
    table: int
    others: list[int] = field(default_factory=list)  # every other body (occluders): parked for the alone renders
    robot: int | None = None
    background_rgb: np.ndarray | None = None  # (3,) base colour for the background fill (augment.py)
    notes: dict = field(default_factory=dict)  # what was drawn, for the summary


# --------------------------------------------------------------------------- colours and patterns
def _part_colours() -> np.ndarray:
    spec = load_assembly()
    return np.array([spec.parts[n].rgba[:3] for n in PART_NAMES])


def random_colour(rng: np.random.Generator, avoid_parts: bool, min_dist: float = 0.3) -> tuple[float, ...]:
    """Random RGB(A); with ``avoid_parts`` at least ``min_dist`` (RGB, 0-1) from every part colour."""
    parts = _part_colours()
    for _ in range(30):
        c = rng.uniform(0.05, 0.95, 3)
        if not avoid_parts or np.min(np.linalg.norm(parts - c, axis=1)) >= min_dist:
            break
    return (*c.tolist(), 1.0)


def _table_colour(rng: np.random.Generator) -> np.ndarray:
    hsv = np.array([[[rng.uniform(0, 180), rng.uniform(0, 160), rng.uniform(60, 240)]]], np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(float) / 255


def table_pattern(c: int, rng: np.random.Generator, base_rgb: np.ndarray) -> list[int]:
    """Stripes or a checkerboard of thin coloured boxes on the table (visual-only bodies).

    Boxes, not a texture: PyBullet's EGL plugin maps textures wrongly after ``resetSimulation``
    (every later table showed the first texture loaded in the client), which breaks determinism.
    One body per box: ``createVisualShapeArray`` with a few dozen boxes crashed PyBullet here."""
    other = np.clip(base_rgb + rng.uniform(-0.4, 0.4, 3), 0, 1)
    half_t = 0.0002  # 0.4 mm thick, on the table top; visual only (parts rest on the plane below)
    yaw = rng.uniform(-math.pi, math.pi) if rng.random() < 0.5 else 0.0
    R = G.rot_z(yaw)
    centres, halves = [], []
    if rng.random() < 0.5:  # stripes
        n = int(rng.integers(3, 13))
        w = 1.6 / n
        for k in range(0, n, 2):
            centres.append(R @ [-0.8 + (k + 0.5) * w, 0.0, 0.0])
            halves.append([0.5 * w * rng.uniform(0.4, 1.0), 0.8, half_t])
    else:  # checkerboard
        n = int(rng.integers(2, 9))
        w = 1.6 / n
        for i in range(n):
            for j in range(n):
                if (i + j) % 2 == 0:
                    centres.append(R @ [-0.8 + (i + 0.5) * w, -0.8 + (j + 0.5) * w, 0.0])
                    halves.append([0.5 * w, 0.5 * w, half_t])
    q = p.getQuaternionFromEuler([0, 0, yaw])
    return [p.createMultiBody(0, -1, _box_visual(c, half, (*other, 1.0)), [0.5 + v[0], v[1], half_t], q,
                              physicsClientId=c) for v, half in zip(centres, halves)]


# --------------------------------------------------------------------------- bodies
def _box_visual(c: int, half, rgba) -> int:
    return p.createVisualShape(p.GEOM_BOX, halfExtents=list(half), rgbaColor=list(rgba), physicsClientId=c)


def add_table(c: int, rng: np.random.Generator, cfg: SynthConfig) -> tuple[int, list[int]]:
    """The table top (collision: the plane z = 0), random colour, sometimes a pattern, sometimes 1-3 mats."""
    rgb = _table_colour(rng)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.7, 0.7, 0.001], rgbaColor=[*rgb, 1.0],
                              visualFramePosition=[0.5, 0, -0.001], physicsClientId=c)
    table = p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c), vis, physicsClientId=c)
    p.changeDynamics(table, -1, lateralFriction=float(rng.uniform(0.4, 1.0)), physicsClientId=c)
    decor = table_pattern(c, rng, rgb) if rng.random() < cfg.p_table_pattern else []
    mats = []
    for _ in range(int(rng.integers(1, 4)) if rng.random() < 0.25 else 0):
        half = [rng.uniform(0.05, 0.2), rng.uniform(0.05, 0.2), 0.001]
        xy = [rng.uniform(0.25, 0.8), rng.uniform(-0.4, 0.4)]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        q = p.getQuaternionFromEuler([0, 0, rng.uniform(-math.pi, math.pi)])
        mats.append(p.createMultiBody(0, col, _box_visual(c, half, random_colour(rng, False)), [*xy, 0.001], q,
                                      physicsClientId=c))
    return table, decor + mats


def add_part(c: int, name: str, T_world: np.ndarray, mass_kg: float, friction: float) -> int:
    """Visual mesh of the part + a box/cylinder proxy for collisions; ``mass_kg`` 0 = static."""
    spec = load_assembly().parts[name]
    g = part_geometry(name)
    centre = 0.5 * (g.lo + g.hi)
    vis = p.createVisualShape(p.GEOM_MESH, fileName=str(spec.mesh), rgbaColor=list(spec.rgba), physicsClientId=c)
    if name == "baseplate":
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=(0.5 * (g.hi - g.lo)).tolist(),
                                     collisionFramePosition=centre.tolist(), physicsClientId=c)
    else:
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=g.radius, height=g.height,
                                     collisionFramePosition=centre.tolist(), physicsClientId=c)
    body = p.createMultiBody(mass_kg, col, vis, baseInertialFramePosition=centre.tolist(), physicsClientId=c)
    p.changeDynamics(body, -1, lateralFriction=friction, rollingFriction=1e-4, spinningFriction=1e-4,
                     physicsClientId=c)
    set_base_T(body, T_world, c)
    return body


def add_distractor(c: int, rng: np.random.Generator) -> int:
    """A random box or cylinder (a tool, a cup, a box), dropped somewhere on or near the work area."""
    rgba = random_colour(rng, avoid_parts=rng.random() < 0.85)
    if rng.random() < 0.6:
        half = rng.uniform([0.008, 0.008, 0.005], [0.06, 0.05, 0.06]).tolist()
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = _box_visual(c, half, rgba)
        h = max(half)
    else:
        r, length = rng.uniform(0.008, 0.04), rng.uniform(0.01, 0.14)
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=length, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=length, rgbaColor=list(rgba), physicsClientId=c)
        h = max(r, length / 2)
    pos = [rng.uniform(WORK_AREA_X[0] - 0.08, WORK_AREA_X[1] + 0.12), rng.uniform(WORK_AREA_Y[0] - 0.08,
           WORK_AREA_Y[1] + 0.08), h + rng.uniform(0.0, 0.12)]
    q = _random_quat(rng) if rng.random() < 0.5 else p.getQuaternionFromEuler([0, 0, rng.uniform(-math.pi, math.pi)])
    body = p.createMultiBody(float(rng.uniform(0.02, 0.5)), col, vis, pos, q, physicsClientId=c)
    p.changeDynamics(body, -1, lateralFriction=float(rng.uniform(0.3, 1.0)), physicsClientId=c)
    return body


def _random_quat(rng: np.random.Generator) -> list[float]:
    q = rng.normal(size=4)
    return (q / np.linalg.norm(q)).tolist()  # xyzw, uniform on SO(3)


def _random_R(rng: np.random.Generator) -> np.ndarray:
    return np.array(p.getMatrixFromQuaternion(_random_quat(rng))).reshape(3, 3)


def _tilted_down(rng: np.random.Generator, max_tilt_rad: float) -> np.ndarray:
    """Rotation whose z axis points down within ``max_tilt_rad`` of -Z_world, random spin."""
    tilt, az, spin = rng.uniform(0, max_tilt_rad), rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi, math.pi)
    down = np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), -math.cos(tilt)])
    R = look_at(np.zeros(3), down, up=(1.0, 0.0, 0.0) if abs(down[0]) < 0.9 else (0.0, 1.0, 0.0))[:3, :3]
    return R @ G.rot_z(spin)


def held_part_T(T_world_grip: np.ndarray, name: str, rng: np.random.Generator) -> np.ndarray:
    """Pose of a part held at the grip point, approach = +Z of the grip frame, part axis back along -Z."""
    h = part_geometry(name).height
    T_grip_part = G.make_T(np.diag([1.0, -1.0, -1.0]) @ G.rot_z(rng.uniform(-math.pi, math.pi)), [0.0, 0.0, 0.5 * h])
    return T_world_grip @ T_grip_part


def _mounted_subset(rng: np.random.Generator, present: list[str]) -> list[str]:
    """Parts to show already mounted, each after its reference (baseplate first)."""
    spec = load_assembly()
    mounted = ["baseplate"]
    for name in rng.permutation([n for n in spec.default_order if n in present]).tolist() * 2:
        ref, mate = spec.parts[name].reference, spec.parts[name].meshes_with
        if name not in mounted and ref in mounted and (mate is None or mate in mounted or mate not in present) \
                and rng.random() < 0.6:
            mounted.append(name)
    return mounted[1:]


def sample_camera(rng: np.random.Generator, cfg: SynthConfig) -> CameraConfig:
    """The demo camera (camera.py's default eye/target, fx = 600 at 640 px), jittered."""
    eye = np.asarray(DEFAULT_EYE) + rng.uniform(-0.05, 0.05, 3)
    target = np.asarray(DEFAULT_TARGET) + rng.uniform([-0.05, -0.05, -0.02], [0.05, 0.05, 0.02])
    f = 600.0 * cfg.width / 640 * (1 + rng.uniform(-0.03, 0.03))
    cx = (cfg.width - 1) / 2 + rng.uniform(-0.01, 0.01) * cfg.width
    cy = (cfg.height - 1) / 2 + rng.uniform(-0.01, 0.01) * cfg.height
    return CameraConfig(width=cfg.width, height=cfg.height, fx=f, fy=f, cx=cx, cy=cy,
                        T_world_cam=look_at(eye, target), depth_noise=False)


def _robot_pose(rng: np.random.Generator, robot: UR5Robot) -> np.ndarray:
    """Joints of a random reachable TCP pose above the work area (pointing down, tilted ≤ 35°)."""
    for _ in range(20):
        pos = [rng.uniform(0.25, 0.75), rng.uniform(-0.4, 0.4), rng.uniform(0.07, 0.45)]
        q = robot.ik(G.make_T(_tilted_down(rng, math.radians(35)), pos), np.asarray(robot.cfg.q_home))
        if q is not None:
            return q
    return np.asarray(robot.cfg.q_home)


# --------------------------------------------------------------------------- the scene
def build_scene(c: int, cfg: SynthConfig, rng: np.random.Generator) -> Scene:
    """Build one randomised scene into the (empty, reset) client ``c`` and run its physics."""
    spec = load_assembly()
    g = float(rng.uniform(4.0, 15.0))  # gravity, m/s², random as in the paper
    p.setGravity(*rng.normal(0, 0.3, 2), -g, physicsClientId=c)
    p.setTimeStep(1.0 / cfg.physics_hz, physicsClientId=c)
    p.setPhysicsEngineParameter(numSolverIterations=10, physicsClientId=c)
    camera = sample_camera(rng, cfg)
    table, mats = add_table(c, rng, cfg)
    others: list[int] = list(mats)
    notes: dict = {}

    # which parts, and which of them are mounted
    if rng.random() < cfg.p_all_parts:
        present = list(PART_NAMES)
    else:
        k = int(rng.integers(1, len(PART_NAMES) + 1))
        present = sorted(rng.choice(PART_NAMES, size=k, replace=False).tolist(), key=PART_NAMES.index)
    base_flat = "baseplate" in present and rng.random() < 0.85
    T_world_base = G.make_T(G.rot_z(rng.uniform(-0.6, 0.6) if rng.random() < 0.8 else rng.uniform(-math.pi, math.pi)),
                            [rng.uniform(0.42, 0.62), rng.uniform(-0.12, 0.12), 0.0])
    mounted = _mounted_subset(rng, present) if base_flat and rng.random() < cfg.p_assembled else []
    notes["mounted"] = len(mounted)
    bodies: dict[str, int] = {}
    if base_flat:
        bodies["baseplate"] = add_part(c, "baseplate", T_world_base, 0.0, 0.6)
    for name in mounted:
        T = T_world_base @ spec.T_base_part_mounted(name)
        T = T @ G.make_T(G.rot_z(rng.normal(0, 0.02)), [0, 0, 0])  # a mounted part sits a little off nominal
        bodies[name] = add_part(c, name, T, 0.0, 0.6)
    loose = [n for n in present if n not in bodies]

    # the robot (during execution), maybe holding a part
    robot_body = None
    if rng.random() < cfg.p_robot:
        robot = UR5Robot(c)
        q = _robot_pose(rng, robot)
        holdable = [n for n in loose if n != "baseplate"]
        held = holdable[int(rng.integers(len(holdable)))] if holdable and rng.random() < cfg.p_robot_holds else None
        gap = 2 * part_geometry(held).radius + 0.002 if held else float(rng.uniform(0.0, 0.14))
        robot.reset_joints(q, finger_gap_m=min(gap, 0.14))
        robot_body = robot.body
        if held:
            T_world_tcp = robot.T_world_base @ robot.fk(q)
            bodies[held] = add_part(c, held, held_part_T(T_world_tcp, held, rng), 0.0, 0.6)
            loose.remove(held)
        notes["robot"] = 1
        others.append(robot.body)

    # the demonstrator's hand: holding a part in the air (decided now: the part is static there)
    hand = Hand(c) if rng.random() < cfg.p_hand else None
    hand_held = None
    if hand is not None:
        hand.shoulder = np.array([0.55, -0.75, 0.40]) + rng.uniform(-0.15, 0.15, 3)
        if rng.random() < 0.25:
            hand.shoulder[1] *= -1
        holdable = [n for n in loose if n != "baseplate"]
        if holdable and rng.random() < cfg.p_hand_holds:
            hand_held = holdable[int(rng.integers(len(holdable)))]
            grip = [rng.uniform(*WORK_AREA_X), rng.uniform(*WORK_AREA_Y), rng.uniform(0.04, 0.25)]
            T_world_H = G.make_T(_tilted_down(rng, math.radians(50)), grip)
            hand.set(T_world_H, 2 * part_geometry(hand_held).radius + 2 * TIP_RADIUS_M)
            bodies[hand_held] = add_part(c, hand_held, held_part_T(T_world_H, hand_held, rng), 0.0, 0.6)
            loose.remove(hand_held)

    # loose parts and distractors, dropped from random poses above the work area
    placed: list[tuple[np.ndarray, float]] = []
    for name in loose:
        geo = part_geometry(name)
        r = math.hypot(geo.hi[0] - geo.lo[0], geo.hi[1] - geo.lo[1]) / 2 if name == "baseplate" else geo.radius
        for _ in range(30):
            xy = np.array([rng.uniform(*WORK_AREA_X), rng.uniform(*WORK_AREA_Y)])
            if all(np.linalg.norm(xy - q) > r + rq for q, rq in placed):
                break
        z = rng.uniform(0.01, 0.12) + 0.06 * len(placed) * (rng.random() < 0.3)
        R = G.rot_z(rng.uniform(-math.pi, math.pi)) if rng.random() < 0.5 else _random_R(rng)
        r_sphere = 0.5 * float(np.linalg.norm(geo.hi - geo.lo))  # clear of the table in any orientation
        T = G.make_T(R, [xy[0], xy[1], z + r_sphere]) @ G.make_T(np.eye(3), -0.5 * (geo.lo + geo.hi))
        bodies[name] = add_part(c, name, T, float(rng.uniform(0.02, 1.0)), float(rng.uniform(0.2, 0.9)))
        placed.append((xy, r))
    n_distractors = int(rng.integers(0, cfg.max_distractors + 1))
    others += [add_distractor(c, rng) for _ in range(n_distractors)]
    notes["distractors"] = n_distractors
    for _ in range(int(rng.integers(*cfg.settle_steps))):
        p.stepSimulation(physicsClientId=c)

    # a hand that is not holding anything hovers near a part (or anywhere over the work area)
    if hand is not None and hand_held is None:
        anchors = [get_base_T(bodies[n], c)[:3, 3] for n in bodies]
        if anchors and rng.random() < 0.75:
            a = anchors[int(rng.integers(len(anchors)))] + np.r_[rng.normal(0, 0.03, 2), rng.uniform(0.0, 0.18)]
        else:
            a = np.array([rng.uniform(*WORK_AREA_X), rng.uniform(*WORK_AREA_Y), rng.uniform(0.02, 0.3)])
        hand.set(G.make_T(_tilted_down(rng, math.radians(60)), a), float(rng.uniform(0.02, 0.1)))
    if hand is not None:
        notes["hand"] = 1
        others.append(hand.forearm)

    targets = []
    for name in PART_NAMES:
        if name in bodies:
            T = get_base_T(bodies[name], c)
            targets.append(Target(name, [bodies[name]], G.transform_points(T, part_geometry(name).corners()), T))
    if hand is not None:
        hand_bodies = [b for b in hand.bodies() if b != hand.forearm]  # the sleeve is not the hand
        centre = hand.T_world_H[:3, 3] - 0.05 * hand.T_world_H[:3, 2]
        r = 0.09 + 0.5 * hand.aperture
        cube = np.array([[x, y, z] for x in (-r, r) for y in (-r, r) for z in (-r, r)])
        targets.append(Target("hand", hand_bodies, centre + cube))
    light = np.array([math.cos(e := rng.uniform(0.5, 1.5)) * math.cos(a := rng.uniform(-math.pi, math.pi)),
                      math.cos(e) * math.sin(a), math.sin(e)])
    return Scene(camera=camera, light_direction=light, targets=targets, table=table, others=others,
                 robot=robot_body, background_rgb=rng.uniform(0, 1, 3), notes=notes)
