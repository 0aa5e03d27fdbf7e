"""record: a short two-procedure demonstration at low resolution — format, gt, final poses."""

import filecmp
import json
import math

import numpy as np
import pytest

from pipeline import geometry as G
from pipeline.errors import UserError
from pipeline.io.recording import Recording
from pipeline.product import PART_NAMES, load_assembly
from pipeline.sim.demonstrator import DemonstratorConfig
from pipeline.sim.record import RecordConfig, record

SPEC = load_assembly()


# a quicker person: short phases and pauses, so the test is a few seconds of physics
FAST = DemonstratorConfig(reach_s=(0.5, 0.6), descend_s=(0.3, 0.3), lift_s=(0.3, 0.3), transport_s=(0.8, 0.9),
                          align_s=(0.2, 0.2), insert_s=(0.5, 0.5), retreat_s=(0.5, 0.6), pause_s=(0.5, 0.6),
                          lead_in_s=0.3, lead_out_s=0.5)
ORDER = ("shaft1", "gear0", "gear1", "shaft2", "gear2", "gear3")


def _record(out):
    cfg = RecordConfig(seed=3, width=128, height=96, order=ORDER)
    return record(out, cfg, progress=False, demo_config=FAST, stop_after_procedures=2)


@pytest.fixture(scope="module")
def short_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "demo"
    return out, _record(out)


