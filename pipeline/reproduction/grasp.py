"""Grasp planning: the learned grasp (T_target_tcp of the skill) made executable for the UR5's gripper.

    >>> plan = plan_grasp(proc, T_base_part, T_base_goal_part, mounted={"gear0": T_goal_gear0}, robot=robot)
    >>> plan.T_part_tcp, plan.open_width_m, plan.yaw_changed_rad

The learned grasp gives where the person held the part. Three things are adjusted, each for a
physical reason, using only the CAD models and the observed poses:

* approach: exactly along the part's assembly axis from above (TCP +Z = −Z of the part), as the
  paper's robot grasps, with the TCP on the part's axis (round parts; see ``_down_grasp``);
* height: the 2F-140's pads reach ``fingertip_below_tcp_m`` (15 mm) below the TCP, so the TCP is
  raised until the fingertips stay 2 mm above the part's bottom face (they would hit the table) and
  above the reference's surface beside the part at the goal (a shaft goes 10 mm into its hole: a grasp
  held halfway up it put the fingertips into the plate, 65 N; ``floor_m``, from ``surface_beside``), and
  kept below the top;
* finger line: a parallel gripper's fingers stick out beside the part. The learned finger line is
  turned about the part axis (5° steps, the smallest turn first) until neither finger overlaps a part
  already mounted next to the goal (a gear's pads must not come down on the gear it meshes with),
  and both the pick and the goal TCP poses have an IK solution; if no turn clears at the learned
  height, the grasp moves up the part in 3 mm steps (the fingertips then pass over the neighbour);
* pick clearance: the opened fingers must also come down where the camera sees nothing standing beside the
  part (distractors, other parts: without it, fingers coming down in clutter hit them at 40-127 N;
  tests/reproduction/test_grasp.py::test_open_fingers_come_down_where_the_camera_sees_nothing_standing);
* the camera's view at the goal: with the closing axis pointing at the camera, one finger and the palm's
  180 mm length stand between the camera and the held part (a gear 25-30 % in view, a shaft 5-10 %: the
  closed loop then has no view of it where it corrects the calibration's error). A finger line at least
  ``VIEW_MIN_RAD`` from the camera's line of sight (on the table's plane) puts the fingers beside the part in
  the image, the palm's 60 mm side towards the camera; it is preferred where one is clear
  (test_grasp.py::test_the_finger_line_at_the_goal_keeps_the_held_part_in_the_cameras_view).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import trimesh

from pipeline import geometry as G
from pipeline.product import CAD_DIR

TIP_CLEARANCE_M = 0.002  # fingertips above the part's bottom face
PAD_MARGIN_M = 0.003  # free space kept between a pad and a neighbouring part, sideways
POINTS_MARGIN_M = 0.010  # … and between a finger or the palm and what the camera sees standing beside the part:
# an object's edge gives few and blurred depth points (a gear's teeth beside the finger: 3 points in the finger's
# box, 7 within 6 mm, 37 N when the finger came down on them; a 74 mm cylinder's rim 2 in the box, 4 within 6 mm,
# 13 within 10 mm, 96 N; test_grasp.py::test_a_neighbours_sparse_edge_beside_the_finger_turns_the_finger_line)
PAD_MARGIN_Z_M = 0.001  # and along the axis (the fingertips stop TIP_CLEARANCE_M above the seat's face)
OPEN_MARGIN_M = 0.010  # pre-grasp opening beyond the part's width, per side (the part may be ~2 mm off)
RELEASE_MARGIN_M = 0.004  # opening to release it at the goal, per side (next to mounted neighbours)
YAW_STEP_RAD = math.radians(5.0)  # gaps beside a mating gear are only ~15° wide for the fingers
Z_STEP_M = 0.003  # grasp-height steps up the part when no finger line clears at the learned height
# the finger line at the goal this far from the camera's line of sight (table plane) leaves the held part in view:
# measured in hand at the goal, 10-15° gave 40-75 px of a shaft (442 on the table), 70° 267 px
VIEW_MIN_RAD = math.radians(60.0)


@dataclass(frozen=True)
class PartShape:
    radius_m: float  # footprint radius about the part's Z axis
    height_m: float


@lru_cache(maxsize=16)
def part_shape(name: str) -> PartShape:
    """From the CAD visual mesh (the robot knows the CAD models, as the tracker does)."""
    v = part_vertices(name)
    return PartShape(float(np.max(np.linalg.norm(v[:, :2], axis=1))), float(v[:, 2].max()))


@lru_cache(maxsize=16)
def _mesh(name: str) -> trimesh.Trimesh:
    return trimesh.load_mesh(CAD_DIR / f"{name}.obj")


@lru_cache(maxsize=16)
def part_vertices(name: str) -> np.ndarray:
    """Vertices (n, 3) of the part's CAD visual mesh, in the part frame."""
    return np.asarray(_mesh(name).vertices)


