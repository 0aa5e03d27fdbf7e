"""CAD-model tracker, Perception API, representation file and replay input checks, on scenes rendered here.

Ground truth (poses, segmentation boxes) comes from the simulator in the test: test scaffolding only.
"""

import json
import shutil
from types import SimpleNamespace

import cv2
import numpy as np
import pybullet as p
import pytest

from pipeline import geometry as G
from pipeline.bench.tracker import rotation_error_deg
from pipeline.errors import UserError
from pipeline.io.recording import TUM_DEPTH_SCALE_M, CameraInfo, Recording, encode_depth
from pipeline.io.representation import Representation
from pipeline.product import CAD_DIR, load_assembly
from pipeline.representation.perception import Perception
from pipeline.representation.replay import replay
from pipeline.representation.tracker import model as vm
from pipeline.representation.tracker.modalities import Frame
from pipeline.representation.tracker.tracker import PartTracker
from pipeline.sim.bullet import load_urdf_at, set_base_T
from pipeline.sim.camera import CameraConfig, disconnect, look_at, render, setup_renderer

W, H = 320, 240  # half the recording's size at the same pixel size (fx = 600): parts look as in a demo
TARGET = np.array([0.5, 0.0, 0.0])
EYE = TARGET + np.array([0.70, 0.28, 0.58])  # the recorder's viewing direction, 0.95 m away
TABLE_RGBA = (0.78, 0.74, 0.68, 1.0)


class Scene:
    def __init__(self, part: str, seed: int = 0, renderer: str = "auto"):
        self.client = p.connect(p.DIRECT)
        self.cfg = CameraConfig(width=W, height=H, fx=600.0, fy=600.0, T_world_cam=look_at(EYE, TARGET),
                                renderer=renderer)
        setup_renderer(self.client, self.cfg)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.6, 0.6, 0.001], rgbaColor=TABLE_RGBA,
                                  physicsClientId=self.client)
        p.createMultiBody(0, -1, vis, [0.5, 0, -0.001], physicsClientId=self.client)
        self.body = load_urdf_at(load_assembly().parts[part].urdf, np.eye(4), self.client, fixed=True)
        self.rng = np.random.default_rng(seed)
        self.camera = CameraInfo.from_json(self.cfg.to_json_dict())
        self.part = part

    def render(self, T_world_part):
        set_base_T(self.body, T_world_part, self.client)
        f = render(self.client, self.cfg, self.rng)
        T_cam_part = G.invert(self.cfg.T_world_cam) @ T_world_part
        return f.rgb, f.depth_m, self._box(f.seg), T_cam_part

    def _box(self, seg):
        v, u = np.nonzero((seg & ((1 << 24) - 1)) == self.body)
        return None if len(u) < 10 else np.array([u.min(), v.min(), u.max() + 1, v.max() + 1], float)

    def close(self):
        disconnect(self.client)


def table_pose(x, y, yaw, z=0.0):
    return G.make_T(G.rot_z(yaw), [x, y, z])


def errors(T_est, T_gt, part):
    return (np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]) * 1000,
            float(rotation_error_deg(T_est[:3, :3], T_gt[:3, :3], part)))


class BoxSource:
    """detect(rgb) from the simulator's segmentation (test scaffolding)."""

    def __init__(self, label):
        self.label, self.box = label, None

    def __call__(self, rgb):
        return [] if self.box is None else [SimpleNamespace(label=self.label, score=0.9, box=self.box)]


@pytest.fixture(scope="module")
def gear_scene():
    s = Scene("gear1")
    yield s
    s.close()


