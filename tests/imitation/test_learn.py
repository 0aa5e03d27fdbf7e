"""learn's parts on constructed inputs: chain (goal, trajectory, gaps), grasp from fingertip marks, skill file."""

import dataclasses
import functools
import json
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from pipeline import geometry as G
from pipeline.errors import UserError
from pipeline.imitation.chain import (
    chain_entry,
    fill_track,
    hidden_insertion_end,
    mean_pose,
    one_move_per_part,
    refine_references,
    resolve_chain,
    snap_coaxial,
)
from pipeline.imitation.dmp import CartesianDMP
from pipeline.imitation.grasp import grasp_from_demo
from pipeline.imitation.learn import check_chain, check_unmoved
from pipeline.imitation.skill import Skill, SkillProcedure, load_skill
from pipeline.product import load_assembly
from pipeline.representation.hand import fingertips_in_frame

K = G.intrinsics_matrix(600.0, 600.0, 319.5, 239.5)
FPS = 30.0


def _min_jerk(s):
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _scene(rng, noise_m=0.0):
    """Reference at rest 0.9 m in front of the camera; target lifted from the table and put onto it."""
    T_cam_world = G.make_T(G.axis_angle_to_R([1, 0, 0], np.radians(-120)), [0.0, 0.1, 0.9])
    T_w_ref = G.make_T(G.rot_z(0.3), [0.0, 0.0, 0.0])
    T_ref_goal = G.make_T(G.rot_z(0.7), [0.03, -0.01, 0.012])
    start = G.make_T(G.rot_z(-0.4), [0.15, 0.08, 0.0])
    n, a, b = 200, 40, 160
    poses = np.zeros((n, 2, 4, 4))
    for i in range(n):
        s = _min_jerk(np.clip((i - a) / (b - a), 0, 1))
        p = (1 - s) * start[:3, 3] + s * T_ref_goal[:3, 3] + np.array([0, 0, 0.08 * np.sin(np.pi * s)])
        yaw = -0.4 + s * 1.1
        T_ref_t = G.make_T(G.rot_z(yaw), p)
        poses[i, 0] = T_cam_world @ T_w_ref
        poses[i, 1] = T_cam_world @ T_w_ref @ T_ref_t
    poses[:, :, :3, 3] += rng.normal(0, noise_m, (n, 2, 3))
    valid = np.ones((n, 2), bool)
    proc = SimpleNamespace(target="gear0", reference="baseplate", i_start=a + 3, i_end=b)
    return poses, valid, proc, T_ref_goal


def test_chain_recovers_goal_and_relative_trajectory():
    poses, valid, proc, T_ref_goal = _scene(np.random.default_rng(0), noise_m=0.0005)
    e = chain_entry(poses, valid, ["baseplate", "gear0"], proc, FPS)
    assert np.linalg.norm(e.T_ref_target_goal[:3, 3] - T_ref_goal[:3, 3]) < 0.5e-3
    assert G.rotation_distance(e.T_ref_target_goal[:3, :3], T_ref_goal[:3, :3]) < np.radians(0.5)
    assert e.demo_Y.shape == (len(e.demo_T), 7) and np.isclose(e.demo_T[1] - e.demo_T[0], 1 / FPS)
    # starts at rest before the lift (one settle window before the rising edge), ends at the goal
    assert np.linalg.norm(e.demo_Y[0, :3] - np.array([0.15, 0.08, 0.0])) < 2e-3
    assert np.linalg.norm(e.demo_Y[-1, :3] - T_ref_goal[:3, 3]) < 2e-3


def test_chain_fills_a_loss_and_refuses_an_unseen_part():
    poses, valid, proc, T_ref_goal = _scene(np.random.default_rng(1))
    valid[80:110, 1] = False  # the hand hides the part for a second
    poses[80:110, 1] = np.nan
    e = chain_entry(poses, valid, ["baseplate", "gear0"], proc, FPS)
    assert e.filled_frames == 30 and np.all(np.isfinite(e.demo_Y))
    valid[:, 0] = False
    with pytest.raises(ValueError, match="baseplate"):
        chain_entry(poses, valid, ["baseplate", "gear0"], proc, FPS)