@dataclass
class GraspPlan:
    T_part_tcp: np.ndarray  # (4, 4) TCP in the part frame
    open_width_m: float
    width_m: float  # expected finger gap when closed on the part
    release_width_m: float  # finger gap to let go at the goal
    yaw_changed_rad: float  # finger line turned from the learned one by this much
    reason: str = ""  # why no plan ("" if fine)
    goal_turn_rad: float = 0.0  # the part turned about its axis at the goal by this much (see plan_grasp)


def _down_grasp(z_tcp: float, yaw: float) -> np.ndarray:
    """TCP on the part's axis at height z_tcp, approach −Z_part, fingers (Y_tcp) at angle ``yaw`` in the part's XY.

    All our parts are round about their axis: the learned grasp point's offset from the axis (the midpoint of
    the demonstrator's fingertips, 1-5 mm off in the demos) is not kept — the jaws centre a round part between
    the pads anyway, and off the axis along the pads the part would be held on a chord, where the executor,
    when the fingers hide the part, would not know it (a gear held 2.9 mm off its axis met its peg at 11.6 N;
    test_grasp.py::test_fingertips_stay_above_the_plate_a_shaft_goes_into_and_the_tcp_is_on_the_axis)."""
    y = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    R = np.column_stack([np.cross(y, z), y, z])
    return G.make_T(R, [0.0, 0.0, z_tcp])


# A finger seen from the approach direction: its pad (6 mm) and the finger behind it (12 mm) stick out
# from the part's side by 18 mm and are 30 mm wide (assets/robots/ur5_2f140.urdf: finger box 30 × 12 mm
# behind the 22 × 6 mm pad); it reaches from the fingertip up to the gripper body.
FINGER_OUT_M = 0.018
FINGER_HALF_WIDTH_M = 0.015
PALM_BELOW_TCP_M = (0.05, 0.13)  # the palm's bottom and top above the TCP (along −Z_tcp)
PALM_HALF_M = (0.03, 0.09)  # its half sizes along X_tcp and Y_tcp (the closing axis)


def _fingers_clear(T_part_tcp, width_m, robot_spec, mounted: dict[str, np.ndarray]) -> bool:
    """Neither finger (a rectangle in the TCP's XY, from the fingertip up) overlaps a mounted neighbour
    (given as T_part_neighbour at the goal, a cylinder of its CAD radius and height)."""
    T_tcp_part = G.invert(T_part_tcp)
    z_tip = -robot_spec.fingertip_below_tcp_m  # in the part frame: z_tcp − tip (the TCP's +Z is −Z_part)
    for name, T_pn in mounted.items():
        shape = part_shape(name)
        z0, z1 = T_pn[2, 3], T_pn[2, 3] + shape.height_m
        if z1 + PAD_MARGIN_Z_M <= T_part_tcp[2, 3] + z_tip:  # entirely below the fingertips
            continue
        c = (T_tcp_part @ np.array([*T_pn[:2, 3], 0.5 * (z0 + z1), 1.0]))[:2]  # neighbour axis, TCP frame
        for side in (-1.0, 1.0):
            y0, y1 = sorted((side * 0.5 * width_m, side * (0.5 * width_m + FINGER_OUT_M)))
            dx = max(abs(c[0]) - FINGER_HALF_WIDTH_M, 0.0)
            dy = max(y0 - c[1], 0.0, c[1] - y1)
            if math.hypot(dx, dy) < shape.radius_m + PAD_MARGIN_M:
                return False
    return True


