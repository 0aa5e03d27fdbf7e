"""Reproduction on the simulated UR5 with a test-only ground-truth observer (noise added): grasp + lift,
a shaft inserted into its 0.2 mm hole from ~1 mm-accurate observations, and the 10 N collision reaction
on an obstacle placed on the planned path."""

import math

import numpy as np
import pybullet as p
import pytest
from gt_helpers import GroundTruthObserver, synthetic_skill

from pipeline import geometry as G
from pipeline.reproduction.belief import Belief
from pipeline.reproduction.executor import ExecConfig, Executor, ProcedureOutcome
from pipeline.reproduction.goal import clear_height, engage_height, supports
from pipeline.reproduction.scenarios import allow_sleep
from pipeline.scoring import score_procedure
from pipeline.sim.camera import CameraConfig
from pipeline.sim.cell import Cell, CellConfig
from pipeline.sim.robot import RobotConfig

T_PLATE = G.make_T(G.rot_z(0.2), [0.52, 0.0, 0.0003])
T_SHAFT = G.make_T(G.rot_z(1.0), [0.40, 0.25, 0.0003])


def _cell() -> Cell:
    c = Cell(CellConfig(robot=RobotConfig(control_hz=120.0),
                        camera=CameraConfig(width=64, height=48, fx=60, fy=60, renderer="tiny", depth_noise=False)))
    c.add_part("baseplate", T_PLATE, fixed=True)
    allow_sleep(c, c.add_part("shaft1", T_SHAFT))
    c.step(60)
    return c


@pytest.fixture
def cell():
    c = _cell()
    yield c
    c.close()


def _executor(cell, sigma_m=0.0, sigma_deg=0.0, seed=0, bias=None):
    obs = GroundTruthObserver(cell, sigma_m, math.radians(sigma_deg), seed=seed, bias=bias)
    return Executor(cell, obs, synthetic_skill(["shaft1"]), ExecConfig())


def test_grasp_and_lift(cell):
    ex = _executor(cell, sigma_m=0.0005, sigma_deg=0.5)
    proc = ex.skill.procedures[0]
    seen = {k: o.T_base_part for k, o in ex.observer.observe(["shaft1", "baseplate"]).items()}
    ex.current = 0
    b = Belief("shaft1", T_base_ref=seen["baseplate"], goal=proc.goal_pose, seen=seen)
    plan = ex.pick(proc, b)
    np.testing.assert_allclose(b.T_part_tcp, plan.T_part_tcp)  # the belief holds the grasp as executed
    assert plan.width_m == pytest.approx(0.012, abs=5e-4)
    T_part = cell.T_world("shaft1")
    assert T_part[2, 3] > 0.09  # lifted ~10 cm
    T_tcp_part = G.invert(cell.robot.T_world_tcp()) @ T_part
    assert np.linalg.norm(T_tcp_part[:2, 3]) < 1.5e-3  # held centred between the pads (grasp from ~0.9 mm estimates)
    assert G.axis_tilt(T_part[:3, :3], np.eye(3)) < math.radians(2.0)  # still upright
    assert cell.robot.finger_gap_m() == pytest.approx(plan.width_m, abs=1e-3)


@pytest.mark.parametrize("seed", [1])
def test_shaft_is_inserted_into_its_hole_from_1mm_observations(cell, seed):
    # ~1 mm error per observation (0.6 mm per axis, 1° per axis) and a 1 mm bias on every part: the
    # compliant insertion with the 1 mm lead-in chamfers must still seat the shaft in its 0.2 mm hole.
    ex = _executor(cell, sigma_m=0.0006, sigma_deg=1.0, seed=seed, bias=[0.001, 0.0, 0.0])
    out = ex.run_procedure(0)
    cell.step_seconds(1.0)
    score = score_procedure(cell, "shaft1", "baseplate")
    assert out.status == "released" and out.insert_status in ("seated", "bottomed"), out
    assert score.success, score
    assert not out.collision and out.peak_force_n < 10.0  # insertion forces stay below the collision threshold


