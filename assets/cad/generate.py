"""Deterministic CAD generator for the seven-part shaft-and-gear product.

    python assets/cad/generate.py            # rewrite meshes, URDFs and assembly.json here
    python assets/cad/generate.py --out DIR  # write them somewhere else

Modelled on the Siemens Robot Learning Challenge gear set. Everything is in metres; each part's
frame has its origin at the centre of its bottom face and +Z along its assembly axis.

Per part this writes
  <part>.obj            visual mesh (watertight, one body)
  <part>.urdf           mass, inertia (from the mesh and a density), colour, the visual mesh,
                        and collision made of exact primitives (boxes, cylinders)

Why primitives: PyBullet gives every convex-hull mesh a 1 mm collision margin that
``changeDynamics(collisionMargin=)`` does not reach inside a compound (measured: a gear with a
0.5 mm bore clearance then sits on top of its peg), while boxes and cylinders collide at their
true size (measured within 0.03 mm); URDF cylinders also become margin-padded hulls. So all
collision is boxes: bores and holes are rings of tangential boxes, teeth are two stacked boxes
inscribed in the trapezoidal tooth, shafts and the peg are 12-gon prisms made of 6 boxes.
and ``assembly.json`` (mounting tree, mounted poses, clearances, default order).

Clearances (documented in assembly.json too):
  * radial clearance shaft/peg ↔ gear bore and shaft ↔ plate hole: ``RADIAL_CLEARANCE`` = 0.5 mm
  * circumferential backlash between meshing teeth at the pitch circle: ``BACKLASH`` = 0.6 mm
These are the smallest values with which PyBullet's convex-hull contacts (their collision margin
is a fraction of a millimetre) let an aligned part drop in, while a gear turned by half a tooth
pitch lands tooth-on-tooth and stays ≥ 5 mm high (see tests/assets/test_cad.py).

Lead-in chamfers (collision only, ``CHAMFER`` = 1 mm at 45°): the plate's holes and the gears' bores
widen at their entry, the shafts' ends and the peg's top narrow, each chamfer a ring of 12 boxes
tilted by 45° (rpy pitch) whose inner faces form a 12-sided frustum. With them a part up to ~2 mm off
the axis is pushed onto it by the contact (what the robot's F/T-guided insertion follows); without
them a shaft 1 mm off lands flat on the rim (measured). The visual meshes have no chamfers (1 mm, below
what the tracker resolves). Bottom-face chamfers start 0.05 mm above the face so that they do not
rest on the table (every resting box adds contacts to each physics step).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely.geometry as sg
import shapely.ops as so
import trimesh

HERE = Path(__file__).resolve().parent

# ------------------------------------------------------------------ product parameters (metres)
PLATE_SIZE = (0.20, 0.15, 0.012)  # x, y, thickness
HOLE_DEPTH = 0.010  # blind holes for the shafts: bottom at z = 0.002
MODULE = 0.002  # gear module m
PRESSURE_ANGLE = math.radians(20.0)
GEAR_THICKNESS = 0.010
RADIAL_CLEARANCE = 0.0003  # gear bore ↔ shaft or peg
# Lead-in chamfers (45°, collision only): hole and bore entries widen by CHAMFER, shaft and peg ends
# narrow by CHAMFER, so a part up to ~2 mm off the axis is guided in by the contact forces (the
# robot's F/T-guided insertion moves along them); without them 1 mm off lands flat on the rim.
CHAMFER = 0.001
LIFT_M = 0.00005  # a chamfer on a bottom face starts this far above it (it must not rest on the table)
HOLE_CLEARANCE = 0.0002  # shaft ↔ plate hole (a snug fit so a shaft stands upright)
BACKLASH = 0.0006
PEG_DIAMETER = 0.012
PEG_HEIGHT = 0.015  # above the plate top
SHAFT1 = dict(diameter=0.012, length=0.045)
SHAFT2 = dict(diameter=0.014, length=0.055)
TEETH = dict(gear0=30, gear1=20, gear2=30, gear3=24)
CENTRE_DISTANCE = 0.5 * MODULE * (TEETH["gear0"] + TEETH["gear1"])  # 50 mm, also gear1–gear2
SHAFT2_ANGLE = math.radians(40.0)  # direction shaft1 → shaft2 in the plate frame
DENSITY = dict(aluminium=2700.0, steel=7850.0, pom=1410.0)
ARC_SEGMENTS = 48  # polygon segments of a full circle (visual meshes)
BORE_WEDGES = 12  # boxes in the ring around a bore or hole (a 12-gon circumscribing the circle)
SHAFT_SIDES = 12  # shafts and the peg are 12-gon prisms (6 boxes)

COLOURS = {  # distinct plain colours (RGBA), chosen far apart in hue for detection and tracking
    "baseplate": (0.55, 0.58, 0.62, 1.0),
    "shaft1": (0.95, 0.55, 0.10, 1.0),
    "shaft2": (0.60, 0.25, 0.75, 1.0),
    "gear0": (0.85, 0.15, 0.15, 1.0),
    "gear1": (0.15, 0.70, 0.25, 1.0),
    "gear2": (0.15, 0.35, 0.90, 1.0),
    "gear3": (0.95, 0.85, 0.10, 1.0),
}
PARTS = tuple(COLOURS)
DEFAULT_ORDER = ("gear0", "shaft1", "gear1", "shaft2", "gear2", "gear3")


def _layout() -> dict[str, np.ndarray]:
    """Axis positions (x, y) on the plate: peg (gear0), shaft1 hole, shaft2 hole."""
    c0 = np.array([-0.055, -0.020])
    c1 = c0 + np.array([CENTRE_DISTANCE, 0.0])
    c2 = c1 + CENTRE_DISTANCE * np.array([math.cos(SHAFT2_ANGLE), math.sin(SHAFT2_ANGLE)])
    return {"peg": c0, "shaft1": c1, "shaft2": c2}


# ------------------------------------------------------------------ 2-D profiles
def _circle(radius: float, centre=(0.0, 0.0), n: int = ARC_SEGMENTS) -> sg.Polygon:
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return sg.Polygon(np.c_[centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)])


def _tooth(z: int, k: int) -> sg.Polygon:
    """Trapezoidal tooth k of a z-tooth gear (straight flanks at the pressure angle)."""
    r_p = 0.5 * MODULE * z
    r_a, r_f = r_p + MODULE, r_p - 1.25 * MODULE
    s_half = 0.25 * math.pi * MODULE - 0.25 * BACKLASH  # half tooth thickness at the pitch circle

    def half(r: float) -> float:
        return s_half - (r - r_p) * math.tan(PRESSURE_ANGLE)

    r_in = r_f - 0.3 * MODULE  # reach into the body so the union is one piece
    local = np.array([[r_in, -half(r_f)], [r_a, -half(r_a)], [r_a, half(r_a)], [r_in, half(r_f)]])
    phi = 2 * math.pi * k / z  # tooth k is centred on angle 2πk/z in the gear frame
    c, s = math.cos(phi), math.sin(phi)
    return sg.Polygon(local @ np.array([[c, s], [-s, c]]))


@dataclass(frozen=True)
class Primitive:
    """A collision box in the part frame: full extents ``size`` (x, y, z), centred at ``xyz``,
    tilted by ``pitch`` about its y axis, then turned by ``yaw`` about +Z. (Only boxes: see
    :func:`_solid_polygon_prism`.)"""

    kind: str
    size: tuple[float, ...]
    xyz: tuple[float, float, float]
    yaw: float = 0.0
    pitch: float = 0.0  # about the box's own y axis, before the yaw (URDF rpy = 0, pitch, yaw)


def _ring_of_boxes(centre, r_in: float, r_out: float, z0: float, z1: float,
                   n: int) -> list[Primitive]:
    """Annulus r_in..r_out as n tangential boxes: their inner faces circumscribe the hole circle
    (so the opening is never smaller than r_in) and their outer corners stay within r_out."""
    r_face = r_out * math.cos(math.pi / n)
    half_len = r_face * math.tan(math.pi / n)
    out = []
    for i in range(n):
        a = 2 * math.pi * i / n
        rc = 0.5 * (r_in + r_face)
        out.append(Primitive("box", (r_face - r_in, 2 * half_len, z1 - z0),
                             (centre[0] + rc * math.cos(a), centre[1] + rc * math.sin(a),
                              0.5 * (z0 + z1)), a))
    return out


def _solid_polygon_prism(centre, radius: float, z0: float, z1: float, n: int) -> list[Primitive]:
    """A regular n-gon prism (vertices on ``radius``) as n/2 full-width boxes turned by 2π/n.

    URDF cylinders become convex hulls with a 1 mm margin in PyBullet, so shafts and the peg are
    built from boxes, which collide at their true size."""
    r_face = radius * math.cos(math.pi / n)
    half_len = r_face * math.tan(math.pi / n)
    return [Primitive("box", (2 * r_face, 2 * half_len, z1 - z0),
                      (centre[0], centre[1], 0.5 * (z0 + z1)), 2 * math.pi * i / n)
            for i in range(n // 2)]


def _chamfer_ring(centre, r_edge: float, z_edge: float, c: float, inward: bool, up: bool,
                  n: int) -> list[Primitive]:
    """A 45° chamfer of depth ``c`` as n square boxes tilted by 45° (diamonds in the r-z plane).

    The chamfer face runs from (r_edge, z_edge) to (r_edge ± c, z_edge ± c): for a hole or bore
    (``inward=False``: material outside) it widens the opening by c at the face z_edge; for a solid
    end (``inward=True``) it narrows the end by c. ``up``: the free face lies above the chamfer
    (a hole's top entry, a shaft's top end) or below it. Each diamond's chamfer face is one facet
    of an n-sided pyramid frustum; the rest of the diamond lies inside material that other boxes
    already fill, so the opening is never smaller than the straight part's."""
    s = c * math.sqrt(2.0)
    dz = -c if up else c  # from the free face into the part
    if inward:  # solid: the diamond's outer vertex on the n-gon's face plane
        r_face = r_edge * math.cos(math.pi / n)
        rc, half_len = r_face - c, r_face * math.tan(math.pi / n)
    else:  # opening: longer boxes only reach further into material, never into the opening
        rc, half_len = r_edge + c, (r_edge + 2 * c) * math.tan(math.pi / n)
    zc = z_edge + dz
    out = []
    for i in range(n):
        a = 2 * math.pi * i / n
        out.append(Primitive("box", (s, 2 * half_len, s), (centre[0] + rc * math.cos(a),
                                                           centre[1] + rc * math.sin(a), zc), a, math.pi / 4))
    return out