@lru_cache(maxsize=16)
def _raycaster(name: str):
    import open3d as o3d

    mesh = _mesh(name)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene


def surface_beside(reference: str, T_ref_goal: np.ndarray, target: str) -> float:
    """Height (m, along the goal's axis, above the target's bottom face at the goal) of the reference's CAD
    surface in the ring where the fingers come down beside the target (radius r … r + finger), from vertical
    rays cast on the reference's mesh; −inf where nothing is there (a shaft under a gear)."""
    import open3d as o3d

    r0 = part_shape(target).radius_m + 0.002
    radii = np.linspace(r0, r0 + FINGER_OUT_M, 4)
    ang = np.linspace(0.0, 2 * math.pi, 36, endpoint=False)
    rr, aa = np.meshgrid(radii, ang)
    top = 1.0
    pts = np.column_stack([rr.ravel() * np.cos(aa.ravel()), rr.ravel() * np.sin(aa.ravel()), np.full(rr.size, top)])
    T = np.asarray(T_ref_goal, float)
    o = G.transform_points(T, pts)
    d = np.broadcast_to(-T[:3, 2], o.shape)
    rays = o3d.core.Tensor(np.hstack([o, d]).astype(np.float32))
    t = _raycaster(reference).cast_rays(rays)["t_hit"].numpy()
    hit = np.isfinite(t)
    return float(np.max(top - t[hit])) if hit.any() else -math.inf


def _free_of_points(T_part_tcp, width_m, robot_spec, pts_part: np.ndarray | None, min_points: int = 5) -> bool:
    """Neither finger's box (from 1.5 mm above the fingertip to 8 cm up) holds ``min_points`` of the observed
    scene points ``pts_part`` (n, 3, in the part frame at the pick): a distractor or a part beside the target."""
    if pts_part is None or not len(pts_part):
        return True
    X = G.transform_points(G.invert(T_part_tcp), pts_part)  # TCP frame: +Z towards the part, Y across the jaws
    z_tip = robot_spec.fingertip_below_tcp_m
    up = (X[:, 2] < z_tip - 0.0015) & (X[:, 2] > z_tip - 0.08)  # above the fingertips (TCP +Z points down)
    m = POINTS_MARGIN_M
    side = (np.abs(X[:, 1]) > 0.5 * width_m + 0.002) & (np.abs(X[:, 1]) < 0.5 * width_m + FINGER_OUT_M + m)
    along = np.abs(X[:, 0]) < FINGER_HALF_WIDTH_M + m
    # the palm the fingers hang from: 60 × 180 mm, from 50 to 130 mm above the TCP (assets/robots/ur5_2f140.urdf);
    # a 79 mm box 7 cm beside a gear was hit by it at 40 N
    palm = ((X[:, 2] < -PALM_BELOW_TCP_M[0] + m) & (X[:, 2] > -PALM_BELOW_TCP_M[1])
            & (np.abs(X[:, 0]) < PALM_HALF_M[0] + m) & (np.abs(X[:, 1]) < PALM_HALF_M[1] + m))
    return int(np.count_nonzero(up & side & along)) < min_points and int(np.count_nonzero(palm)) < min_points