def test_model_is_cached_and_rebuilt_when_the_mesh_changes(tmp_path):
    cad = tmp_path / "cad"
    cad.mkdir()
    shutil.copy(CAD_DIR / "shaft1.obj", cad / "shaft1.obj")
    m = vm.load_model("shaft1", cad, tmp_path / "cache")
    assert m.contour_pts.shape[1:] == (vm.PARAMS["n_contour"], 3) and len(m.views) == 642
    first = list((tmp_path / "cache").glob("shaft1-*.npz"))
    assert len(first) == 1
    # surface normals face the view they were taken from; contour normals are ⟂ to it
    assert np.all(np.einsum("vnk,vk->vn", m.surface_normals, m.views) >= -1e-6)
    assert np.abs(np.einsum("vnk,vk->vn", m.contour_normals, m.views)).max() < 1e-6
    with open(cad / "shaft1.obj", "a") as f:
        f.write("# changed\n")
    vm.load_model.cache_clear()
    vm.load_model("shaft1", cad, tmp_path / "cache")
    second = list((tmp_path / "cache").glob("shaft1-*.npz"))
    assert len(second) == 1 and second != first


def test_tracks_a_moving_part_within_2mm_2deg(gear_scene):
    s = gear_scene
    n = 40
    trk = PartTracker("gear1")
    worst = (0.0, 0.0)
    for k in range(n):
        a = k / (n - 1)
        T = G.make_T(G.rot_z(np.radians(25 * a)) @ G.axis_angle_to_R([1, 0, 0], np.radians(12 * a)),
                     TARGET + [0.04 * a, 0.02 * a, 0.03 * np.sin(np.pi * a)])
        rgb, depth, box, T_gt = s.render(T)
        frame = Frame.make(rgb, depth, s.camera.K)
        if k == 0:
            assert trk.init_from_box(frame, box, s.camera.T_base_cam[:3, :3].T @ [0, 0, 1.0])
        else:
            trk.track(frame)
        et, er = errors(trk.T, T_gt, "gear1")
        worst = (max(worst[0], et), max(worst[1], er))
        assert trk.valid
    assert worst[0] < 2.0 and worst[1] < 2.0, worst


def test_reinitialises_after_the_part_is_teleported(gear_scene):
    s = gear_scene
    src = BoxSource("gear1")
    per = Perception(s.camera, detect=src, parts=["gear1"])
    for k in range(12):
        T = table_pose(0.5 + (0.15 if k >= 4 else 0.0), 0.0 - (0.08 if k >= 4 else 0.0), 0.3)
        rgb, depth, src.box, T_gt = s.render(T)
        per.step(rgb, depth)
        if k == 3:
            assert errors(per.trackers["gear1"].T, T_gt, "gear1")[0] < 2.0
    et, er = errors(per.trackers["gear1"].T, T_gt, "gear1")
    assert per.reinits["gear1"] >= 1 and et < 2.0 and er < 2.0, (et, er, per.reinits)


def _cover(rgb, depth, box, visible_frac):
    """An occluder 5 cm in front of the part (skin-coloured) over all of ``box`` but its right ``visible_frac``."""
    rgb, depth = rgb.copy(), depth.copy()
    x1, y1, x2, y2 = box.astype(int)
    xe = int(x2 - visible_frac * (x2 - x1))
    z = np.median(depth[y1:y2, x1:x2][depth[y1:y2, x1:x2] > 0])
    depth[y1 - 4:y2 + 4, x1 - 4:xe] = z - 0.05
    rgb[y1 - 4:y2 + 4, x1 - 4:xe] = (225, 180, 150)
    return rgb, depth


def _tracked_at_rest(s, T):
    rgb, depth, box, T_gt = s.render(T)
    trk = PartTracker("gear1")
    assert trk.init_from_box(Frame.make(rgb, depth, s.camera.K), box, s.camera.T_base_cam[:3, :3].T @ [0, 0, 1.0])
    for _ in range(3):
        trk.track(Frame.make(rgb, depth, s.camera.K))
    assert trk.valid
    return trk, rgb, depth, box, T_gt


def test_a_mostly_covered_part_stays_valid_only_while_its_visible_rest_confirms_it(gear_scene):
    s = gear_scene
    T = table_pose(0.5, 0.0, 0.2)
    trk, rgb, depth, box, T_gt = _tracked_at_rest(s, T)
    for _ in range(5):  # a hand over 85 % of it: what is left in view still shows the part where it was
        trk.track(Frame.make(*_cover(rgb, depth, box, 0.15), s.camera.K))
    assert trk.visible < trk.cfg.min_visible and trk.valid and errors(trk.T, T_gt, "gear1")[0] < 2.0
    # the hand takes it away (4 cm) under the same cover: the uncovered strip shows table, not the gear
    rgb2, depth2, _, _ = s.render(table_pose(0.5, 0.04, 0.2))
    for _ in range(3):
        trk.track(Frame.make(*_cover(rgb2, depth2, box, 0.15), s.camera.K))
    assert not trk.valid