@pytest.mark.parametrize("in_hand_centring", [False, True])
def test_a_calibration_error_along_the_jaws_does_not_move_the_part_off_its_seat(cell, in_hand_centring):
    """The camera sees every part 5 mm off in x and in y (a calibration's error); the pads centre the shaft in the
    robot's frame, where the camera sees it off. Kept as seen in the hand, its offset cancels against the plate
    seen just as far off (Eq. 21): seated. Centred between the jaws in the camera's frame instead, it is let go
    beside its hole by the error's part along the jaws."""
    ex = _executor(cell, sigma_m=0.0002, sigma_deg=0.2, seed=3, bias=[0.005, 0.005, 0.0])
    ex.cfg.jaw_centring_in_hand = in_hand_centring
    out = ex.run_procedure(0)
    cell.step_seconds(1.0)
    score = score_procedure(cell, "shaft1", "baseplate")
    if in_hand_centring:
        assert not score.success and score.lateral_mm > 2.0, score
    else:
        assert out.status == "released" and score.success and not out.collision, (out, score)


def test_the_part_in_the_hand_is_averaged_only_near_where_it_was_seen(cell):
    """Two in-hand estimates 1 cm apart are one average; one taken 10 cm further on (where a calibration's residual
    turn moves what the camera sees) starts a new one, and the reference's average is left alone."""
    ex = _executor(cell)
    p0 = np.array([0.5, 0.0, 0.2])
    A, B, C = (G.make_T(np.eye(3), [0.0, 0.0, z]) for z in (0.010, 0.012, 0.013))  # within the 4 mm of one pose
    ex._fuse("hand", A, at=p0)
    np.testing.assert_allclose(ex._fuse("hand", B, at=p0 + [0.01, 0.0, 0.0])[2, 3], 0.011)
    np.testing.assert_allclose(ex._fuse("hand", C, at=p0 + [0.11, 0.0, 0.0]), C)
    ex._fuse("ref", A)
    np.testing.assert_allclose(ex._fuse("ref", B)[2, 3], 0.011)


class _MisreadInHand(GroundTruthObserver):
    """Sees the held shaft (the observations with a kinematic hint) 8 mm off until ``fixed`` (a view past the
    fingers that misread it); everything else as it is."""

    def __init__(self, cell):
        super().__init__(cell)
        self.fixed = False

    def observe(self, labels, hints=None):
        out = super().observe(labels, hints)
        if not self.fixed and hints and "shaft1" in hints and "shaft1" in out:
            out["shaft1"].T_base_part[:3, 3] += [0.008, 0.0, 0.0]
        return out


@pytest.mark.parametrize("reinsertions", [0, 1])
def test_a_part_stuck_beside_its_hole_is_lifted_looked_at_again_and_inserted_again(cell, reinsertions):
    """The held shaft is believed 8 mm from where it is: it comes down on the plate beside its hole, beyond the
    spiral's reach, and is stuck. Lifted clear and seen right this time, it is realigned and seated; without the
    second try it is let go beside the hole."""
    obs = _MisreadInHand(cell)
    ex = Executor(cell, obs, synthetic_skill(["shaft1"]), ExecConfig(reinsertions=reinsertions))
    first = ex._insert

    def insert_once_misread(*a, **k):
        res = first(*a, **k)
        obs.fixed = True
        return res

    ex._insert = insert_once_misread
    out = ex.run_procedure(0)
    cell.step_seconds(1.0)
    score = score_procedure(cell, "shaft1", "baseplate")
    if reinsertions:
        assert out.status == "released" and score.success and not out.collision, (out, score)
        assert len(out.retried) == 1 and "stuck" in out.retried[0]
    else:
        assert out.status == "failed" and "stuck" in out.reason and not score.success, (out, score)


def test_shaft_goal_read_high_is_found_by_force(cell):
    """A shaft standing in its hole shows only its upper part: its learned goal height can be ~10 mm high (demo
    501: shaft2 +9.8 mm). Without the CAD refinement of the goal, the insertion finds the bottom by force below
    the expected seat and seats it."""
    ex = _executor(cell, sigma_m=0.0003, sigma_deg=0.3, seed=2)
    ex.cfg.snap_goal_to_cad = False
    proc = ex.skill.procedures[0]
    proc.goal_pose = proc.goal_pose @ G.make_T(np.eye(3), [0.0, 0.0, 0.009])
    out = ex.run_procedure(0)
    cell.step_seconds(1.0)
    score = score_procedure(cell, "shaft1", "baseplate")
    assert out.status == "released" and out.insert_status == "seated", out
    assert score.success and abs(score.height_mm) < 1.0, score
    # let go at the bottom, not dropped from the learned height: where it believes it let go is where it is
    T_true = G.invert(cell.robot.T_world_base) @ cell.T_world("shaft1")
    assert abs(ex.placed["shaft1"][2, 3] - T_true[2, 3]) < 0.0015