def test_a_part_never_seen_moving_borrows_the_shape_of_a_seen_procedure():
    """The part is seen resting before its lift and seated after its release, with every frame of its motion hidden
    (in the hand, no fingertip in view): no trajectory of its own. Given a seen procedure of the same demo, its path
    runs from the part's rest to its seat with the seen one's lift (8 cm arc here); without one, a clear error."""
    from pipeline.imitation.chain import UnseenMotion

    poses, valid, proc, T_ref_goal = _scene(np.random.default_rng(2))
    seen = chain_entry(poses, valid, ["baseplate", "gear0"], proc, FPS)
    valid[proc.i_start - 5:proc.i_end, 1] = False
    poses[proc.i_start - 5:proc.i_end, 1] = np.nan
    with pytest.raises(UnseenMotion, match="tracked in only 5 of"):  # the settle window before the rising edge
        chain_entry(poses, valid, ["baseplate", "gear0"], proc, FPS)
    e = chain_entry(poses, valid, ["baseplate", "gear0"], proc, FPS, shape=seen)
    assert e.shape_from == "gear0→baseplate" and np.all(np.isfinite(e.demo_Y))
    assert np.linalg.norm(e.demo_Y[0, :3] - [0.15, 0.08, 0.0]) < 2e-3
    assert np.linalg.norm(e.demo_Y[-1, :3] - T_ref_goal[:3, 3]) < 2e-3
    assert np.abs(e.demo_Y[:, 2].max() - seen.demo_Y[:, 2].max()) < 5e-3  # the seen lift
    assert len(e.demo_Y) == len(seen.demo_Y)
    valid[:, 1] = False  # never seen at all: nothing to place it from
    with pytest.raises(ValueError, match="tracked in only"):
        chain_entry(poses, valid, ["baseplate", "gear0"], proc, FPS, shape=seen)


def test_a_seated_reference_hidden_through_the_procedure_is_taken_from_where_it_was_placed():
    """O⊥ is a shaft put on the plate by an earlier procedure and then not seen at all while the gear is brought
    (a thin part far from the camera, behind the hand): its pose is the one it kept on the plate since it was
    placed; not knowing where it was placed, a clear error."""
    poses2, valid2, proc, T_ref_goal = _scene(np.random.default_rng(3))
    n = len(poses2)
    T_cam_world = poses2[0, 0] @ G.invert(G.make_T(G.rot_z(0.3), [0.0, 0.0, 0.0]))
    poses = np.zeros((n, 3, 4, 4))
    poses[:, 0] = T_cam_world @ G.make_T(G.rot_z(0.1), [-0.05, 0.02, 0.0])  # the plate
    poses[:, 1:] = poses2
    valid = np.ones((n, 3), bool)
    valid[30:, 1] = False  # the shaft, placed by frame 5, is lost before the gear's procedure and never re-found
    poses[30:, 1] = np.nan
    proc = SimpleNamespace(target="gear0", reference="shaft1", i_start=proc.i_start, i_end=proc.i_end)
    labels = ["baseplate", "shaft1", "gear0"]
    with pytest.raises(ValueError, match="shaft1 .O⊥ of gear0. tracked in only 0 frames"):
        chain_entry(poses, valid, labels, proc, FPS)
    e = chain_entry(poses, valid, labels, proc, FPS, ref_placed_at=5)
    assert np.linalg.norm(e.T_cam_ref[:3, 3] - poses2[0, 0][:3, 3]) < 1e-6
    assert np.linalg.norm(e.T_ref_target_goal[:3, 3] - T_ref_goal[:3, 3]) < 0.5e-3