def test_a_part_at_rest_keeps_its_pose_and_a_moved_one_is_followed(gear_scene, monkeypatch):
    s = gear_scene
    T = table_pose(0.5, 0.0, 0.2)
    trk, *_ = _tracked_at_rest(s, T)
    refines = []
    full = trk.refine
    monkeypatch.setattr(trk, "refine", lambda *a, **k: refines.append(1) or full(*a, **k))
    for _ in range(4):  # fresh sensor noise each frame, the gear does not move: one Gauss-Newton step, no schedule
        rgb, depth, _, T_gt = s.render(T)
        trk.track(Frame.make(rgb, depth, s.camera.K))
        assert trk.valid and errors(trk.T, T_gt, "gear1")[0] < 1.0
    assert not refines
    # creeping 0.3 mm per frame (a part nudged by the hand): the held pose never lags by more than ~1 mm
    for k in range(1, 11):
        rgb, depth, _, T_gt = s.render(table_pose(0.5 + 0.0003 * k, 0.0, 0.2))
        trk.track(Frame.make(rgb, depth, s.camera.K))
        assert trk.valid and errors(trk.T, T_gt, "gear1")[0] < 1.5
    # pushed 4 mm at once: the step from the held pose is large, the full coarse-to-fine schedule follows it
    refines.clear()
    rgb, depth, _, T_gt = s.render(table_pose(0.5 + 0.0033, 0.004, 0.2))
    trk.track(Frame.make(rgb, depth, s.camera.K))
    assert refines and trk.valid and errors(trk.T, T_gt, "gear1")[0] < 1.0


@pytest.mark.parametrize("converge", [True, False])
def test_a_part_seen_again_is_converged_in_that_frame(gear_scene, monkeypatch, converge):
    """Hidden by the hand, the gear is moved 8 mm; seen again, its tracker starts from the held pose: the frame it is
    valid again, its pose is converged (the longer schedule), not crept towards over the next frames — without that
    step (the regular schedule alone) the same frame is left millimetres off."""
    s = gear_scene
    trk, rgb, depth, box, _ = _tracked_at_rest(s, table_pose(0.5, 0.0, 0.2))
    for _ in range(2):
        trk.track(Frame.make(*_cover(rgb, depth, box, 0.0), s.camera.K))
    assert not trk.valid
    if not converge:
        monkeypatch.setattr(trk, "_converge", lambda frame: None)
    rgb, depth, _, T_gt = s.render(table_pose(0.5 + 0.006, -0.0053, 0.2))
    trk.track(Frame.make(rgb, depth, s.camera.K))
    err = errors(trk.T, T_gt, "gear1")[0]
    assert trk.valid
    assert err < 0.7 if converge else err > 1.0, err


def test_the_motion_model_extrapolates_only_well_seen_fits(gear_scene):
    s = gear_scene
    trk, rgb, depth, box, _ = _tracked_at_rest(s, table_pose(0.5, 0.0, 0.2))
    assert trk.T_prev is not None  # fully in view and valid: its last increment is extrapolated next frame
    trk.track(Frame.make(*_cover(rgb, depth, box, 0.4), s.camera.K))  # 60 % covered: valid, but an axis may be unseen
    assert trk.valid and trk.visible < trk.cfg.velocity_min_visible and trk.T_prev is None


