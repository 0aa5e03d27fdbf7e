"""Deterministic generator for the UR5 + 2F-140-like gripper model.

    python assets/robots/generate.py            # rewrite ur5_2f140.urdf and ur5_2f140.json here
    python assets/robots/generate.py --out DIR  # write them somewhere else

Kinematics are Universal Robots' published DH parameters of the UR5 (CB3):
``T_{i-1,i}(θ_i) = Rz(θ_i) · Tz(d_i) · Tx(a_i) · Rx(α_i)``. The URDF is built so that its
``base_link`` frame *is* the DH base frame and its ``gripper_base`` frame *is* the DH flange
frame 6: link ``i`` sits at DH frame ``i-1`` turned by ``θ_i`` and the constant part
``Tz(d_i) Tx(a_i) Rx(α_i)`` becomes the origin of joint ``i+1``. Forward kinematics of the URDF
and of the DH model are therefore identical (checked in tests/sim/test_robot.py).

Link visuals and collisions are cylinders (the arm: a 1 mm collision margin does not matter
there) and boxes (the gripper: boxes collide at their true size in PyBullet, so the finger
pads grip where they are drawn). Masses are UR's; each link's centre of mass and inertia come
from its shapes at uniform density.

The gripper (modelled on a Robotiq 2F-140 on an FT-300 sensor):
  * ``ft_sensor_joint``: FIXED joint wrist_3_link → gripper_base at the flange; PyBullet's
    joint force/torque sensor on it is the wrist F/T sensor (sensor frame = flange frame).
  * two prismatic fingers sliding along ±Y of the flange, joint value = distance of the pad's
    inner face from the centre line, 0 … 70 mm each (140 mm stroke); pads are boxes with
    lateral friction 1.5 and spinning (torsional) friction 0.01 m (see PAD_SPINNING_FRICTION).
  * ``tcp``: a fixed frame between the pad centres, approach direction +Z, fingers close along Y.

``ur5_2f140.json`` carries the same numbers for pipeline/sim/robot.py (DH, limits, T_flange_tcp,
pad geometry), so the kinematic model has one source: this file.
"""

from __future__ import annotations

import argparse
import json
import math
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

HERE = Path(__file__).resolve().parent
NAME = "ur5_2f140"

# ------------------------------------------------------------------ UR5 (Universal Robots, CB3 DH table)
DH_D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
DH_A = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
LINK_MASS = (3.7, 8.393, 2.275, 1.219, 1.219, 0.1879)
BASE_MASS = 4.0
JOINT_NAMES = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
               "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
LINK_NAMES = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")
JOINT_LIMIT = (2 * math.pi, 2 * math.pi, math.pi, 2 * math.pi, 2 * math.pi, 2 * math.pi)
JOINT_VELOCITY = (math.pi,) * 6  # 180°/s
JOINT_EFFORT = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)  # N·m, UR5 data sheet
# Physical offsets of the arm's tubes along the (parallel) axes of joints 2-4, measured from the
# DH plane of the arm (the plane through the base axis): upper arm 135.85 mm, forearm 16.15 mm.
S_UPPER = 0.13585
S_FORE = 0.01615

# ------------------------------------------------------------------ gripper (2F-140-like on an FT-300)
SENSOR_R, SENSOR_H = 0.0375, 0.0375
BODY = (0.060, 0.180, 0.080)  # x, y (across the stroke), z
FINGER_Z = SENSOR_H + BODY[2]  # finger joints sit at the bottom face of the body
FINGER = (0.030, 0.012, 0.065)  # x, y thickness, z length (the finger behind its pad)
PAD = (0.022, 0.006, 0.030)  # x width, y thickness, z height; inner face at the joint value
PAD_FRICTION = 1.5
# Torsional friction of a pad's contact patch about its normal. Bullet models a contact as points: a pad
# touching gear teeth tips let a held gear pivot about the closing axis at 0.3 N on its rim (measured: a gear
# landing tooth-on-tooth on its mate tilted 6.6° in the hand and was let go tilted). A real silicone pad on a
# 10 mm rim has a patch of ~10 × 3 mm: torque ≈ μ·F·(patch size) ≈ 1 · 20 N · 3 mm = 0.06 N·m per pad. Bullet
# combines spinning frictions as s_a·μ_b + μ_a·s_b, so 0.01 m on the pad against a part's μ 0.3 gives 3 mm.
PAD_SPINNING_FRICTION = 0.01
FINGER_STROKE = 0.070  # per finger: 0 (closed, pads touch) … 70 mm
FINGER_VELOCITY = 0.10  # m/s per finger (2F-140: up to 250 mm/s closing)
FINGER_EFFORT = 125.0  # N (2F-140: 10-125 N grip force)
TCP_Z = FINGER_Z + FINGER[2] - PAD[2] / 2  # pad centre height, 15 mm above the fingertips
GRIPPER_MASS = 0.85
FINGER_MASS = 0.08

