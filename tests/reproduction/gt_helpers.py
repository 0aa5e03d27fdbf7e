"""Test doubles for the reproduction tests (never used under pipeline/): a ground-truth observer with
controlled noise and a synthetic skill built from assembly.json and a minimum-jerk approach."""

from __future__ import annotations

import math

import numpy as np

from pipeline import geometry as G
from pipeline.imitation.dmp import CartesianDMP
from pipeline.imitation.skill import Skill, SkillProcedure
from pipeline.product import load_assembly
from pipeline.reproduction.observer import Observation

SPEC = load_assembly()


class GroundTruthObserver:
    """Reads the simulator's part poses (TESTS ONLY) and adds Gaussian noise: ``sigma_m`` per axis on the
    position, ``sigma_rad`` per axis on the rotation, and an optional fixed ``bias_m`` (3,) in the base
    frame (a calibration-like error that the same-frame relative pose largely cancels)."""

    def __init__(self, cell, sigma_m: float = 0.0, sigma_rad: float = 0.0, seed: int = 0, bias=None,
                 bias_for: set | None = None, yaw_bias: dict[str, float] | None = None):
        self.cell, self.sigma_m, self.sigma_rad = cell, sigma_m, sigma_rad
        self.yaw_bias = yaw_bias or {}  # part → a fixed turn (rad) about its own axis (a misread tooth phase)
        self.rng = np.random.default_rng(seed)
        self.bias = np.zeros(3) if bias is None else np.asarray(bias, float)
        self.bias_for = bias_for
        self.calls = 0

    def observe(self, labels, hints=None):
        self.calls += 1
        T_base_world = G.invert(self.cell.robot.T_world_base)
        out = {}
        for k in labels:
            if k not in self.cell.bodies:
                continue
            T = T_base_world @ self.cell.T_world(k)
            dR = G.rotvec_to_R(self.rng.normal(0.0, self.sigma_rad, 3))
            T = G.make_T(dR @ T[:3, :3] @ G.rot_z(self.yaw_bias.get(k, 0.0)),
                         T[:3, 3] + self.rng.normal(0.0, self.sigma_m, 3))
            if self.bias_for is None or k in self.bias_for:
                T[:3, 3] += self.bias
            out[k] = Observation(k, T, 1.0)
        return out


def min_jerk(s):
    return s**3 * (10 - 15 * s + 6 * s**2)


def synthetic_procedure(target: str, yaw_goal: float = 0.0, start_xy=(0.12, -0.10), fps: float = 30.0,
                        rng: np.random.Generator | None = None) -> SkillProcedure:
    """A demo in the reference frame: lifted start → 35 mm above the mounted pose (curved) → straight down."""
    part = SPEC.parts[target]
    g = part.T_ref_part @ G.make_T(G.rot_z(yaw_goal), np.zeros(3))
    p_goal = g[:3, 3]
    p0 = p_goal + np.array([start_xy[0], start_xy[1], 0.09])
    p_pre = p_goal + np.array([0.0, 0.0, 0.035])
    n1, n2, n3 = int(2.0 * fps), int(0.4 * fps), int(1.0 * fps)
    s1 = min_jerk(np.linspace(0, 1, n1))[:, None]
    P1 = (1 - s1) * p0 + s1 * p_pre + np.sin(np.pi * s1) * np.array([0.0, 0.0, 0.03])
    P2 = np.repeat(p_pre[None], n2, axis=0)
    s3 = min_jerk(np.linspace(0, 1, n3))[:, None]
    P3 = (1 - s3) * p_pre + s3 * p_goal
    P = np.concatenate([P1, P2[1:], P3[1:]])
    yaw0 = yaw_goal + 0.6
    yaws = np.concatenate([yaw0 + (yaw_goal - yaw0) * min_jerk(np.linspace(0, 1, n1)),
                           np.full(n2 - 1, yaw_goal), np.full(n3 - 1, yaw_goal)])
    Q = np.stack([G.R_to_quat(part.T_ref_part[:3, :3] @ G.rot_z(y)) for y in yaws])
    Q = G.quat_make_continuous(Q)
    Y = np.concatenate([P, Q], axis=1)
    T = np.arange(len(Y)) / fps
    params = CartesianDMP(n_weights=25).imitate(T, Y).to_params()
    if target.startswith("gear"):
        z = 0.005
    else:
        z = (0.045 if target == "shaft1" else 0.055) - 0.012
    ang = 0.3
    y_axis = np.array([math.cos(ang), math.sin(ang), 0.0])
    z_axis = np.array([0.0, 0.0, -1.0])
    grasp = G.make_T(np.column_stack([np.cross(y_axis, z_axis), y_axis, z_axis]), [0.0, 0.0, z])
    return SkillProcedure(target=target, reference=part.reference, t_start=0.0, t_end=float(T[-1]), goal_pose=g,
                          grasp_pose=grasp, grasp_source="cad", demo_T=T, demo_Y=Y, dmp_params=params)