def _rectangles_minus_squares(x0, y0, x1, y1, squares) -> list[tuple[float, float, float, float]]:
    """Axis-aligned rectangle minus disjoint axis-aligned squares, as rectangles (vertical strips
    at every square edge, each strip cut around the squares it crosses)."""
    xs = sorted({x0, x1, *[v for sq in squares for v in (sq[0], sq[2])]})
    rects = []
    for xa, xb in zip(xs[:-1], xs[1:]):
        inside = sorted((sq for sq in squares if sq[0] <= xa and sq[2] >= xb), key=lambda q: q[1])
        ya = y0
        for sq in inside:
            if sq[1] > ya:
                rects.append((xa, ya, xb, sq[1]))
            ya = sq[3]
        if y1 > ya:
            rects.append((xa, ya, xb, y1))
    return rects


def _box(xa, ya, xb, yb, z0, z1) -> Primitive:
    return Primitive("box", (xb - xa, yb - ya, z1 - z0), (0.5 * (xa + xb), 0.5 * (ya + yb), 0.5 * (z0 + z1)))


def _prism(poly: sg.Polygon, z0: float, z1: float) -> trimesh.Trimesh:
    mesh = trimesh.creation.extrude_polygon(poly, height=z1 - z0)
    mesh.apply_translation([0.0, 0.0, z0])
    return mesh