def _shaft_into_its_hole(insert_s: float, rng, noise_m=0.0003):
    """The plate seen from 0.9 m; shaft1 held 35 mm above its seat, pushed home in ``insert_s`` (min-jerk), the
    track stopping where its bottom meets the plate's top (10 mm above the seat) and staying there."""
    spec = load_assembly()
    T_cam_plate = G.make_T(G.axis_angle_to_R([1, 0, 0], np.radians(-120)), [0.0, 0.1, 0.9])
    T_seat = spec.T_base_part_mounted("shaft1")
    n, a = 200, 60
    b_true = a + int(round(insert_s * FPS))
    poses = np.tile(T_cam_plate, (n, 2, 1, 1))
    h_true = 0.035 * (1 - _min_jerk(np.clip((np.arange(n) - a) / (b_true - a), 0, 1)))
    h_seen = np.maximum(h_true, 0.010)
    for i in range(n):
        poses[i, 1] = T_cam_plate @ T_seat @ G.make_T(np.eye(3), [0.0, 0.0, h_seen[i]])
    poses[:, 1, :3, 3] += rng.normal(0, noise_m, (n, 3))
    stalled = int(np.flatnonzero(h_true <= 0.010)[0])  # where Algorithm 1 sees it come to rest
    return poses, np.ones((n, 2), bool), stalled, b_true


def test_a_shaft_whose_track_stops_at_its_hole_ends_when_pushed_home():
    """The tracker sees a shaft's bottom stop at the plate's top as it enters its hole under the hand; the person
    pushes it on for 10 mm (a fast person in 0.15 s, a slow one in 0.6 s). The procedure ends when it is home
    (from the speed it came down with: chain.SMOOTH_STOP), within 0.15 s; not past the next procedure's start,
    nor past the frame the shaft is seen home; a gear onto a shaft (nothing hides its bore) and a track that
    reaches the seat keep their end."""
    labels = ["baseplate", "shaft1"]
    for insert_s in (0.4, 0.8, 1.6):
        poses, valid, stalled, b_true = _shaft_into_its_hole(insert_s, np.random.default_rng(int(10 * insert_s)))
        proc = SimpleNamespace(target="shaft1", reference="baseplate", i_start=20, i_end=stalled + 1)
        end = hidden_insertion_end(proc, poses, valid, labels, FPS, until=len(valid))
        assert abs(end - b_true) <= 0.15 * FPS, (insert_s, stalled, end, b_true)
        assert end - proc.i_end >= 0.5 * (b_true - proc.i_end)  # most of the hidden push is in the procedure
        assert hidden_insertion_end(proc, poses, valid, labels, FPS, until=stalled + 3) == stalled + 3
        seen_home = poses.copy()
        seen_home[stalled + 2 :, 1] = poses[0, 0] @ load_assembly().T_base_part_mounted("shaft1")
        assert hidden_insertion_end(proc, seen_home, valid, labels, FPS, len(valid)) == stalled + 3
        gear = SimpleNamespace(target="gear1", reference="shaft1", i_start=20, i_end=stalled + 1)
        assert hidden_insertion_end(gear, poses, valid, ["shaft1", "gear1"], FPS, len(valid)) == stalled + 1
    poses, valid, stalled, b_true = _shaft_into_its_hole(0.8, np.random.default_rng(0))
    home = poses.copy()
    home[:, 1] = poses[:, 0] @ load_assembly().T_base_part_mounted("shaft1")  # seen all the way: at its seat
    proc = SimpleNamespace(target="shaft1", reference="baseplate", i_start=20, i_end=b_true)
    assert hidden_insertion_end(proc, home, valid, labels, FPS, len(valid)) == b_true


def test_a_part_moved_without_a_procedure_is_named_with_its_times():
    """gear0 rests, is lost for 10 s and is found 20 cm away, seated, with no procedure for it: a clear error naming
    it and when it was last seen where it started; a resting part whose track drifts 1 cm is no such move."""
    n, fps = 600, 30.0
    poses = np.tile(np.eye(4), (n, 2, 1, 1))
    poses[:, 1, :3, 3] = [0.1, 0.0, 0.9]
    poses[300:, 1, :3, 3] = [-0.1, 0.0, 0.9]
    valid = np.ones((n, 2), bool)
    valid[200:300, 1] = False
    with pytest.raises(UserError, match=r"gear0 ends 0.20 m from where it started \(seen there until 6.6 s, at its "
                                        r"new place from 10.0 s\)"):
        check_unmoved([], poses, valid, ["baseplate", "gear0"], fps)
    check_unmoved([SimpleNamespace(target="gear0")], poses, valid, ["baseplate", "gear0"], fps)  # it has one
    valid[200:300, 1] = True  # seen on its way (beside another part's procedure): said so
    poses[200:300, 1, :3, 3] = np.linspace([0.1, 0.0, 0.9], [-0.1, 0.0, 0.9], 100)
    with pytest.raises(UserError, match="tracked in 9[0-9] frames on the way, while another part moved"):
        check_unmoved([], poses, valid, ["baseplate", "gear0"], fps)
    poses[300:, 1, :3, 3] = [0.11, 0.0, 0.9]
    check_unmoved([], poses, valid, ["baseplate", "gear0"], fps)