def test_learned_goal_read_high_along_the_axis_is_refined_to_the_cad_seat(cell):
    """Demo 501 learned shaft2's goal 9.8 mm high (a standing shaft reads high from above); within 4 mm across the
    axis and up to the insertion's overtravel along it, the goal is the CAD mounted pose (its yaw kept); a goal
    15 mm high, or 5 mm off across the axis, is not the CAD's and stays as learned."""
    ex = _executor(cell)
    proc = ex.skill.procedures[0]
    nom = ex.spec.parts["shaft1"].T_ref_part
    seen = {k: o.T_base_part for k, o in ex.observer.observe(["shaft1", "baseplate"]).items()}
    for shift, snapped in (([0.001, 0.0, 0.0098], True), ([0.0, 0.0, 0.015], False), ([0.005, 0.0, 0.0], False)):
        proc.goal_pose = nom @ G.make_T(G.rot_z(0.3), shift)
        g = ex._goal(proc, Belief("shaft1", T_base_ref=seen["baseplate"], goal=proc.goal_pose, seen=seen))
        err = np.linalg.norm(g[:3, 3] - nom[:3, 3])
        assert (err < 1e-9) == snapped, (shift, err)


def _spiral_case(seed: int) -> tuple[ProcedureOutcome, bool]:
    c = _cell()
    try:
        ex = _executor(c, sigma_m=0.0002, sigma_deg=0.2, seed=seed)
        ex.cfg.snap_goal_to_cad = False
        ex.cfg.reinsertions = 0  # the spiral alone (a second try repeats the same goal error here)
        proc = ex.skill.procedures[0]
        proc.goal_pose = G.make_T(np.eye(3), [0.0025, -0.0025, 0.0]) @ proc.goal_pose  # 3.5 mm off across the axis
        out = ex.run_procedure(0)
        c.step_seconds(1.0)
        return out, score_procedure(c, "shaft1", "baseplate").success
    finally:
        c.close()


def test_shaft_landing_beside_its_hole_finds_it_by_the_spiral_search():
    """The part lands flat 3.5 mm beside the entry, beyond what the two 1 mm chamfers capture (gears landed 3.9 mm off
    on a mounted shaft's top, a lean the camera underestimates): stuck, it spirals out until it drops in, and
    seats. Over 8 observation-noise seeds, not one: whether the spiral drags a part caught on the entry's edge past
    10 N turns on contact details that differ between machines (on the machine of commit f070cff, 2026-12-17, seeds
    2 and 3 collide at 11-14 N and are reported; on the one before, seed 3 seated). Every case either seats or is
    reported failed — never a release off the seat."""
    results = [_spiral_case(seed) for seed in range(1, 9)]
    for out, seated in results:
        assert (out.status == "released" and seated) or (out.status == "failed" and not seated), out
    assert sum(seated for _, seated in results) >= 5, [o.reason for o, _ in results]


class _ObstacleOnThePath:
    """When the transport starts (part in hand), a fixed column appears halfway between the part and its goal."""

    def __init__(self, cell):
        self.cell, self.placed = cell, None

    def at(self, phase, ex):
        if phase != "transport" or self.placed is not None:
            return
        goal_xy = (T_PLATE @ ex.skill.procedures[0].goal_pose)[:2, 3]
        mid = 0.5 * (goal_xy + self.cell.T_world("shaft1")[:2, 3])
        c = self.cell.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.03, 0.03, 0.2], physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.03, 0.03, 0.2], physicsClientId=c)
        self.placed = p.createMultiBody(0, col, vis, [mid[0], mid[1], 0.2], physicsClientId=c)


def test_obstacle_on_the_planned_path_triggers_the_10N_reaction(cell):
    ex = _executor(cell)
    ex.events = _ObstacleOnThePath(cell)
    out = ex.run_procedure(0)
    assert ex.events.placed is not None
    assert out.collision and out.status == "failed" and "collision" in out.reason
    assert ex.monitor.tripped == "transport"
    assert ex.monitor.trace.peak() > 10.0
    assert "opened gripper" in out.reaction
    assert cell.robot.finger_gap_m() > 0.05  # the gripper opened