GREY = (0.78, 0.78, 0.80, 1.0)
JOINT_BLUE = (0.22, 0.30, 0.42, 1.0)
DARK = (0.15, 0.15, 0.16, 1.0)
RUBBER = (0.05, 0.05, 0.05, 1.0)


def _f(x: float) -> str:
    return f"{x:.9f}".rstrip("0").rstrip(".") if abs(x) > 5e-10 else "0"


def _vec(v) -> str:
    return " ".join(_f(float(x)) for x in v)


def _cyl(p0, p1, r: float, rgba) -> dict:
    """A cylinder of radius ``r`` between points ``p0`` and ``p1`` (link frame, metres)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    rot, _ = Rotation.align_vectors([axis / length], [[0.0, 0.0, 1.0]])
    R = rot.as_matrix()
    volume = math.pi * r * r * length
    I_local = np.diag([(3 * r * r + length * length) / 12] * 2 + [r * r / 2]) * volume
    return dict(kind="cylinder", xyz=(p0 + p1) / 2, R=R, size=(r, length), rgba=rgba, volume=volume,
                I_unit=R @ I_local @ R.T)


def _box(centre, size, rgba) -> dict:
    sx, sy, sz = size
    volume = sx * sy * sz
    I_local = np.diag([sy * sy + sz * sz, sx * sx + sz * sz, sx * sx + sy * sy]) * volume / 12
    return dict(kind="box", xyz=np.asarray(centre, float), R=np.eye(3), size=tuple(size), rgba=rgba,
                volume=volume, I_unit=I_local)


def _inertial(shapes: list[dict], mass: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass and inertia about it (link frame) of ``shapes`` at uniform density."""
    vol = sum(s["volume"] for s in shapes)
    rho = mass / vol
    com = sum(s["volume"] * s["xyz"] for s in shapes) / vol
    inertia = np.zeros((3, 3))
    for s in shapes:
        d = s["xyz"] - com
        inertia += rho * s["I_unit"] + rho * s["volume"] * (d @ d * np.eye(3) - np.outer(d, d))
    return com, inertia


def _geometry_xml(s: dict) -> str:
    if s["kind"] == "cylinder":
        return f'<cylinder radius="{_f(s["size"][0])}" length="{_f(s["size"][1])}"/>'
    return f'<box size="{_vec(s["size"])}"/>'


def _link_xml(name: str, shapes: list[dict], mass: float, friction: float | None = None,
              spinning: float | None = None) -> str:
    com, inertia = _inertial(shapes, mass)
    lines = [f'  <link name="{name}">']
    if friction is not None:
        spin = f'<spinning_friction value="{_f(spinning)}"/>' if spinning is not None else ""
        lines.append(f'    <contact><lateral_friction value="{_f(friction)}"/>{spin}</contact>')
    lines.append("    <inertial>")
    lines.append(f'      <origin xyz="{_vec(com)}" rpy="0 0 0"/>')
    lines.append(f'      <mass value="{_f(mass)}"/>')
    i = inertia
    lines.append(f'      <inertia ixx="{i[0, 0]:.6e}" ixy="{i[0, 1]:.6e}" ixz="{i[0, 2]:.6e}" '
                 f'iyy="{i[1, 1]:.6e}" iyz="{i[1, 2]:.6e}" izz="{i[2, 2]:.6e}"/>')
    lines.append("    </inertial>")
    for k, s in enumerate(shapes):
        with warnings.catch_warnings():  # pitch = ±90° for tubes along x: any roll/yaw split is exact
            warnings.simplefilter("ignore", UserWarning)
            rpy = Rotation.from_matrix(s["R"]).as_euler("xyz")  # URDF rpy: R = Rz(y) Ry(p) Rx(r)
        origin = f'<origin xyz="{_vec(s["xyz"])}" rpy="{_vec(rpy)}"/>'
        geom = _geometry_xml(s)
        lines.append(f"    <visual>{origin}<geometry>{geom}</geometry>"
                     f'<material name="{name}_{k}"><color rgba="{_vec(s["rgba"])}"/></material></visual>')
        lines.append(f"    <collision>{origin}<geometry>{geom}</geometry></collision>")
    lines.append("  </link>")
    return "\n".join(lines)