def test_fill_track_interpolates_rotation_and_position():
    T0, T1 = G.make_T(G.rot_z(0.0), [0, 0, 0]), G.make_T(G.rot_z(1.0), [1, 0, 0])
    Ts = np.stack([T0, T0, T1])
    out = fill_track(Ts, np.array([True, False, True]))
    assert np.allclose(out[1, :3, 3], [0.5, 0, 0])
    assert np.isclose(G.rotation_distance(out[1, :3, :3], G.rot_z(0.5)), 0, atol=1e-9)


def test_mean_pose_and_coaxial_snap():
    rng = np.random.default_rng(2)
    Ts = np.stack([G.make_T(G.rotvec_to_R(rng.normal(0, 0.01, 3)) @ G.rot_z(0.5), rng.normal(0, 1e-3, 3))
                   for _ in range(200)])
    M = mean_pose(Ts)
    assert G.rotation_distance(M[:3, :3], G.rot_z(0.5)) < 0.003 and np.linalg.norm(M[:3, 3]) < 5e-4
    tilted = G.make_T(G.axis_angle_to_R([1, 0, 0], np.radians(2)) @ G.rot_z(0.5), [0, 0, 0.01])
    snapped, tilt = snap_coaxial(tilted)
    assert np.isclose(tilt, 2.0, atol=1e-6) and np.allclose(snapped[:3, 2], [0, 0, 1])
    assert G.rotation_distance(snapped[:3, :3], G.rot_z(0.5)) < np.radians(0.1)
    big = G.make_T(G.axis_angle_to_R([1, 0, 0], np.radians(20)), [0, 0, 0])
    assert np.allclose(snap_coaxial(big)[0], big)  # a real tilt is kept
    off = G.make_T(G.rot_z(0.5), [0.004, -0.002, 0.01])  # a gear read 4.5 mm off its shaft's axis
    assert np.allclose(snap_coaxial(off, on_axle=True)[0][:3, 3], [0, 0, 0.01])
    assert np.allclose(snap_coaxial(off)[0][:3, 3], off[:3, 3])  # not an axle (the baseplate): kept
    far = G.make_T(np.eye(3), [0.02, 0.0, 0.01])
    assert np.allclose(snap_coaxial(far, on_axle=True)[0][:3, 3], far[:3, 3])  # too far to be on it: kept


def _tips_image(thumb_cam, index_cam, size=(480, 640)):
    """A grey image with a magenta and a cyan disc where the tips project, and a depth map of a plane."""
    rgb = np.full((*size, 3), 120, np.uint8)
    depth = np.full(size, 0.9, np.float32)
    for p, colour in ((thumb_cam, (255, 0, 255)), (index_cam, (0, 255, 255))):
        uv = np.round(G.project(K, p)).astype(int)
        cv2.circle(rgb, tuple(int(x) for x in uv), 6, colour, -1)
        cv2.circle(depth, tuple(int(x) for x in uv), 6, float(p[2] - 0.0105), -1)
    return rgb, depth


def test_fingertips_found_and_grasp_across_the_part():
    T_cam_part = G.make_T(G.axis_angle_to_R([1, 0, 0], np.radians(-120)) @ G.rot_z(0.4), [0.02, 0.05, 0.9])
    thumb_p, index_p = np.array([-0.03, 0.004, 0.006]), np.array([0.03, -0.004, 0.006])
    thumb_c, index_c = (G.transform_points(T_cam_part, x) for x in (thumb_p, index_p))
    rgb, depth = _tips_image(thumb_c, index_c)
    th, ix = fingertips_in_frame(rgb, depth, K, G.project(K, T_cam_part[:3, 3]))
    assert np.linalg.norm(th - thumb_c) < 3e-3 and np.linalg.norm(ix - index_c) < 3e-3
    g = grasp_from_demo([(rgb, depth, T_cam_part, G.project(K, T_cam_part[:3, 3]))] * 4, K, cad_height_m=0.012)
    assert g.source == "hand"
    T = g.T_target_tcp
    assert np.linalg.norm(T[:3, 3] - 0.5 * (thumb_p + index_p)) < 3e-3
    assert np.allclose(T[:3, 2], [0, 0, -1])  # approach along the assembly axis, from above
    d = (index_p - thumb_p)[:2] / np.linalg.norm((index_p - thumb_p)[:2])
    assert abs(abs(T[:2, 1] @ d) - 1) < 0.02  # fingers close along the thumb→index line
    assert np.isclose(np.linalg.det(T[:3, :3]), 1.0)