def _cylinder(radius: float, z0: float, z1: float, centre=(0.0, 0.0)) -> trimesh.Trimesh:
    return _prism(_circle(radius, centre), z0, z1)


# ------------------------------------------------------------------ parts
@dataclass
class PartGeometry:
    name: str
    visual: trimesh.Trimesh
    collision: list[Primitive]  # exact primitives (no convex-hull margin)
    material: str


def _gear(name: str) -> PartGeometry:
    z = TEETH[name]
    r_p = 0.5 * MODULE * z
    r_f = r_p - 1.25 * MODULE
    shaft_d = SHAFT2["diameter"] if name in ("gear2", "gear3") else PEG_DIAMETER
    r_bore = 0.5 * shaft_d + RADIAL_CLEARANCE
    root = _circle(r_f, n=max(ARC_SEGMENTS, 2 * z))
    teeth = [_tooth(z, k) for k in range(z)]
    profile = so.unary_union([root, *teeth]).difference(_circle(r_bore, n=ARC_SEGMENTS))
    visual = _prism(profile, 0.0, GEAR_THICKNESS)
    # Collision: a ring of boxes for the body, and two stacked boxes per tooth inscribed in the
    # trapezoid (full thickness at the pitch circle below it, tip thickness above it), so the
    # collision tooth is never fatter than the visual one and the backlash is kept. (One narrow box
    # per tooth was tried: tips then slide off each other and a gear half a pitch off seats.)
    # Bore: the body ring open to r_bore + CHAMFER over the full thickness, an inner ring down to r_bore
    # from CHAMFER up, and the 45° lead-in between (the gear goes down onto its shaft: the entry is the
    # bottom face). The lead-in starts LIFT_M above the bottom face so that only the body ring touches
    # the table, as before the chamfer (each box on the table costs contacts at every physics step).
    r_inner_out = (r_bore + CHAMFER + 0.0005) / math.cos(math.pi / BORE_WEDGES)
    collision = (_ring_of_boxes((0.0, 0.0), r_bore + CHAMFER, r_f, 0.0, GEAR_THICKNESS, BORE_WEDGES)
                 + _ring_of_boxes((0.0, 0.0), r_bore, r_inner_out, CHAMFER, GEAR_THICKNESS, BORE_WEDGES)
                 + _chamfer_ring((0.0, 0.0), r_bore, LIFT_M, CHAMFER, inward=False, up=False, n=BORE_WEDGES))
    r_a = r_p + MODULE
    r_in = r_f * math.cos(math.pi / BORE_WEDGES) - 0.2 * MODULE
    s_pitch = 0.5 * math.pi * MODULE - 0.5 * BACKLASH
    s_tip = s_pitch - 2 * MODULE * math.tan(PRESSURE_ANGLE)
    for k in range(z):
        phi = 2 * math.pi * k / z
        for ra, rb, width in ((r_in, r_p, s_pitch), (r_p, r_a, s_tip)):
            rc = 0.5 * (ra + rb)
            # Full-height teeth: with teeth lifted off the bottom face (2x faster stepping) the gear
            # spins too freely on the plate and a half-pitch-off mate slides in (measured).
            collision.append(Primitive("box", (rb - ra, width, GEAR_THICKNESS),
                                       (rc * math.cos(phi), rc * math.sin(phi), 0.5 * GEAR_THICKNESS), phi))
    return PartGeometry(name, visual, collision, "pom" if name == "gear3" else "aluminium")


