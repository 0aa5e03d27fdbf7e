"""Grasp planning: the learned grasp adjusted for the 2F-140 (fingertip height, finger clearance)."""

import math

import numpy as np
import pytest

from pipeline import geometry as G
from pipeline.product import load_assembly
from pipeline.reproduction.grasp import FINGER_OUT_M, part_shape, plan_grasp
from pipeline.sim.camera import CameraConfig
from pipeline.sim.cell import Cell, CellConfig

SPEC = load_assembly()


@pytest.fixture(scope="module")
def robot():
    c = Cell(CellConfig(camera=CameraConfig(width=32, height=24, fx=30, fy=30, renderer="tiny", depth_noise=False)))
    yield c.robot
    c.close()


def _learned(yaw: float, z: float) -> np.ndarray:
    y = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    zt = np.array([0.0, 0.0, -1.0])
    return G.make_T(np.column_stack([np.cross(y, zt), y, zt]), [0.0, 0.0, z])


def test_fingertips_are_raised_above_the_table_and_the_approach_is_along_the_axis(robot):
    T_b_part = G.make_T(G.rot_z(0.5), [0.45, 0.2, 0.0])
    plan = plan_grasp("gear1", _learned(0.3, 0.005), T_b_part, G.make_T(np.eye(3), [0.5, 0.0, 0.012]), {}, robot)
    assert not plan.reason
    tip = plan.T_part_tcp[2, 3] - robot.spec.fingertip_below_tcp_m
    assert tip >= 0.0019  # fingertips 2 mm above the part's bottom face (the table)
    np.testing.assert_allclose(plan.T_part_tcp[:3, 2], [0, 0, -1], atol=1e-12)
    assert plan.yaw_changed_rad == 0.0  # nothing near: the learned finger line is kept
    assert plan.width_m == pytest.approx(2 * part_shape("gear1").radius_m)


def test_fingers_are_turned_away_from_the_mating_gear(robot):
    # gear1 goes next to gear0 (50 mm away): fingers along the line of centres would land on gear0.
    T_goal_gear0 = G.invert(SPEC.T_base_part_mounted("gear1")) @ SPEC.T_base_part_mounted("gear0")
    towards = math.atan2(T_goal_gear0[1, 3], T_goal_gear0[0, 3])
    T_b_goal = G.make_T(np.eye(3), [0.5, 0.0, 0.012])
    plan = plan_grasp("gear1", _learned(towards, 0.005), G.make_T(np.eye(3), [0.45, 0.2, 0.0]), T_b_goal,
                      {"gear0": T_goal_gear0}, robot)
    assert not plan.reason and plan.yaw_changed_rad != 0.0
    y = plan.T_part_tcp[:2, 1]
    # the finger line now passes gear0 with room for the fingers (their outer faces and half-width)
    d = abs(y[0] * T_goal_gear0[1, 3] - y[1] * T_goal_gear0[0, 3])
    assert d > part_shape("gear0").radius_m - 0.5 * plan.width_m + FINGER_OUT_M


def test_grasp_moves_up_a_shaft_when_no_finger_line_clears_the_neighbour(robot):
    # shaft1 held 28 mm up (as the person did) goes into its hole 50 mm from gear0 on the peg, here observed
    # 3 mm nearer: the fingers reach down to 13 mm, beside gear0 (top at 20 mm in shaft1's goal frame), and
    # no finger line clears it (seen in execution with perception)
    T_goal_gear0 = G.invert(SPEC.T_base_part_mounted("shaft1")) @ SPEC.T_base_part_mounted("gear0")
    T_goal_gear0[:2, 3] *= 0.047 / np.linalg.norm(T_goal_gear0[:2, 3])
    T_b_goal = G.make_T(np.eye(3), [0.5, 0.0, 0.002])
    towards = math.atan2(T_goal_gear0[1, 3], T_goal_gear0[0, 3])
    plan = plan_grasp("shaft1", _learned(towards, 0.028), G.make_T(np.eye(3), [0.45, 0.2, 0.0]), T_b_goal,
                      {"gear0": T_goal_gear0}, robot)
    assert not plan.reason
    tip = plan.T_part_tcp[2, 3] - robot.spec.fingertip_below_tcp_m
    assert tip > T_goal_gear0[2, 3] + part_shape("gear0").height_m  # the fingertips pass over gear0
    assert plan.T_part_tcp[2, 3] <= part_shape("shaft1").height_m - 0.003 + 1e-9  # still on the shaft