def test_grasp_from_a_closed_hand_seen_in_fewer_than_3_frames_falls_back_to_cad():
    """The tips seen in 5 frames, but closed on the part in only 2 (the hand still closing in the others): no
    evidence of where it held the part (demo 501, gear1: that finger line failed 2 of 20 execute cases)."""
    T_cam_part = G.make_T(G.axis_angle_to_R([1, 0, 0], np.radians(-120)) @ G.rot_z(0.4), [0.02, 0.05, 0.9])
    uv = G.project(K, T_cam_part[:3, 3])

    def frame(half_m):
        tips = (np.array([-half_m, 0.004, 0.006]), np.array([half_m, -0.004, 0.006]))
        return (*_tips_image(*(G.transform_points(T_cam_part, x) for x in tips)), T_cam_part, uv)

    closing = [frame(0.045), frame(0.045), frame(0.045)]
    g = grasp_from_demo(closing + [frame(0.03)] * 2, K, 0.012)
    assert g.source == "cad" and g.detail["frames_closed"] == 2 and g.detail["frames_with_both_tips"] == 5
    assert grasp_from_demo(closing + [frame(0.03)] * 3, K, 0.012).source == "hand"


def test_grasp_falls_back_to_cad_without_marks():
    rgb, depth = np.full((480, 640, 3), 120, np.uint8), np.full((480, 640), 0.9, np.float32)
    g = grasp_from_demo([(rgb, depth, G.make_T(np.eye(3), [0, 0, 0.9]), np.array([320.0, 240.0]))] * 4, K, 0.012)
    assert g.source == "cad" and np.allclose(g.T_target_tcp[:3, 3], [0, 0, 0.006])


def _procedure(target="gear0", reference="baseplate"):
    T = np.linspace(0, 2, 61)
    s = _min_jerk(T / 2)
    Y = np.zeros((61, 7))
    Y[:, 0], Y[:, 2], Y[:, 3] = 0.1 * (1 - s), 0.05 * np.sin(np.pi * s), 1.0
    dmp = CartesianDMP(n_weights=10, regression="lstsq").imitate(T, Y)
    return SkillProcedure(target=target, reference=reference, t_start=1.0, t_end=3.0, goal_pose=G.pq_to_T(Y[-1]),
                          grasp_pose=G.make_T(np.diag([1.0, -1.0, -1.0]), [0, 0, 0.006]), grasp_source="hand",
                          demo_T=T, demo_Y=Y, dmp_params=dmp.to_params())


def test_skill_round_trip_and_dmp(tmp_path):
    skill = Skill(procedures=[_procedure()], fps=30.0, source="demo")
    skill.save(tmp_path / "skill.json")
    back = load_skill(tmp_path)
    p = back.procedures[0]
    assert back.order == ["gear0"] and p.grasp_source == "hand"
    assert np.allclose(p.goal_pose, skill.procedures[0].goal_pose)
    _, Y = p.dmp.plan(start=G.T_to_pq(G.make_T(G.rot_z(0.0), [0.0, 0.1, 0.0])), goal=p.goal_pq)
    assert np.linalg.norm(Y[-1, :3] - p.goal_pq[:3]) < 2e-3