def _shaft(name: str) -> PartGeometry:
    spec = SHAFT1 if name == "shaft1" else SHAFT2
    r = 0.5 * spec["diameter"]
    mesh = _cylinder(r, 0.0, spec["length"])
    # Both ends chamfered: the bottom goes into the plate, the top into a gear's bore.
    L, c = spec["length"], CHAMFER
    prims = (_solid_polygon_prism((0.0, 0.0), r, c, L - c, SHAFT_SIDES)
             + _solid_polygon_prism((0.0, 0.0), r - c, 0.0, L, SHAFT_SIDES)
             + _chamfer_ring((0.0, 0.0), r, LIFT_M, c, inward=True, up=False, n=SHAFT_SIDES)
             + _chamfer_ring((0.0, 0.0), r, L, c, inward=True, up=True, n=SHAFT_SIDES))
    return PartGeometry(name, mesh, prims, "steel")


def _baseplate() -> PartGeometry:
    sx, sy, th = PLATE_SIZE
    lay = _layout()
    holes = {k: (lay[k], 0.5 * d + HOLE_CLEARANCE)
             for k, d in (("shaft1", SHAFT1["diameter"]), ("shaft2", SHAFT2["diameter"]))}
    z_hole = th - HOLE_DEPTH
    rect = sg.box(-sx / 2, -sy / 2, sx / 2, sy / 2)
    # Visual: plate with blind holes + peg.
    top = rect
    for c, r in holes.values():
        top = top.difference(_circle(r, c))
    parts = [_prism(rect, 0.0, z_hole), _prism(top, z_hole, th),
             _cylinder(0.5 * PEG_DIAMETER, th, th + PEG_HEIGHT, lay["peg"])]
    visual = trimesh.boolean.union(parts, engine="manifold")
    # Collision: bottom slab; in the top layer a ring of boxes in a square cell around each hole
    # (inner square |x|,|y| < b fully covered by the ring since r_out ≥ b·√2), a frame of four
    # boxes to the cell's edge, rectangles for the rest; the peg as a cylinder.
    pieces = [_box(-sx / 2, -sy / 2, sx / 2, sy / 2, 0.0, z_hole)]
    squares = []
    for c, r in holes.values():
        b, a = r + 1.5e-3, r + 6e-3
        r_ring = b * math.sqrt(2) / math.cos(math.pi / BORE_WEDGES) + 1e-4
        pieces += _ring_of_boxes(c, r, r_ring, z_hole, th - CHAMFER, BORE_WEDGES)
        pieces += _ring_of_boxes(c, r + CHAMFER, r_ring, th - CHAMFER, th, BORE_WEDGES)
        pieces += _chamfer_ring(c, r, th, CHAMFER, inward=False, up=True, n=BORE_WEDGES)
        x, y = c
        pieces += [_box(x - a, y - a, x + a, y - b, z_hole, th), _box(x - a, y + b, x + a, y + a, z_hole, th),
                   _box(x - a, y - b, x - b, y + b, z_hole, th), _box(x + b, y - b, x + a, y + b, z_hole, th)]
        squares.append((x - a, y - a, x + a, y + a))
    pieces += [_box(*rc, z_hole, th) for rc in _rectangles_minus_squares(-sx / 2, -sy / 2, sx / 2, sy / 2, squares)]
    r_peg, top = 0.5 * PEG_DIAMETER, th + PEG_HEIGHT
    pieces += _solid_polygon_prism(lay["peg"], r_peg, th, top - CHAMFER, SHAFT_SIDES)
    pieces += _solid_polygon_prism(lay["peg"], r_peg - CHAMFER, th, top, SHAFT_SIDES)
    pieces += _chamfer_ring(lay["peg"], r_peg, top, CHAMFER, inward=True, up=True, n=SHAFT_SIDES)
    return PartGeometry("baseplate", visual, pieces, "aluminium")