def test_fingertips_stay_above_the_plate_a_shaft_goes_into_and_the_tcp_is_on_the_axis(robot):
    """A shaft goes 10 mm into its hole: held halfway up (the CAD fallback), the fingertips reached into the plate
    (65 N at the insertion, bench seed 7001). The plate's surface beside the shaft at the goal is the floor."""
    from pipeline.product import load_assembly
    from pipeline.reproduction.grasp import surface_beside

    spec = load_assembly().parts["shaft1"]
    floor = surface_beside("baseplate", spec.T_ref_part, "shaft1")
    assert floor == pytest.approx(0.010, abs=2e-4)  # the plate's top, 10 mm above the shaft's foot at the goal
    assert surface_beside("shaft1", load_assembly().parts["gear1"].T_ref_part, "gear1") == -math.inf
    learned = _learned(0.3, 0.0225) @ G.make_T(np.eye(3), [0.004, -0.002, 0.0])  # off the axis, halfway up
    T_b_goal = G.make_T(np.eye(3), [0.5, 0.0, 0.002])
    plan = plan_grasp("shaft1", learned, G.make_T(np.eye(3), [0.45, 0.2, 0.0]), T_b_goal, {}, robot, floor_m=floor)
    assert not plan.reason
    assert plan.T_part_tcp[2, 3] - robot.spec.fingertip_below_tcp_m >= floor + 0.0019
    np.testing.assert_allclose(plan.T_part_tcp[:2, 3], 0.0, atol=1e-12)  # round part: grasped through its axis


def test_open_fingers_come_down_where_the_camera_sees_nothing_standing(robot):
    """A distractor box stands beside a gear where the learned finger line would bring a finger down (clutter,
    bench seed 7100: 40 N at the descent). Seen as depth points, it turns the finger line away; the table's
    points do not."""
    T_b_part = G.make_T(np.eye(3), [0.45, 0.2, 0.0])
    T_b_goal = G.make_T(np.eye(3), [0.5, 0.0, 0.012])
    rng = np.random.default_rng(0)
    table = np.column_stack([rng.uniform(0.35, 0.55, 4000), rng.uniform(0.1, 0.3, 4000), rng.normal(0, 5e-4, 4000)])
    r = part_shape("gear1").radius_m
    # a 3 cm box 4 cm tall on the +Y side of the gear, where a finger line at yaw π/2 puts a finger
    bx, by = np.meshgrid(np.linspace(-0.015, 0.015, 12), np.linspace(r + 0.012, r + 0.04, 12))
    box = np.column_stack([0.45 + bx.ravel(), 0.2 + by.ravel(), np.full(bx.size, 0.04)])
    plan0 = plan_grasp("gear1", _learned(math.pi / 2, 0.005), T_b_part, T_b_goal, {}, robot, scene_points=table)
    assert not plan0.reason and plan0.yaw_changed_rad == 0.0  # the table alone blocks nothing
    plan = plan_grasp("gear1", _learned(math.pi / 2, 0.005), T_b_part, T_b_goal, {}, robot,
                      scene_points=np.vstack([table, box]))
    assert not plan.reason and abs(plan.yaw_changed_rad) > math.radians(20)
    y = plan.T_part_tcp[:2, 1]  # the new finger line points away from the box (+Y of the part)
    assert abs(y[1]) < math.cos(math.radians(20))


def test_a_neighbours_sparse_edge_beside_the_finger_turns_the_finger_line(robot):
    """A gear lying next to the one to pick, its toothed rim reaching into a finger's footprint: the camera gives only a
    few points of its teeth there (bench seed 7100: 3 points in the finger's box, 7 within 6 mm of it; 37 N when the
    finger came down on them). Those points, placed as measured, turn the finger line away."""
    T_b_part = G.make_T(np.eye(3), [0.45, 0.2, 0.0])
    T_b_goal = G.make_T(np.eye(3), [0.5, 0.0, 0.012])
    rng = np.random.default_rng(1)
    table = np.column_stack([rng.uniform(0.35, 0.55, 4000), rng.uniform(0.1, 0.3, 4000), rng.normal(0, 5e-4, 4000)])
    learned = _learned(math.pi / 2, 0.005)  # fingers along the part's ±Y
    plan0 = plan_grasp("gear1", learned, T_b_part, T_b_goal, {}, robot, scene_points=table)
    assert not plan0.reason and plan0.yaw_changed_rad == 0.0
    # the +Y finger's outer corner when opened, in the part frame: x = -15 mm, y = open half-width + 18 mm
    y_far = 0.5 * plan0.open_width_m + 0.018
    xy = np.array([[-0.013, y_far - 0.002], [-0.010, y_far - 0.001], [-0.014, y_far - 0.004],  # in the box
                   [-0.0185, y_far + 0.001], [-0.019, y_far - 0.003], [-0.012, y_far + 0.0045],  # 3-6 mm beyond
                   [-0.018, y_far + 0.004]])
    rim = np.column_stack([0.45 + xy[:, 0], 0.2 + xy[:, 1], np.full(len(xy), 0.010)])  # on its top, 10 mm up
    plan = plan_grasp("gear1", learned, T_b_part, T_b_goal, {}, robot, scene_points=np.vstack([table, rim]))
    assert not plan.reason and abs(plan.yaw_changed_rad) >= math.radians(5)