def test_skill_file_errors(tmp_path):
    with pytest.raises(UserError, match="no skill file"):
        load_skill(tmp_path)
    d = Skill(procedures=[_procedure()], fps=30.0).to_dict()
    (tmp_path / "skill.json").write_text(json.dumps({**d, "version": 7}))
    with pytest.raises(UserError, match="version 7"):
        load_skill(tmp_path)
    d["procedures"][0]["target"] = "gear9"
    (tmp_path / "skill.json").write_text(json.dumps(d))
    with pytest.raises(UserError, match="gear9"):
        load_skill(tmp_path)
    (tmp_path / "skill.json").write_text("{not json")
    with pytest.raises(UserError, match="not a readable"):
        load_skill(tmp_path)


def test_chain_check_refuses_impossible_chains():
    P = lambda t, r: SimpleNamespace(target=t, reference=r, t_start=0.0, t_end=1.0)  # noqa: E731
    check_chain([P("gear0", "baseplate"), P("shaft1", "baseplate"), P("gear1", "shaft1")])
    with pytest.raises(UserError, match="found 0 procedures"):
        check_chain([])
    with pytest.raises(UserError, match="more than once"):
        check_chain([P("gear0", "baseplate"), P("gear0", "baseplate")])
    with pytest.raises(UserError, match="only placed later"):
        check_chain([P("gear1", "shaft1"), P("shaft1", "baseplate")])
    with pytest.raises(UserError, match="found 7 procedures"):
        check_chain([P(f"p{k}", "baseplate") for k in range(7)])


@dataclasses.dataclass(frozen=True)
class Placement:
    """A procedure as refine_references reads it."""

    target: str
    reference: str
    i_start: int = 0
    i_end: int = 5


def test_reference_refined_in_3d_for_a_gear_stacked_on_a_gear():
    """gear3 ends over gear2 on shaft2; by pixels it can land on the baseplate's centre (the bug this pins)."""
    labels = ["baseplate", "shaft2", "gear2", "gear3"]
    n = 40
    poses = np.repeat(np.eye(4)[None, None], n, axis=0).repeat(4, axis=1)
    poses[:, 1, :3, 3] = [0.033, 0.012, 0.002]  # shaft2 in its hole, off the plate's centre
    poses[:, 2, :3, 3] = [0.033, 0.012, 0.012]  # gear2 on shaft2
    poses[:, 3, :3, 3] = [0.0335, 0.0118, 0.022]  # gear3 on top of gear2
    valid = np.ones((n, 4), bool)
    out = refine_references([Placement("shaft2", "baseplate"), Placement("gear2", "shaft2"),
                             Placement("gear3", "baseplate")],
                            poses, valid, labels, FPS)
    assert [p.reference for p in out] == ["baseplate", "shaft2", "shaft2"]


@dataclasses.dataclass(frozen=True)
class Interval:
    target: str
    reference: str
    i_start: int
    i_end: int
    t_start: float
    t_end: float


def mk(target: str, reference: str, a: int, b: int) -> Interval:
    return Interval(target, reference, a, b, a / FPS, b / FPS)


def test_each_part_moves_once_disturbances_dropped():
    out = one_move_per_part([mk("shaft1", "baseplate", 0, 90), mk("gear1", "shaft1", 200, 300),
                             mk("shaft1", "gear1", 320, 350),  # the insertion jostles the shaft: not gear1's motion
                             mk("gear3", "baseplate", 400, 500), mk("shaft1", "gear3", 540, 560)])
    assert [(p.target, p.i_start, p.i_end) for p in out] == [("shaft1", 0, 90), ("gear1", 200, 300),
                                                            ("gear3", 400, 500)]


def test_support_hidden_after_landing_is_read_from_before():
    """A gear landing around its shaft hides it (the shaft's track goes invalid): the shaft's pose from the
    frames just before the end still identifies it as the support (regression: seed 301, gear1 → baseplate)."""
    labels = ["baseplate", "shaft1", "gear1"]
    n = 60
    poses = np.repeat(np.eye(4)[None, None], n, axis=0).repeat(3, axis=1)
    poses[:, 1, :3, 3] = [-0.03, 0.01, 0.002]  # shaft1 in its hole
    poses[:, 2, :3, 3] = [-0.03, 0.01, 0.012]  # gear1 on shaft1 once placed
    valid = np.ones((n, 3), bool)
    valid[30:, 1] = False  # shaft1 hidden from the gear's landing on
    Proc = functools.partial(Placement, i_start=10, i_end=30)
    out = refine_references([Proc("gear1", "baseplate")], poses, valid, labels, FPS)
    assert out[0].reference == "shaft1"
    valid[:, 1] = False  # never seen: no evidence, the segmentation's O⊥ stays
    assert refine_references([Proc("gear1", "baseplate")], poses, valid, labels, FPS)[0].reference == "baseplate"