def plan_grasp(target: str, T_part_tcp_learned: np.ndarray, T_base_part: np.ndarray, T_base_goal: np.ndarray,
               mounted: dict[str, np.ndarray], robot, floor_m: float = -math.inf,
               scene_points: np.ndarray | None = None, turn_step_rad: float | None = None,
               camera_at: np.ndarray | None = None) -> GraspPlan:
    """Executable grasp for ``target`` now at ``T_base_part``, to be put at ``T_base_goal``.

    ``mounted``: parts already assembled near the goal, as T_goal_part (their pose in the target's
    goal frame, from CAD and observation); ``floor_m``: height above the target's bottom at the goal of the
    surface the fingertips must stay above there (``surface_beside``); ``scene_points`` (n, 3, base frame): the
    camera's points around the pick — the open fingers must come down where nothing stands (clutter).

    ``turn_step_rad``: the part may be put at the goal turned about its axis by whole multiples of this (a gear's
    tooth pitch; a shaft's any): where no finger line is clear both at the pick (the camera's points) and at the
    goal (the mounted parts), a line clear at the pick is tried with the goal turned by ±1, ±2, … steps (a gear
    between two parts on the table, where every line its mounted neighbours left free at the goal ran into them;
    tests/reproduction/test_grasp.py::test_a_part_turned_at_the_goal_when_no_finger_line_is_clear_at_both_ends).
    The plan's ``goal_turn_rad`` says by how much; T_goal_tcp is then T_goal @ Rz(turn) @ T_pt.

    ``camera_at`` (3,) base frame: the camera's position; finger lines that keep the held part in its view at the
    goal (``VIEW_MIN_RAD``, module docstring) are tried first, every line after them."""
    shape = part_shape(target)
    spec = robot.spec
    width = 2.0 * shape.radius_m
    T = np.asarray(T_part_tcp_learned, float)
    z_lo = spec.fingertip_below_tcp_m + TIP_CLEARANCE_M + max(0.0, floor_m)
    z_tcp = float(np.clip(T[2, 3], z_lo, max(z_lo, shape.height_m - 0.003)))
    y_l = T[:3, 1]
    yaw0 = math.atan2(y_l[1], y_l[0]) if np.linalg.norm(y_l[:2]) > 1e-6 else 0.0
    steps = [0] + [s * k for k in range(1, int(round(math.pi / YAW_STEP_RAD / 2)) + 1) for s in (1, -1)]
    # the learned height first; then higher up the part, so that the fingertips pass over a mounted neighbour
    # (shaft1 held where the person held it reaches down beside gear0 on the peg: no finger line clears it)
    z_hi = max(z_lo, shape.height_m - 0.003)
    heights = [z_tcp] + [float(z) for z in np.arange(z_tcp + Z_STEP_M, z_hi + 1e-9, Z_STEP_M)]
    pts = None
    if scene_points is not None and len(scene_points):
        P = G.transform_points(G.invert(T_base_part), np.asarray(scene_points, float))
        pts = P[np.linalg.norm(P[:, :2], axis=1) < max(shape.radius_m + FINGER_OUT_M + 0.03, 0.11)]  # near the pick
    blocked = {"by what the camera sees around the part": 0, "by the parts mounted at the goal": 0,
               "out of reach at the part or the goal": 0}
    turns = [0.0]
    if turn_step_rad:
        n = int(math.floor(math.pi / turn_step_rad + 1e-9))
        turns += [s * i * turn_step_rad for i in range(1, n + 1) for s in (1, -1)]
    free: dict[tuple[float, int], bool] = {}
    passes = (True, False) if camera_at is not None else (False,)
    for in_view, turn in ((v, t) for v in passes for t in turns):  # in view first; the goal as planned, then turned
        Rt = G.make_T(G.rot_z(turn), np.zeros(3))
        last = not in_view
        for z_k, k in ((z, k) for z in heights for k in steps):
            yaw = yaw0 + k * YAW_STEP_RAD
            T_pt = _down_grasp(z_k, yaw)
            if in_view and _view_angle(T_base_goal @ Rt @ T_pt, camera_at) < VIEW_MIN_RAD:
                continue
            if (z_k, k) not in free:  # the pick does not depend on the turn at the goal
                free[(z_k, k)] = _free_of_points(T_pt, width + 2 * OPEN_MARGIN_M, spec, pts)
            if not free[(z_k, k)]:
                blocked["by what the camera sees around the part"] += last and turn == 0.0
                continue
            # clear both closed on the part and opened to release it at the goal
            if not (_fingers_clear(Rt @ T_pt, width, spec, mounted)
                    and _fingers_clear(Rt @ T_pt, width + 2 * RELEASE_MARGIN_M, spec, mounted)):
                blocked["by the parts mounted at the goal"] += last and turn == 0.0
                continue
            if robot.ik(T_base_part @ T_pt) is None or robot.ik(T_base_goal @ Rt @ T_pt) is None:
                # the gripper is symmetric: the same grasp turned by π about the approach axis
                T_pt = T_pt @ G.make_T(G.rot_z(math.pi), np.zeros(3))
                if robot.ik(T_base_part @ T_pt) is None or robot.ik(T_base_goal @ Rt @ T_pt) is None:
                    blocked["out of reach at the part or the goal"] += last and turn == 0.0
                    continue
            return GraspPlan(T_pt, width + 2 * OPEN_MARGIN_M, width, width + 2 * RELEASE_MARGIN_M, k * YAW_STEP_RAD,
                             goal_turn_rad=turn)
    why = ", ".join(f"{n} {w}" for w, n in blocked.items() if n)
    return GraspPlan(T, width + 2 * OPEN_MARGIN_M, width, width + 2 * RELEASE_MARGIN_M, 0.0,
                     reason=f"no collision-free reachable grasp ({len(heights) * len(steps)} tried: {why}"
                            + (f"; turned at the goal by up to ±{len(turns) // 2} steps: none" if len(turns) > 1
                               else "") + ")")