def build_parts() -> dict[str, PartGeometry]:
    parts = {"baseplate": _baseplate(), "shaft1": _shaft("shaft1"), "shaft2": _shaft("shaft2")}
    for g in ("gear0", "gear1", "gear2", "gear3"):
        parts[g] = _gear(g)
    return parts


# ------------------------------------------------------------------ assembly specification
def _yaw_T(x: float, y: float, z: float, yaw: float) -> list[list[float]]:
    c, s = math.cos(yaw), math.sin(yaw)
    T = [[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z], [0.0, 0.0, 0.0, 1.0]]
    return [[round(v, 12) + 0.0 for v in row] for row in T]


def meshing_yaw(z_a: int, yaw_a: float, c_a, z_b: int, c_b) -> float:
    """Yaw of gear b (z_b teeth, centre c_b) that meshes with gear a (tooth k at yaw_a + 2πk/z_a).

    On the line of centres, the arc position of gear a from its nearest tooth centre is s_a;
    moving counter-clockwise on a is moving clockwise on b at the contact, and a tooth must
    face a gap, so s_b = p/2 − s_a (mod the circular pitch p = πm).
    """
    d = np.asarray(c_b, float) - np.asarray(c_a, float)
    theta_ab = math.atan2(d[1], d[0])
    pitch_a = 2 * math.pi / z_a
    s_a = 0.5 * MODULE * z_a * ((theta_ab - yaw_a) % pitch_a)
    s_b = (0.5 * math.pi * MODULE - s_a) % (math.pi * MODULE)
    return (theta_ab + math.pi - s_b / (0.5 * MODULE * z_b)) % (2 * math.pi / z_b)


def assembly_spec() -> dict:
    lay = _layout()
    th = PLATE_SIZE[2]
    z_shaft = th - HOLE_DEPTH
    c0, c1, c2 = lay["peg"], lay["shaft1"], lay["shaft2"]
    yaw0 = math.atan2(*(c1 - c0)[::-1]) % (2 * math.pi / TEETH["gear0"])  # a tooth faces shaft1
    yaw1 = meshing_yaw(TEETH["gear0"], yaw0, c0, TEETH["gear1"], c1)
    yaw2 = meshing_yaw(TEETH["gear1"], yaw1, c1, TEETH["gear2"], c2)
    z_gear_on_shaft = th - z_shaft  # gears rest on the plate top; shafts stand in 8 mm holes
    parts = {
        "baseplate": {"reference": None, "T_ref_part": None},
        "gear0": {"reference": "baseplate", "T_ref_part": _yaw_T(*c0, th, yaw0),
                  "meshes_with": None, "teeth": TEETH["gear0"]},
        "shaft1": {"reference": "baseplate", "T_ref_part": _yaw_T(*c1, z_shaft, 0.0)},
        "gear1": {"reference": "shaft1", "T_ref_part": _yaw_T(0.0, 0.0, z_gear_on_shaft, yaw1),
                  "meshes_with": "gear0", "teeth": TEETH["gear1"]},
        "shaft2": {"reference": "baseplate", "T_ref_part": _yaw_T(*c2, z_shaft, 0.0)},
        "gear2": {"reference": "shaft2", "T_ref_part": _yaw_T(0.0, 0.0, z_gear_on_shaft, yaw2),
                  "meshes_with": "gear1", "teeth": TEETH["gear2"]},
        "gear3": {"reference": "shaft2",
                  "T_ref_part": _yaw_T(0.0, 0.0, z_gear_on_shaft + GEAR_THICKNESS, 0.0),
                  "meshes_with": None, "teeth": TEETH["gear3"]},
    }
    return {
        "version": 1,
        "units": "metres",
        "assembly_axis": [0.0, 0.0, 1.0],
        "frame_convention": "origin at the centre of the part's bottom face, +Z = assembly axis",
        "default_order": list(DEFAULT_ORDER),
        "gear_module_m": MODULE,
        "clearances_m": {
            "radial_shaft_bore": RADIAL_CLEARANCE,
            "radial_shaft_hole": HOLE_CLEARANCE,
            "tooth_backlash_at_pitch": BACKLASH,
        },
        "lead_in_chamfer_m": CHAMFER,
        "parts": parts,
    }