def test_o_plus_rest_is_read_over_a_second_not_its_first_re_locking_frames():
    """seed 406: gear1's track read 9 mm off its shaft for the first 0.3 s after the release (re-locking as the
    hand withdrew): its rest position over a second still puts it on the shaft."""
    labels = ["baseplate", "shaft1", "gear1"]
    n = 90
    poses = np.repeat(np.eye(4)[None, None], n, axis=0).repeat(3, axis=1)
    poses[:, 1, :3, 3] = [-0.03, 0.01, 0.002]  # shaft1 in its hole
    poses[:, 2, :3, 3] = [-0.03, 0.01, 0.012]  # gear1 on it once placed …
    poses[30:39, 2, :3, 3] += [0.0, -0.0095, 0.0]  # … read 9.5 mm off for 0.3 s after the end
    valid = np.ones((n, 3), bool)
    out = refine_references([Placement("gear1", "baseplate", 10, 30)], poses, valid, labels, FPS)
    assert out[0].reference == "shaft1"


def test_o_perp_is_read_where_o_plus_rests_once_its_track_has_settled():
    """shaft2's tracker, dragged onto shaft1 under the hand, read shaft2 on shaft1 for 0.5 s after the end; then it
    was found again in its own hole (two look-alikes in one place). O+'s rest is its last second within 2 s of the
    end: on the plate, beside shaft1 — not on shaft1 (the median of the first second straddled the two)."""
    labels = ["baseplate", "shaft1", "shaft2"]
    n = 120
    poses = np.repeat(np.eye(4)[None, None], n, axis=0).repeat(3, axis=1)
    poses[:, 1, :3, 3] = [-0.005, -0.02, 0.002]  # shaft1 in its hole
    poses[:, 2, :3, 3] = [0.033, 0.012, 0.002]  # shaft2 in its own …
    poses[30:47, 2, :3, 3] = [-0.002, -0.018, 0.001]  # … but read on shaft1 for 17 frames after the end
    valid = np.ones((n, 3), bool)
    out = refine_references([Placement("shaft2", "shaft1", 10, 30)], poses, valid, labels, FPS)
    assert out[0].reference == "baseplate"


def test_support_placed_earlier_is_read_from_its_consensus_on_the_plate():
    """A shaft placed by an earlier procedure whose track drifts as a gear lands on it (the gear hides it; demo
    seed 0: shaft1 read 12 mm off): its pose on the plate since its placement still makes it the support."""
    labels = ["baseplate", "shaft1", "gear1"]
    n = 120
    poses = np.repeat(np.eye(4)[None, None], n, axis=0).repeat(3, axis=1)
    poses[:, 1, :3, 3] = [-0.03, 0.01, 0.002]  # shaft1 in its hole from frame 20 on
    poses[:20, 1, :3, 3] = [0.10, 0.05, 0.0]  # … on the table before
    poses[:, 2, :3, 3] = [0.12, -0.05, 0.0]
    poses[95:, 2, :3, 3] = [-0.03, 0.01, 0.012]  # gear1 on shaft1 once placed
    poses[80:, 1, :3, 3] += [0.0, -0.0125, -0.016]  # the shaft's track drifts as the gear comes down over it
    valid = np.ones((n, 3), bool)
    procs = [Placement("shaft1", "baseplate", 5, 20), Placement("gear1", "baseplate", 70, 95)]
    out = refine_references(procs, poses, valid, labels, FPS)
    assert [p.reference for p in out] == ["baseplate", "shaft1"]
    # without the shaft's own placement in the chain there is no consensus to read: the drifted track misses
    assert refine_references(procs[1:], poses, valid, labels, FPS)[0].reference == "baseplate"
    # seed 706: the shaft hidden all through the gear's procedure (gear and hand over it) — its consensus on the
    # plate before, composed with the plate near the end, still makes it the support
    valid[60:, 1] = False
    out = refine_references(procs, poses, valid, labels, FPS)
    assert [p.reference for p in out] == ["baseplate", "shaft1"]