def test_a_refresh_replaces_a_valid_track_only_with_a_valid_better_fit(gear_scene):
    s = gear_scene
    trk, rgb, depth, box, _ = _tracked_at_rest(s, table_pose(0.5, 0.0, 0.2))
    per = Perception(s.camera, detect=lambda rgb: [], parts=["gear1"])
    per.trackers["gear1"] = trk
    T_held, frame = trk.T.copy(), Frame.make(rgb, depth, s.camera.K)
    trk.quality = 0.85  # a mediocre valid track: what a refresh re-initialises from a box

    def fit(valid):
        def init_from_box(frame, box, up, rots=()):  # a fit 10 mm off along the axis that scores higher
            trk.T = T_held.copy()
            trk.T[:3, 3] += 0.01 * trk.T[:3, 2]
            trk.quality, trk.valid, trk.visible = 0.95, valid, 0.6 if valid else 0.25
            return True
        return init_from_box

    trk.init_from_box = fit(valid=False)  # too little in view to be valid (a shaft stub under its gear)
    per._try_init(frame, "gear1", box, margin=0.03)
    assert np.allclose(trk.T, T_held) and trk.valid and trk.quality == 0.85 and per.reinits["gear1"] == 0
    trk.init_from_box = fit(valid=True)
    per._try_init(frame, "gear1", box, margin=0.03)
    assert not np.allclose(trk.T, T_held) and trk.quality == 0.95 and per.reinits["gear1"] == 1


@pytest.mark.parametrize("part, yaw_deg", [("gear0", 37.0), ("baseplate", 128.0)])
def test_observe_recovers_the_yaw_of_a_part_on_the_table(part, yaw_deg):
    s = Scene(part, seed=1, renderer="tiny")  # a second EGL client next to gear_scene's would go stale
    try:
        src = BoxSource(part)
        rgb, depth, src.box, T_gt = s.render(table_pose(0.5, 0.0, np.radians(yaw_deg)))
        obs = Perception(s.camera, detect=src, parts=[part]).observe(rgb, depth, [part])
        et, er = errors(obs[part].T_cam_part, T_gt, part)
        assert et < 2.0 and er < 2.0, (et, er)
        assert obs[part].quality > 0.5 and np.all(np.abs(obs[part].pixel_uv - (src.box[:2] + src.box[2:]) / 2) < 10)
    finally:
        s.close()


def test_observe_refines_a_tilted_part_from_a_kinematic_hint(gear_scene):
    # a gear held tilted in the air, one side covered by a grey "finger" between it and the camera
    s = gear_scene
    T = G.make_T(G.axis_angle_to_R([1, 1, 0], np.radians(25)) @ G.rot_z(0.4), TARGET + [0, 0, 0.08])
    finger_at = T[:3, 3] + 0.3 * (EYE - T[:3, 3]) / np.linalg.norm(EYE - T[:3, 3]) + [0, 0.006, 0]
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.004, 0.004, 0.03], rgbaColor=(0.3, 0.3, 0.32, 1),
                              physicsClientId=s.client)
    finger = p.createMultiBody(0, -1, vis, finger_at.tolist(), physicsClientId=s.client)
    try:
        rgb, depth, _, T_gt = s.render(T)
    finally:
        p.removeBody(finger, physicsClientId=s.client)
    hint = T_gt @ G.make_T(G.rotvec_to_R(np.radians([3.0, -3.0, 2.0])), [0.004, -0.003, 0.003])
    per = Perception(s.camera, detect=lambda rgb: [], parts=["gear1"])
    obs = per.observe(rgb, depth, ["gear1"], hints={"gear1": hint})
    t = per.trackers["gear1"]
    assert "gear1" in obs, (t.quality, t.visible, errors(t.T, T_gt, "gear1"))
    et, er = errors(obs["gear1"].T_cam_part, T_gt, "gear1")
    assert et < 2.0 and er < 2.0, (et, er)
    assert per.observe(rgb, depth, ["gear1"]) == {}  # no box and no hint: not found, nothing invented