def _joint_xml(name, kind, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=None, limit=None) -> str:
    lines = [f'  <joint name="{name}" type="{kind}">',
             f'    <parent link="{parent}"/><child link="{child}"/>',
             f'    <origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/>']
    if axis is not None:
        lines.append(f'    <axis xyz="{_vec(axis)}"/>')
    if limit is not None:
        lo, hi, effort, vel = limit
        lines.append(f'    <limit lower="{_f(lo)}" upper="{_f(hi)}" effort="{_f(effort)}" velocity="{_f(vel)}"/>')
        lines.append('    <dynamics damping="0" friction="0"/>')
    lines.append("  </joint>")
    return "\n".join(lines)


def _arm_shapes() -> list[list[dict]]:
    """Shapes of base_link and links 1-6, each in its own URDF link frame (see module docstring)."""
    d1, d4, d5, d6 = DH_D[0], DH_D[3], DH_D[4], DH_D[5]
    a2, a3 = DH_A[1], DH_A[2]
    u = np.array([0.0, -1.0, 0.0])  # joint 2 axis in the shoulder link frame (Rx(π/2) maps z to -y)
    base = [_cyl((0, 0, 0), (0, 0, 0.045), 0.075, JOINT_BLUE)]
    shoulder = [_cyl((0, 0, 0.045), (0, 0, d1), 0.06, GREY),
                _cyl(np.array([0, 0, d1]) - 0.06 * u, np.array([0, 0, d1]) + (S_UPPER - 0.06) * u, 0.06, JOINT_BLUE)]
    upper = [_cyl((0, 0, S_UPPER - 0.06), (0, 0, S_UPPER + 0.06), 0.06, JOINT_BLUE),
             _cyl((0, 0, S_UPPER), (a2, 0, S_UPPER), 0.045, GREY),
             _cyl((a2, 0, S_FORE + 0.05), (a2, 0, S_UPPER + 0.05), 0.05, JOINT_BLUE)]
    fore = [_cyl((0, 0, S_FORE - 0.045), (0, 0, S_FORE + 0.05), 0.045, JOINT_BLUE),
            _cyl((0, 0, S_FORE), (a3, 0, S_FORE), 0.035, GREY),
            _cyl((a3, 0, S_FORE - 0.04), (a3, 0, d4 - 0.045), 0.04, GREY)]
    wrist1 = [_cyl((0, 0, d4 - 0.045), (0, 0, d4 + 0.045), 0.045, JOINT_BLUE)]
    wrist2 = [_cyl((0, 0, d5 - 0.045), (0, 0, d5 + 0.045), 0.045, JOINT_BLUE)]
    wrist3 = [_cyl((0, 0, 0.045), (0, 0, d6), 0.0375, GREY)]
    return [base, shoulder, upper, fore, wrist1, wrist2, wrist3]


def _finger_shapes() -> list[dict]:
    """A finger in its joint frame: +Y points away from the centre line, pad inner face at y = 0."""
    px, py, pz = PAD
    fx, fy, fz = FINGER
    return [_box((0, py + fy / 2, fz / 2), FINGER, DARK),
            _box((0, py / 2, fz - pz / 2), PAD, RUBBER)]