def test_same_part_again_after_a_dropped_disturbance_is_one_procedure():
    # gear1's O⊥ is wrong in the first piece, so the shaft's jostle is not recognised as its reference's
    out = one_move_per_part([mk("shaft1", "baseplate", 0, 90), mk("gear1", "gear0", 631, 679),
                             mk("shaft1", "gear1", 701, 721), mk("gear1", "shaft1", 725, 756),
                             mk("gear1", "shaft1", 900, 950)])  # 4.8 s later: not a continuation, dropped
    assert [(p.target, p.i_start, p.i_end) for p in out] == [("shaft1", 0, 90), ("gear1", 631, 756)]


def test_o_perp_is_checked_again_at_the_merged_end():
    """gear1's first piece ends with the gear held in the air, before it reaches its shaft (no support there: the
    segmentation's O⊥, the baseplate, stays); hidden in the hand, it is then put onto shaft1. Merged into one
    procedure, its O⊥ is read again where the merged procedure ends: shaft1."""
    labels = ["baseplate", "shaft1", "gear1"]
    n = 200
    poses = np.repeat(np.eye(4)[None, None], n, axis=0).repeat(3, axis=1)
    poses[:, 1, :3, 3] = [-0.03, 0.01, 0.002]  # shaft1 in its hole from frame 20 on
    poses[:20, 1, :3, 3] = [0.10, 0.05, 0.0]
    poses[:, 2, :3, 3] = [0.12, -0.05, 0.0]  # gear1 on the table …
    poses[60:, 2, :3, 3] = [0.20, 0.20, 0.10]  # … held 10 cm up, away from the plate, after its first piece …
    poses[130:, 2, :3, 3] = [-0.03, 0.01, 0.012]  # … and on shaft1 after the second
    valid = np.ones((n, 3), bool)
    valid[100:130, 2] = False  # hidden in the hand on its way down
    procs = [mk("shaft1", "baseplate", 5, 20), mk("gear1", "baseplate", 30, 60), mk("gear1", "baseplate", 100, 130)]
    merged_once = one_move_per_part(refine_references(procs, poses, valid, labels, FPS))
    assert [(p.target, p.reference, p.i_end) for p in merged_once] == [("shaft1", "baseplate", 20),
                                                                       ("gear1", "baseplate", 130)]
    out = resolve_chain(procs, poses, valid, labels, FPS)
    assert [(p.target, p.reference, p.i_start, p.i_end) for p in out] == [("shaft1", "baseplate", 5, 20),
                                                                          ("gear1", "shaft1", 30, 130)]


def test_symmetric_parts_tracks_are_unwrapped_about_their_axis():
    from pipeline.imitation.chain import unwrap_symmetry

    rng = np.random.default_rng(4)
    n = 40
    tilt = G.axis_angle_to_R([1, 0, 0], np.radians(3))
    true = [G.make_T(tilt @ G.rot_z(0.01 * k), [0.001 * k, 0, 0]) for k in range(n)]
    pitch = 2 * np.pi / 20
    # a gear reported with whole-pitch jumps; a shaft reported at any turn about its axis
    gear = np.stack([T @ G.make_T(G.rot_z(pitch * rng.integers(-5, 6)), np.zeros(3)) for T in true])
    shaft = np.stack([T @ G.make_T(G.rot_z(rng.uniform(-np.pi, np.pi)), np.zeros(3)) for T in true])
    g = unwrap_symmetry(gear, pitch)
    steps = [G.rotation_distance(g[k - 1][:3, :3], g[k][:3, :3]) for k in range(1, n)]
    assert max(steps) < 0.02 and np.allclose(g[:, :3, 3], gear[:, :3, 3])
    s = unwrap_symmetry(shaft, 0.0)
    assert max(G.rotation_distance(s[0][:3, :3], s[k][:3, :3]) for k in range(n)) < np.radians(4)
    assert np.allclose(s[:, :3, 2], np.stack(true)[:, :3, 2])  # the axis itself is kept
    base = unwrap_symmetry(gear, 2 * np.pi)
    assert np.allclose(base, gear)  # no symmetry: untouched