# ------------------------------------------------------------------ writers
def _inertial(geom: PartGeometry) -> tuple[float, np.ndarray, np.ndarray]:
    rho = DENSITY[geom.material]
    mesh = geom.visual
    mass = float(mesh.volume * rho)
    com = np.asarray(mesh.center_mass, float)
    inertia = np.asarray(mesh.moment_inertia, float) * rho  # about the centre of mass
    return mass, com, inertia


def _collision_xml(prims: list[Primitive]) -> str:
    rows = []
    for p in prims:
        geom = f'<box size="{p.size[0]:.7f} {p.size[1]:.7f} {p.size[2]:.7f}"/>'
        xyz = " ".join(f"{v:.7f}" for v in p.xyz)
        rows.append(f'    <collision><origin xyz="{xyz}" rpy="0 {p.pitch:.9f} {p.yaw:.9f}"/>'
                    f"<geometry>{geom}</geometry></collision>")
    return "\n".join(rows)


def _urdf(name: str, mass: float, com, inertia, rgba, prims: list[Primitive]) -> str:
    ixx, iyy, izz = inertia[0, 0], inertia[1, 1], inertia[2, 2]
    ixy, ixz, iyz = inertia[0, 1], inertia[0, 2], inertia[1, 2]
    colour = " ".join(f"{c:.3f}" for c in rgba)
    collisions = _collision_xml(prims)
    return f"""<?xml version="1.0"?>
<!-- generated by assets/cad/generate.py; do not edit -->
<robot name="{name}">
  <link name="{name}">
    <contact><lateral_friction value="0.3"/><rolling_friction value="0.0001"/></contact>
    <inertial>
      <origin xyz="{com[0]:.7f} {com[1]:.7f} {com[2]:.7f}" rpy="0 0 0"/>
      <mass value="{mass:.6f}"/>
      <inertia ixx="{ixx:.4e}" ixy="{ixy:.4e}" ixz="{ixz:.4e}" iyy="{iyy:.4e}" iyz="{iyz:.4e}" izz="{izz:.4e}"/>
    </inertial>
    <visual>
      <geometry><mesh filename="{name}.obj" scale="1 1 1"/></geometry>
      <material name="{name}_colour"><color rgba="{colour}"/></material>
    </visual>
{collisions}
  </link>
</robot>
"""


def generate(out: Path = HERE) -> dict[str, Path]:
    """Write every part and ``assembly.json`` into ``out``; returns the URDF paths."""
    out.mkdir(parents=True, exist_ok=True)
    urdfs = {}
    for name, geom in build_parts().items():
        geom.visual.export(out / f"{name}.obj", include_normals=False)
        mass, com, inertia = _inertial(geom)
        (out / f"{name}.urdf").write_text(_urdf(name, mass, com, inertia, COLOURS[name], geom.collision))
        urdfs[name] = out / f"{name}.urdf"
    spec = assembly_spec()
    spec["colours_rgba"] = {k: list(v) for k, v in COLOURS.items()}
    (out / "assembly.json").write_text(json.dumps(spec, indent=2) + "\n")
    return urdfs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE, help="output folder (default: this folder)")
    args = ap.parse_args()
    for name, path in generate(args.out).items():
        print(f"{name:10s} {path}")


if __name__ == "__main__":
    main()