def urdf_text() -> str:
    parts = ['<?xml version="1.0"?>', "<!-- generated by assets/robots/generate.py; do not edit -->",
             f'<robot name="{NAME}">']
    shapes = _arm_shapes()
    parts.append(_link_xml("base_link", shapes[0], BASE_MASS))
    parent = "base_link"
    for i in range(6):
        if i == 0:
            xyz, rpy = (0, 0, 0), (0, 0, 0)
        else:  # constant part of the previous DH transform: Tz(d) Tx(a) Rx(α)
            xyz, rpy = (DH_A[i - 1], 0, DH_D[i - 1]), (DH_ALPHA[i - 1], 0, 0)
        lim = JOINT_LIMIT[i]
        parts.append(_joint_xml(JOINT_NAMES[i], "revolute", parent, LINK_NAMES[i], xyz, rpy, (0, 0, 1),
                                (-lim, lim, JOINT_EFFORT[i], JOINT_VELOCITY[i])))
        parts.append(_link_xml(LINK_NAMES[i], shapes[i + 1], LINK_MASS[i]))
        parent = LINK_NAMES[i]
    # Flange = DH frame 6 = Tz(d6) from wrist_3_link (a6 = α6 = 0). The sensor is this fixed joint.
    parts.append(_joint_xml("ft_sensor_joint", "fixed", "wrist_3_link", "gripper_base", (0, 0, DH_D[5])))
    gripper = [_cyl((0, 0, 0), (0, 0, SENSOR_H), SENSOR_R, DARK),
               _box((0, 0, SENSOR_H + BODY[2] / 2), BODY, DARK)]
    parts.append(_link_xml("gripper_base", gripper, GRIPPER_MASS))
    for side, yaw in (("left", 0.0), ("right", math.pi)):
        parts.append(_joint_xml(f"finger_{side}_joint", "prismatic", "gripper_base", f"finger_{side}",
                                (0, 0, FINGER_Z), (0, 0, yaw), (0, 1, 0),
                                (0.0, FINGER_STROKE, FINGER_EFFORT, FINGER_VELOCITY)))
        parts.append(_link_xml(f"finger_{side}", _finger_shapes(), FINGER_MASS, friction=PAD_FRICTION,
                                spinning=PAD_SPINNING_FRICTION))
    parts.append(_joint_xml("tcp_joint", "fixed", "gripper_base", "tcp", (0, 0, TCP_Z)))
    parts.append('  <link name="tcp"><inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.001"/>'
                 '<inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial></link>')
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def spec_dict() -> dict:
    """The numbers pipeline/sim/robot.py needs, written beside the URDF."""
    T_flange_tcp = np.eye(4)
    T_flange_tcp[2, 3] = TCP_Z
    return {
        "urdf": f"{NAME}.urdf",
        "dh": {"d": list(DH_D), "a": list(DH_A), "alpha": list(DH_ALPHA),
               "convention": "T_{i-1,i} = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)"},
        "joint_names": list(JOINT_NAMES),
        "lower": [-x for x in JOINT_LIMIT],
        "upper": list(JOINT_LIMIT),
        "velocity_rad_s": list(JOINT_VELOCITY),
        "effort_nm": list(JOINT_EFFORT),
        "flange_link": "gripper_base",
        "ft_joint": "ft_sensor_joint",
        "tcp_link": "tcp",
        "T_flange_tcp": T_flange_tcp.tolist(),
        "finger_joints": ["finger_left_joint", "finger_right_joint"],
        "finger_stroke_m": FINGER_STROKE,
        "finger_velocity_m_s": FINGER_VELOCITY,
        "finger_effort_n": FINGER_EFFORT,
        "pad_size_m": list(PAD),
        "pad_friction": PAD_FRICTION,
        "pad_spinning_friction_m": PAD_SPINNING_FRICTION,
        "fingertip_below_tcp_m": PAD[2] / 2,
        "gripper_body_bottom_above_tcp_m": TCP_Z - FINGER_Z,
    }


def generate(out: Path = HERE) -> None:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{NAME}.urdf").write_text(urdf_text())
    (out / f"{NAME}.json").write_text(json.dumps(spec_dict(), indent=2) + "\n")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE, help="output folder (default: assets/robots)")
    generate(ap.parse_args().out)