def test_the_watched_force_is_the_sensor_reading_at_every_period(cell):
    """wrist_force (the robot's own contacts, in the solver's order of each pair) against ft_reading (every contact
    of the world): equal at every control period of a procedure with a grasp, a transport and an obstacle hit."""
    ex = _executor(cell)
    ex.events = _ObstacleOnThePath(cell)
    seen = {"periods": 0, "loaded": 0}

    def compare():
        f_fast, f_full = cell.robot.wrist_force(), cell.robot.ft_reading()[0]
        np.testing.assert_allclose(f_fast, f_full, atol=1e-9)
        seen["periods"] += 1
        seen["loaded"] += bool(np.linalg.norm(f_full) > 0.5)

    cell.robot.add_control_hook(compare)
    ex.run_procedure(0)
    assert seen["periods"] > 500 and seen["loaded"] > 100, seen
    # the fingers pressed onto the table and dragged over it (friction), a static body made before the robot; the
    # column goes first (the wrist would swing into it, and the arm's protective stop would stop it)
    ex.monitor.detach()
    p.removeBody(ex.events.placed, physicsClientId=cell.client)
    robot, loaded = cell.robot, seen["loaded"]
    T = robot.fk()
    for z, dx in ((0.03, 0.0), (-0.002, 0.0), (-0.002, 0.01)):
        robot.move_to_pose(G.make_T(T[:3, :3], [T[0, 3] + dx, T[1, 3], z]), duration_s=0.5)
    assert seen["loaded"] > loaded + 30, seen


def _onto_assembled(target: str, reference: str, done: list[str], yaw: float, **observer) -> tuple:
    """``target`` from the table (at yaw ``yaw``) onto a plate with ``done`` mounted (CAD chain), observed by a
    GroundTruthObserver(**observer): (outcome, score after 1 s)."""
    from gt_helpers import mounted_layout

    c = Cell(CellConfig(robot=RobotConfig(control_hz=120.0),
                        camera=CameraConfig(width=64, height=48, fx=60, fy=60, renderer="tiny", depth_noise=False)))
    try:
        c.add_part("baseplate", T_PLATE, fixed=True)
        for k, T in mounted_layout(done, T_PLATE).items():
            allow_sleep(c, c.add_part(k, T))
        allow_sleep(c, c.add_part(target, G.make_T(G.rot_z(yaw), [0.40, 0.25, 0.0003])))
        c.step(60)
        ex = Executor(c, GroundTruthObserver(c, **observer), synthetic_skill([target]), ExecConfig())
        ex.mounted = list(done)
        out = ex.run_procedure(0)
        c.step_seconds(1.0)
        return out, score_procedure(c, target, reference)
    finally:
        c.close()


def test_gear_landing_tooth_on_tooth_finds_the_phase_and_seats():
    """The mate's tooth phase misread by half a tooth: gear2 lands with its teeth on gear1's. The held gear must
    not pivot in the pads (regression: it tilted 6.6° and was let go on the mate's teeth, +5 mm); the tooth-phase
    search turns it until it drops, and it seats."""
    from gt_helpers import SPEC

    out, score = _onto_assembled("gear2", "shaft2", ["gear0", "shaft1", "gear1", "shaft2"], 0.7, sigma_m=0.0003,
                                 sigma_rad=math.radians(0.3), seed=1,
                                 yaw_bias={"gear1": math.pi / SPEC.parts["gear1"].teeth})
    assert out.status == "released" and not out.collision, out
    assert score.success, score


@pytest.mark.slow
def test_shaft_insertion_with_the_cad_tracker_in_the_loop(tmp_path):
    # Perception in the loop: the real CAD tracker on rendered RGB-D (boxes from the segmentation mask,
    # as the trained detector is not required here).
    from gt_helpers import tracker_observer_factory

    from pipeline.reproduction.batch import run_case

    res = run_case(synthetic_skill(["shaft1"]), 11, "general", ExecConfig(), tracker_observer_factory,
                   progress=False)
    (rec,) = res.procedures
    assert rec.success, rec


def test_approach_height_clears_the_mounted_neighbours(cell):
    """shaft2 goes into the plate next to gear1 (10 mm tall on the plate): its approach onto the axis must pass
    above gear1's top, not at its own engage height 6 mm above the plate (bench seed 7003: 14 N)."""
    ex = Executor(cell, GroundTruthObserver(cell), synthetic_skill(["shaft2"]), ExecConfig())
    proc = ex.skill.procedures[0]
    margin = ex.cfg.engage_margin_m
    assert clear_height(ex.spec, proc, [], margin) == pytest.approx(margin)  # nothing mounted yet
    mounted = ["gear0", "shaft1", "gear1"]
    # gear1's top: plate top (12 mm) + 10 mm; shaft2's seat: 2 mm above the plate's bottom → 20 mm above the seat
    assert clear_height(ex.spec, proc, mounted, margin) == pytest.approx(0.020 + margin, abs=1e-4)
    assert clear_height(ex.spec, proc, mounted, margin) > engage_height(proc, proc.goal_pose, margin)