def test_a_prior_pose_mostly_hidden_is_found_only_when_its_visible_rest_confirms_it(gear_scene):
    """A part in the gripper seen past the fingers: 80 % of it behind an occluder, a prior 3 mm off. The strip in
    view confirms the fit (the occluded bar of a covered track): found, within 2 mm. The prior where the part is
    not (it lies 4 cm away, the strip shows table): not found."""
    s = gear_scene
    T = table_pose(0.5, 0.0, 0.2)
    rgb, depth, box, T_gt = s.render(T)
    per = Perception(s.camera, detect=lambda rgb: [], parts=["gear1"])
    assert "gear1" in per.observe(rgb, depth, ["gear1"], hints={"gear1": T_gt})  # seen before the grasp: its colours
    rgb, depth = _cover(rgb, depth, box, 0.2)
    hint = T_gt @ G.make_T(np.eye(3), [0.003, -0.002, 0.0])
    obs = per.observe(rgb, depth, ["gear1"], hints={"gear1": hint})
    t = per.trackers["gear1"]
    assert t.visible < t.cfg.min_visible, t.visible  # mostly hidden: not the plain bar
    assert "gear1" in obs, (t.quality, t.visible)
    assert errors(obs["gear1"].T_cam_part, T_gt, "gear1")[0] < 2.0
    rgb2, depth2, _, _ = s.render(table_pose(0.5, 0.04, 0.2))
    rgb2, depth2 = _cover(rgb2, depth2, box, 0.2)
    assert per.observe(rgb2, depth2, ["gear1"], hints={"gear1": hint}) == {}