def synthetic_skill(order=None) -> Skill:
    order = list(order or SPEC.default_order)
    return Skill(procedures=[synthetic_procedure(t) for t in order], fps=30.0, source="synthetic")


def mounted_layout(parts_done, T_world_plate):
    """World poses of already-assembled parts (the CAD chain on a plate at ``T_world_plate``)."""
    return {k: T_world_plate @ SPEC.T_base_part_mounted(k) for k in parts_done}


class SegmentationDetector:
    """A perfect 2-D detector (TESTS ONLY): boxes of each part from the renderer's segmentation mask of
    the frame the observer rendered last, so the real CAD tracker can run in the loop before the
    trained detector exists. The pose still comes from the tracker (colour + depth), not from the mask."""

    def __init__(self, cell):
        self.cell, self.seg = cell, None

    def __call__(self, rgb):
        from types import SimpleNamespace

        out = []
        obj = np.where(self.seg >= 0, self.seg & ((1 << 24) - 1), -1)
        for name, body in self.cell.bodies.items():
            v, u = np.nonzero(obj == body)
            if len(u) >= 20:
                out.append(SimpleNamespace(label=name, score=0.9,
                                           box=np.array([u.min(), v.min(), u.max() + 1, v.max() + 1], float)))
        return out


def tracker_observer_factory(cell):
    """CameraObserver + the real Perception (CAD tracker) with :class:`SegmentationDetector` boxes."""
    from pipeline.io.recording import CameraInfo
    from pipeline.representation.perception import Perception
    from pipeline.reproduction.observer import CameraObserver

    info = CameraInfo.from_json(cell.camera_json())
    det = SegmentationDetector(cell)
    obs = CameraObserver(cell, info, Perception(info, detect=det))
    render = cell.render

    def render_and_keep_mask(*a, **k):
        frame = render(*a, **k)
        det.seg = frame.seg
        return frame

    cell.render = render_and_keep_mask
    return obs


class ArmShadowObserver(GroundTruthObserver):
    """A GroundTruthObserver that does not see a part while the gripper is low above it (within ``radius_m``
    across and below ``below_m``): the arm between the camera and the part, as at a pre-grasp pose or after a
    retreat. Counts the views it hid in ``hidden``."""

    def __init__(self, cell, radius_m: float = 0.06, below_m: float = 0.20, **kw):
        super().__init__(cell, **kw)
        self.radius_m, self.below_m, self.hidden = radius_m, below_m, 0

    def observe(self, labels, hints=None):
        out = super().observe(labels, hints)
        tcp = (G.invert(self.cell.robot.T_world_base) @ self.cell.robot.T_world_tcp())[:3, 3]
        for k in list(out):
            d = tcp - out[k].T_base_part[:3, 3]
            if np.linalg.norm(d[:2]) < self.radius_m and d[2] < self.below_m:
                del out[k]
                self.hidden += 1
        return out