def _view_angle(T_base_tcp: np.ndarray, camera_at: np.ndarray) -> float:
    """Angle (rad, 0..π/2) on the table's plane between the closing axis (Y_tcp) and the camera's line of sight to
    the TCP: 0 puts a finger and the palm's long side between the camera and the part."""
    y = T_base_tcp[:2, 1]
    v = T_base_tcp[:2, 3] - np.asarray(camera_at, float)[:2]
    ny, nv = np.linalg.norm(y), np.linalg.norm(v)
    if ny < 1e-9 or nv < 1e-9:  # the approach is horizontal or the camera right above: the fingers do not hide it
        return math.pi / 2
    return math.acos(min(1.0, abs(float(y @ v)) / (ny * nv)))


def plan_press(target: str, yaw: float, T_base_goal: np.ndarray, mounted: dict[str, np.ndarray],
               robot) -> tuple[np.ndarray | None, float]:
    """Where the open fingertips push a gear down its shaft: (T_part_tcp at the seated goal, the finger gap), or
    (None, gap) if no line clears. The fingers straddle the shaft (their inner faces 3.5 mm outside the gear's
    bore), the fingertips on the gear's top face; the finger line along ``yaw`` (in the goal's XY: towards the gear's
    lean, so that its high side is under a finger) or the nearest one, in 5° steps, that clears the ``mounted``
    neighbours (T_goal_part, as for plan_grasp) and is reachable."""
    width = 2.0 * (float(np.min(np.linalg.norm(part_vertices(target)[:, :2], axis=1))) + 0.0035)
    z_tcp = part_shape(target).height_m + robot.spec.fingertip_below_tcp_m
    n = int(round(0.5 * math.pi / YAW_STEP_RAD))
    for k in [0] + [s * i for i in range(1, n + 1) for s in (1, -1)]:
        T_pt = _down_grasp(z_tcp, yaw + k * YAW_STEP_RAD)
        if _fingers_clear(T_pt, width, robot.spec, mounted) and robot.ik(np.asarray(T_base_goal) @ T_pt) is not None:
            return T_pt, width
    return None, width