def test_gear_onto_a_mounted_shaft_read_high_seats():
    """A shaft standing in its hole, seen from above, reads high along its axis (9.8-12.5 mm, bench seeds
    7000/7001): gear1 was let go that far above its seat and wedged on gear0's teeth. Where a mounted shaft
    stands is its hole's on the observed plate, so gear1 seats although every view of shaft1 is 10 mm high."""
    out, score = _onto_assembled("gear1", "shaft1", ["gear0", "shaft1"], 0.4, sigma_m=0.0003,
                                 sigma_rad=math.radians(0.3), seed=2, bias=[0.0, 0.0, 0.010], bias_for={"shaft1"})
    assert out.status == "released" and not out.collision, out
    assert score.success, score


def test_a_gear_whose_support_failed_is_not_attempted(cell):
    """gear3 rests on gear2 (CAD chain): when gear2 was not assembled (and is not seen in place), gear3's procedure
    fails before any motion, naming gear2 (bench seed 7104: gear3 was let go 12 mm below its seat)."""
    ex = Executor(cell, GroundTruthObserver(cell), synthetic_skill(["gear2", "gear3"]), ExecConfig())
    proc = ex.skill.procedures[1]
    assert supports(ex.spec, proc) == ["gear2"]
    assert supports(ex.spec, ex.skill.procedures[0]) == []  # gear2 rests on the plate, no procedure's target
    ex.mounted = ["shaft2"]
    out = ex.run_procedure(1)
    assert out.status == "failed" and "gear2, which gear3 rests on," in out.reason, out
    assert "grasp" not in out.phases_s  # it never went for gear3


def test_a_part_standing_on_the_table_is_put_on_the_table_seen_around_it(cell):
    """A standing shaft's height read 10.9 mm low from above (bench seed 7006). The table around it, in the camera's
    points, raises its bottom onto the table; a neighbour standing in the ring does not lift it further; an estimate
    above the table, more than 2 cm below it, or without points, is left as it is."""
    ex = _executor(cell)
    rng = np.random.default_rng(0)
    xy = rng.uniform([0.30, 0.15], [0.50, 0.35], (20000, 2))
    table = np.column_stack([xy, rng.normal(0.0, 7e-4, len(xy))])
    block = np.column_stack([rng.uniform(0.41, 0.43, 300), rng.uniform(0.24, 0.26, 300), np.full(300, 0.03)])
    ex._scene_points = lambda: np.vstack([table, block])
    T = G.make_T(G.rot_z(0.3), [0.40, 0.25, -0.0109])
    assert ex._on_table("shaft2", T)[2, 3] == pytest.approx(0.0, abs=6e-4)
    np.testing.assert_allclose(ex._on_table("shaft2", T)[:3, :3], T[:3, :3])
    far = G.make_T(np.eye(3), [0.40, 0.25, 0.05])
    np.testing.assert_allclose(ex._on_table("shaft2", far), far)
    high = G.make_T(np.eye(3), [0.40, 0.25, 0.003])  # above the table: kept (lowering it could hit the table)
    np.testing.assert_allclose(ex._on_table("shaft2", high), high)
    ex._scene_points = lambda: None
    np.testing.assert_allclose(ex._on_table("shaft2", T), T)


def test_the_part_to_pick_is_taken_upright_within_the_table_prior(cell):
    """A gear half hidden by the person's hand was estimated 10° tilted on the table (bench seed 7205; grasped along
    that axis a fingertip went into the table, 512 N). The part to pick stands on its flat bottom: within 15° it is
    upright; the 3° prior for everything else is left as it was."""
    ex = _executor(cell)
    T = G.make_T(G.axis_angle_to_R(np.array([1.0, 0.0, 0.0]), math.radians(10.0)), [0.4, 0.25, 0.0])
    assert G.axis_tilt(ex._upright(T, ex.cfg.table_upright_deg)[:3, :3], np.eye(3)) < 1e-9
    assert G.axis_tilt(ex._upright(T)[:3, :3], np.eye(3)) == pytest.approx(math.radians(10.0))