def test_a_part_turned_at_the_goal_when_no_finger_line_is_clear_at_both_ends(robot):
    """gear1 on the table between two neighbours leaves a single free corridor for the fingers, and at its goal that
    line runs into gear0 (bench seed 7202: 'no collision-free reachable grasp'). Turned at the goal by whole tooth
    pitches, a line clear at the pick is also clear at the goal."""
    T_goal_gear0 = G.invert(SPEC.T_base_part_mounted("gear1")) @ SPEC.T_base_part_mounted("gear0")
    towards = math.atan2(T_goal_gear0[1, 3], T_goal_gear0[0, 3])
    T_b_part = G.make_T(np.eye(3), [0.45, 0.2, 0.0])
    T_b_goal = G.make_T(np.eye(3), [0.5, 0.0, 0.012])
    mounted = {"gear0": T_goal_gear0}
    r = part_shape("gear1").radius_m
    # things 4 cm tall all around the gear but in a 60 mm wide corridor along `towards`
    gx, gy = np.meshgrid(np.linspace(-0.09, 0.09, 91), np.linspace(-0.09, 0.09, 91))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    d = np.linalg.norm(xy, axis=1)
    u = np.array([math.cos(towards), math.sin(towards)])
    perp = np.abs(xy @ np.array([-u[1], u[0]]))
    keep = (d > r + 0.004) & (perp > 0.030)
    pts = np.column_stack([0.45 + xy[keep, 0], 0.2 + xy[keep, 1], np.full(keep.sum(), 0.04)])
    plan0 = plan_grasp("gear1", _learned(towards, 0.005), T_b_part, T_b_goal, mounted, robot, scene_points=pts)
    assert plan0.reason.startswith("no collision-free reachable grasp")
    pitch = 2 * math.pi / SPEC.parts["gear1"].teeth
    plan = plan_grasp("gear1", _learned(towards, 0.005), T_b_part, T_b_goal, mounted, robot, scene_points=pts,
                      turn_step_rad=pitch)
    assert not plan.reason, plan.reason
    n = plan.goal_turn_rad / pitch
    assert plan.goal_turn_rad != 0.0 and abs(n - round(n)) < 1e-9  # whole pitches
    y = plan.T_part_tcp[:2, 1]
    assert abs(y @ u) > math.cos(math.radians(10))  # at the pick: along the corridor
    y_goal = G.rot_z(plan.goal_turn_rad)[:2, :2] @ y  # at the goal: past gear0 with room for the fingers
    dist = abs(y_goal[0] * T_goal_gear0[1, 3] - y_goal[1] * T_goal_gear0[0, 3])
    assert dist > part_shape("gear0").radius_m - 0.5 * plan.width_m + FINGER_OUT_M


def test_the_finger_line_at_the_goal_keeps_the_held_part_in_the_cameras_view(robot):
    # the learned finger line points at the camera at the goal (a finger and the palm's length in front of the
    # part): it is turned until the fingers are beside the part in the image; without a camera, kept
    T_b_goal = G.make_T(np.eye(3), [0.5, 0.0, 0.012])
    camera_at = np.array([1.2, 0.3, 0.6])
    towards = math.atan2(*(camera_at[:2] - T_b_goal[:2, 3])[::-1])
    T_b_part = G.make_T(np.eye(3), [0.45, 0.2, 0.0])
    plan = plan_grasp("gear1", _learned(towards, 0.005), T_b_part, T_b_goal, {}, robot)
    assert not plan.reason and plan.yaw_changed_rad == 0.0
    seen = plan_grasp("gear1", _learned(towards, 0.005), T_b_part, T_b_goal, {}, robot, camera_at=camera_at)
    assert not seen.reason
    y = (T_b_goal @ G.make_T(G.rot_z(seen.goal_turn_rad), np.zeros(3)) @ seen.T_part_tcp)[:2, 1]
    v = T_b_goal[:2, 3] - camera_at[:2]
    angle = math.degrees(math.acos(abs(y @ v) / np.linalg.norm(y) / np.linalg.norm(v)))
    assert 60.0 - 1e-6 <= angle < 65.0, angle  # the smallest turn that shows it