def test_format_and_reader(short_demo):
    out, summary = short_demo
    cam = json.loads((out / "camera.json").read_text())
    for k in ("fx", "fy", "cx", "cy", "width", "height", "depth_scale", "T_base_cam", "fps"):
        assert k in cam
    rec = Recording(out)
    assert len(rec) == summary["frames"] > 30
    rgb, depth = rec.frame(len(rec) // 2)
    assert rgb.shape == (96, 128, 3) and rgb.dtype == np.uint8
    assert depth.dtype == np.float32 and np.any(depth > 0.3) and depth.max() < 4.0
    rec.check()


def test_gt_intervals_and_final_poses(short_demo):
    out, summary = short_demo
    procs = json.loads((out / "gt" / "procedures.json").read_text())["procedures"]
    assert [(p["target"], p["reference"]) for p in procs] == [("shaft1", "baseplate"), ("gear0", "baseplate")]
    for a, b in zip(procs, procs[1:]):
        assert a["i_end"] < b["i_start"]  # a pause between procedures
    for p in procs:
        assert p["t_end"] - p["t_start"] > 0.5
        assert len(p["thumb_tip_world"]) == 3
    gt = np.load(out / "gt" / "poses.npz")
    T = gt["T_world_part"]
    assert T.shape == (len(Recording(out)), len(PART_NAMES), 4, 4)
    names = list(gt["labels"])
    for p in procs:  # every moved part ends at its mounted pose on its reference
        part = SPEC.parts[p["target"]]
        T_ref = T[-1, names.index(part.reference)]
        T_got = T[-1, names.index(p["target"])]
        T_want = T_ref @ part.T_ref_part
        assert np.linalg.norm(T_got[:2, 3] - T_want[:2, 3]) < 2e-3
        assert abs(T_got[2, 3] - T_want[2, 3]) < 2e-3
        assert math.degrees(G.axis_tilt(T_got[:3, :3], T_want[:3, :3])) < 3.0
        # and it was somewhere else before
        assert np.linalg.norm(T[0, names.index(p["target"])][:3, 3] - T_want[:3, 3]) > 0.02


def test_same_seed_gives_identical_files(short_demo, tmp_path):
    out, _ = short_demo
    again = tmp_path / "again"
    _record(again)
    for rel in ("gt/poses.npz", "gt/procedures.json", "depth/000010.png", "depth.txt"):
        assert filecmp.cmp(out / rel, again / rel, shallow=False), rel


def test_bad_orders_and_existing_output_are_refused(tmp_path):
    with pytest.raises(UserError, match="before its reference"):
        RecordConfig(order=("gear1", "shaft1", "gear0", "shaft2", "gear2", "gear3"))
    with pytest.raises(UserError, match="unknown part"):
        RecordConfig(order=("gearX",))
    out = tmp_path / "full"
    out.mkdir()
    (out / "keep").write_text("x")
    with pytest.raises(UserError, match="not empty"):
        record(out, RecordConfig(width=64, height=48), progress=False, stop_after_procedures=0)
    assert (out / "keep").exists()


def test_hand_set_without_place_moves_its_bodies_only_on_place():
    """The demonstrator sets the (visual-only) hand every physics step but places it once per frame."""
    import pybullet as p

    from pipeline.sim.hand import Hand

    c = p.connect(p.DIRECT)
    try:
        hand = Hand(c)
        hand.set(G.make_T(np.eye(3), [0.3, 0.0, 0.2]), 0.05)
        palm0 = np.array(p.getBasePositionAndOrientation(hand.palm, physicsClientId=c)[0])
        hand.set(G.make_T(np.eye(3), [0.5, 0.1, 0.2]), 0.05, place=False)
        assert np.allclose(p.getBasePositionAndOrientation(hand.palm, physicsClientId=c)[0], palm0)
        hand.place()
        moved = np.array(p.getBasePositionAndOrientation(hand.palm, physicsClientId=c)[0]) - palm0
        assert np.allclose(moved, [0.2, 0.1, 0.0], atol=1e-9)
        assert all(p.getCollisionShapeData(b, -1, physicsClientId=c) == () for b in hand.bodies())  # visual only
    finally:
        p.disconnect(c)


def test_hand_boxes_recorded_and_exported_as_coco(short_demo, tmp_path):
    """gt/boxes.npz carries the hand's visible box; synth-from-recordings turns every stride-th frame into COCO
    that pycocotools reads, with parts and the hand, and hard (few-pixel) boxes as don't-care."""
    from pycocotools.coco import COCO

    from synth.config import CLASS_NAMES
    from synth.from_recordings import MIN_VISIBLE_PX, export

    out, summary = short_demo
    gt = np.load(out / "gt" / "boxes.npz")
    hb, hpx = gt["hand_box_xyxy"], gt["hand_visible_px"]
    assert hb.shape == (summary["frames"], 4) and hpx.shape == (summary["frames"],)
    seen = hpx > 0
    assert seen.mean() > 0.3  # the hand is in view while it works
    assert np.isfinite(hb[seen]).all() and np.isnan(hb[~seen]).all()
    assert ((hb[seen, 2:] > hb[seen, :2]) & (hb[seen, 2:] <= [128, 96])).all()
    res = export([out], tmp_path / "ds", stride=4, progress=False)
    coco = COCO(str(tmp_path / "ds" / "annotations.json"))
    assert len(coco.getImgIds()) == res["images"] == len(range(0, summary["frames"], 4))
    assert (tmp_path / "ds" / coco.loadImgs(1)[0]["file_name"]).is_file()
    anns = coco.loadAnns(coco.getAnnIds())
    hand_id = CLASS_NAMES.index("hand") + 1
    assert any(a["category_id"] == hand_id and not a["iscrowd"] for a in anns)
    assert all(bool(a["iscrowd"]) == (a["area"] < MIN_VISIBLE_PX or min(a["bbox"][2:]) < 3) for a in anns)
    # frame 8's boxes are the recording's, in COCO's x, y, w, h
    frame8 = [a for a in anns if a["image_id"] == 3]
    j = PART_NAMES.index("baseplate")
    bp = next(a for a in frame8 if a["category_id"] == CLASS_NAMES.index("baseplate") + 1)
    x0, y0, x1, y1 = gt["boxes_xyxy"][8, j]
    assert bp["bbox"] == [x0, y0, x1 - x0, y1 - y0]


def test_export_refuses_a_folder_that_is_no_recording(tmp_path):
    from synth.from_recordings import export

    with pytest.raises(UserError, match="no gt/boxes.npz"):
        export([tmp_path], tmp_path / "ds", progress=False)


def test_camera_json_holds_a_calibrations_error_and_gt_the_true_pose(short_demo):
    out, _ = short_demo
    told = np.asarray(json.loads((out / "camera.json").read_text())["T_base_cam"], float)
    true = json.loads((out / "gt" / "camera_true.json").read_text())
    cam = RecordConfig(seed=3, width=128, height=96).calibration
    np.testing.assert_allclose(told, cam.draw(3) @ np.asarray(true["T_base_cam"], float), atol=1e-12)
    assert 0 < true["work_area_mm"] <= cam.max_shift_mm and 0 < true["rotation_deg"] <= cam.max_rotation_deg