def test_the_clamped_plate_is_believed_from_all_its_views_of_the_case(cell):
    """Covered by the parts mounted on it, clutter and the held part, the baseplate's estimate slid 1.8 mm within one
    procedure (bench seed 7102: shaft2's CAD place on it taken 2.1 mm off, gear2 stuck on the shaft's top). The plate
    is clamped: its estimates of the whole case are fused, one off by more than 4 mm is left out, and a mounted shaft
    stands at its CAD place on that belief."""
    ex = _executor(cell)
    ex.mounted = ["shaft1"]
    rng = np.random.default_rng(0)
    T_b_plate = G.invert(ex.robot.T_world_base) @ T_PLATE
    seen: dict = {}
    for i in range(40):  # earlier procedures: good views (0.2 mm noise)
        ex._seen_ref("baseplate", G.make_T(T_b_plate[:3, :3], T_b_plate[:3, 3] + rng.normal(0, 2e-4, 3)), seen)
        if i % 10 == 0:
            ex._avg = {}  # a new procedure
    for _ in range(10):  # now covered: 1.8 mm off
        ex._seen_ref("baseplate", G.make_T(T_b_plate[:3, :3], T_b_plate[:3, 3] + [0.0018, 0, 0]), seen)
    ex._seen_ref("baseplate", G.make_T(T_b_plate[:3, :3], T_b_plate[:3, 3] + [0.006, 0, 0]), seen)  # an outlier
    assert np.linalg.norm(seen["baseplate"][:3, 3] - T_b_plate[:3, 3]) < 5e-4
    T_shaft_seen = T_b_plate @ ex.spec.T_base_part_mounted("shaft1")
    T_shaft_seen[:3, 3] += [0.002, 0.0, 0.010]  # read beside and high
    T = ex._seen_ref("shaft1", T_shaft_seen, seen)
    np.testing.assert_allclose(T[:3, 3], (seen["baseplate"] @ ex.spec.T_base_part_mounted("shaft1"))[:3, 3])


def test_a_mounted_shaft_stands_upright_at_its_place_on_the_plate(cell):
    """A shaft the robot mounted, seen from above, reads tilted by 0.6-5° (1-4 mm at its top) while it stands
    upright in its hole (ground truth, bench seeds 7000-7202): it is believed upright at its CAD place; a part lying
    on the table, not mounted, keeps its estimate beyond the 3° prior."""
    ex = _executor(cell)
    ex.mounted = ["shaft1"]
    T_b_plate = G.invert(ex.robot.T_world_base) @ T_PLATE
    M = T_b_plate @ ex.spec.T_base_part_mounted("shaft1")
    tilted = M @ G.make_T(G.axis_angle_to_R(np.array([1.0, 1.0, 0.0]) / math.sqrt(2), math.radians(5.0)),
                          [0.001, -0.001, 0.009])
    T = ex._ref_pose("shaft1", tilted, True, T_b_plate)
    np.testing.assert_allclose(T[:3, 3], M[:3, 3], atol=1e-9)
    assert G.axis_tilt(T[:3, :3], M[:3, :3]) < 1e-9
    loose = ex._ref_pose("shaft1", tilted, False, T_b_plate)
    assert G.axis_tilt(loose[:3, :3], M[:3, :3]) == pytest.approx(math.radians(5.0))


def test_a_part_hidden_by_the_arm_is_looked_for_from_home(cell):
    """The arm, hovering low after letting the last part go, hid the part to pick (bench seed 7104: "gear2 not
    found by the camera"), and the open fingers at the pre-grasp pose hide it too (7202: grasped where it had been,
    after a person had moved it). The executor looks again from its home pose, above the camera's view of the work
    area, and goes on: here the part is where it was, and it is picked and inserted."""
    from gt_helpers import ArmShadowObserver

    obs = ArmShadowObserver(cell)
    ex = Executor(cell, obs, synthetic_skill(["shaft1"]), ExecConfig())
    T_above = G.invert(ex.robot.T_world_base) @ cell.T_world("shaft1")
    T_above = G.make_T(np.diag([1.0, -1.0, -1.0]), T_above[:3, 3] + [0.0, 0.0, 0.12])
    assert ex.servo.joint_move(T_above, 1.0) == "ok"
    out = ex.run_procedure(0)
    assert obs.hidden >= 2  # at the start and at the pre-grasp pose
    assert out.status == "released", out
    assert score_procedure(cell, "shaft1", "baseplate").success