def _write_tum(folder, frames, camera, shift_depth_s=0.005):
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    rgb_lines, depth_lines = ["# rgb"], ["# depth"]
    for i, (rgb, depth) in enumerate(frames):
        t = 100.0 + i / 30
        cv2.imwrite(str(folder / "rgb" / f"{t:.6f}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(folder / "depth" / f"{t + shift_depth_s:.6f}.png"), encode_depth(depth, TUM_DEPTH_SCALE_M))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_lines.append(f"{t + shift_depth_s:.6f} depth/{t + shift_depth_s:.6f}.png")
    (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (folder / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    cam = camera.to_json()
    cam["depth_scale"] = TUM_DEPTH_SCALE_M
    (folder / "camera.json").write_text(json.dumps(cam))


@pytest.fixture(scope="module")
def tum_folder(gear_scene, tmp_path_factory):
    s = gear_scene
    frames, boxes = [], []
    for k in range(6):
        rgb, depth, box, _ = s.render(table_pose(0.5 + 0.002 * k, 0.0, 0.2))
        frames.append((rgb, depth))
        boxes.append(box)
    folder = tmp_path_factory.mktemp("tum") / "seq"
    _write_tum(folder, frames, s.camera)
    return folder, frames, boxes


def test_tum_folder_is_read_and_replayed(tum_folder, tmp_path):
    folder, frames, boxes = tum_folder
    rec = Recording(folder)
    assert len(rec) == 6 and np.allclose(np.diff(rec.t), 1 / 30, atol=1e-4)
    rgb, depth = rec.frame(2)
    assert np.array_equal(rgb, frames[2][0])
    ok = frames[2][1] > 0
    assert np.abs(depth[ok] - frames[2][1][ok]).max() <= TUM_DEPTH_SCALE_M
    src = BoxSource("gear1")
    src.box = boxes[0]
    out = replay(folder, tmp_path / "repr", detect=src, progress=False)
    rep = Representation.load(tmp_path / "repr" / "representation.npz")
    j = rep.index("gear1")
    assert rep.valid[:, j].all() and not rep.valid[:, rep.index("gear0")].any()
    assert np.isnan(rep.poses[:, rep.index("gear0")]).all()  # never seen: not invented
    assert out["bad_frames"] == 0 and (tmp_path / "repr" / "summary.md").is_file()


def _copy(folder, tmp_path):
    dst = tmp_path / "bad"
    shutil.copytree(folder, dst)
    return dst


def test_bad_input(tum_folder, tmp_path):
    folder, _, boxes = tum_folder
    src = BoxSource("gear1")
    src.box = boxes[0]
    # intrinsics that do not fit the image
    bad = _copy(folder, tmp_path / "a")
    cam = json.loads((bad / "camera.json").read_text())
    cam["cx"] = 900.0
    (bad / "camera.json").write_text(json.dumps(cam))
    with pytest.raises(UserError, match="principal point"):
        replay(bad, tmp_path / "o1", detect=src, progress=False)
    cam["cx"], cam["width"], cam["height"] = 159.5, 640, 480  # size disagrees with the frames
    (bad / "camera.json").write_text(json.dumps(cam))
    with pytest.raises(UserError, match="does not match the intrinsics"):
        replay(bad, tmp_path / "o2", detect=src, progress=False)
    # all-zero depth
    bad = _copy(folder, tmp_path / "b")
    for f in (bad / "depth").iterdir():
        cv2.imwrite(str(f), np.zeros((H, W), np.uint16))
    with pytest.raises(UserError, match="all zero"):
        replay(bad, tmp_path / "o3", detect=src, progress=False)
    # a missing depth frame
    bad = _copy(folder, tmp_path / "c")
    sorted((bad / "depth").iterdir())[3].unlink()
    with pytest.raises(UserError, match="missing"):
        replay(bad, tmp_path / "o4", detect=src, progress=False)
    # our format (it has gt/): colour and depth lists of different lengths
    bad = _copy(folder, tmp_path / "e")
    (bad / "gt").mkdir()
    lines = (bad / "depth.txt").read_text().splitlines()
    (bad / "depth.txt").write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(UserError, match="colour frames but"):
        replay(bad, tmp_path / "o6", detect=src, progress=False)
    # one corrupt colour frame inside a good recording: skipped and counted, parts invalid there
    bad = _copy(folder, tmp_path / "d")
    sorted((bad / "rgb").iterdir())[4].write_bytes(b"not an image")
    out = replay(bad, tmp_path / "o5", detect=src, progress=False)
    rep = Representation.load(tmp_path / "o5" / "representation.npz")
    assert out["bad_frames"] == 1 and not rep.valid[4].any() and rep.valid[5, rep.index("gear1")]


def test_replay_cli_without_detector_weights_is_one_line(tum_folder, tmp_path, monkeypatch, capsys):
    import cli
    from pipeline.representation import perception

    def missing():
        raise UserError("detector weights are missing (assets/models/yolox_nano.pt)")

    monkeypatch.setattr(perception, "load_default_detector", missing)
    assert cli.main(["replay", str(tum_folder[0]), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert "weights" in err and "\n" not in err and not (tmp_path / "r").exists()


def test_two_look_alikes_tracked_in_one_place_lose_the_weaker_track():
    """Two shafts cannot stand in one place, nor two gears lie in one place: where their tracked centres coincide,
    the lower-quality track has locked onto its look-alike and is dropped (same_place); gears stacked a thickness
    apart on one shaft, and a gear on its shaft, are kept."""
    cam = CameraInfo(600.0, 600.0, 319.5, 239.5, 640, 480, 1e-4, look_at(EYE, TARGET))
    per = Perception(cam, detect=lambda rgb: [], parts=["shaft1", "shaft2", "gear2", "gear3"])

    up = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # part +z along the camera's −y (image up)

    def put(name, origin_cam, quality):
        t = per.trackers[name]
        t.T = G.make_T(up, origin_cam)
        t.valid, t.quality = True, quality

    put("shaft1", [0.0, 0.0, 0.9], 0.95)
    put("shaft2", [0.003, 0.0034, 0.902], 0.80)  # 3.6 mm beside and 3.4 mm below shaft1's foot: on it
    put("gear2", [0.0, -0.012, 0.9], 0.9)  # around shaft1, 12 mm up it: a gear on a shaft
    put("gear3", [0.0, -0.022, 0.9], 0.9)  # 10 mm above gear2: stacked
    assert per.same_place() == ["shaft2"]
    put("shaft2", [0.06, 0.0, 0.9], 0.80)  # where it really stands
    put("gear3", [0.001, -0.014, 0.9], 0.85)  # 2.2 mm from gear2: the same gear twice
    assert per.same_place() == ["gear3"]
    per.trackers["gear2"].valid = False  # a track that is not valid claims no place
    assert per.same_place() == []