def test_the_goal_keeps_the_turn_the_grasp_needs(cell):
    """When the grasp needs the part turned at the goal (plan_grasp's goal_turn_rad: whole tooth pitches for a
    gear), every goal of the procedure keeps that turn: the tooth phase with the mate is unchanged, the yaw is
    the turn's."""
    ex = Executor(cell, GroundTruthObserver(cell), synthetic_skill(["gear0", "gear1"]), ExecConfig())
    proc = ex.skill.procedures[1]
    T_b_plate = G.invert(ex.robot.T_world_base) @ T_PLATE
    seen = {k: T_b_plate @ ex.spec.T_base_part_mounted(k) for k in ("gear0", "shaft1")}
    seen["baseplate"] = T_b_plate
    T_b_ref = seen[proc.reference]  # gear1's reference: shaft1
    T_b_part = G.make_T(G.rot_z(0.7), [0.4, 0.25, 0.0])
    b = Belief("gear1", T_base_ref=T_b_ref, goal=proc.goal_pose, seen={**seen, "gear1": T_b_part})
    g0 = ex._goal(proc, b)
    pitch = 2 * math.pi / ex.spec.parts["gear1"].teeth
    b.turn_rad = 3 * pitch
    g3 = ex._goal(proc, b)
    np.testing.assert_allclose(g3[:3, 3], g0[:3, 3])
    turn = math.atan2(*(g0[:3, :3].T @ g3[:3, :3])[[1, 0], 0])
    assert turn == pytest.approx(3 * pitch, abs=1e-9)


def test_a_gear_left_high_on_its_shaft_is_pressed_home():
    """A gear let go to slide home stuck on its shaft, tilted, one side on its mate's teeth (bench seed 7000: gear2
    +4.9 mm, 6.5°). Seen high after the retreat, it is pushed down by the open fingertips on either side of the
    shaft, and seats."""
    from gt_helpers import mounted_layout

    c = Cell(CellConfig(robot=RobotConfig(control_hz=120.0),
                        camera=CameraConfig(width=64, height=48, fx=60, fy=60, renderer="tiny", depth_noise=False)))
    try:
        c.add_part("baseplate", T_PLATE, fixed=True)
        for k, T in mounted_layout(["gear0", "shaft1"], T_PLATE).items():
            allow_sleep(c, c.add_part(k, T))
        ex = Executor(c, GroundTruthObserver(c, 0.0003, math.radians(0.3), seed=3), synthetic_skill(["gear1"]),
                      ExecConfig())
        D = G.invert(ex.spec.T_base_part_mounted("gear1")) @ ex.spec.T_base_part_mounted("gear0")
        u = D[:3, 3] / np.linalg.norm(D[:3, 3])
        lean_axis = np.cross([0.0, 0.0, 1.0], u) / np.linalg.norm(np.cross([0.0, 0.0, 1.0], u))
        M = T_PLATE @ ex.spec.T_base_part_mounted("gear1")  # tilted 5° onto gear0, half a tooth off, 4 mm up
        T = M @ G.make_T(G.axis_angle_to_R(lean_axis, math.radians(-5.0)) @ G.rot_z(math.pi / 20), [0, 0, 0.004])
        c.add_part("gear1", T)
        c.step_seconds(1.5)
        before = score_procedure(c, "gear1", "shaft1")
        assert not before.success and before.height_mm > 1.5, before  # it does not slide home by itself
        proc = ex.skill.procedures[0]
        ex.current, ex.mounted = 0, ["gear0", "shaft1"]
        T_wb = ex.robot.T_world_base
        ex.placed["gear1"] = G.invert(T_wb) @ c.T_world("gear1")
        seen = {k: G.invert(T_wb) @ c.T_world(k) for k in ("baseplate", "gear0", "shaft1")}
        ex.monitor.rebase("retreat")
        outcome = ProcedureOutcome("gear1", "shaft1")
        ex._press_if_high(proc, G.invert(T_wb) @ M, seen, outcome)
        c.step_seconds(1.0)
        after = score_procedure(c, "gear1", "shaft1")
        assert "pressed" in outcome.insert_status, outcome
        assert after.success, after
        assert ex.monitor.tripped is None
    finally:
        c.close()
