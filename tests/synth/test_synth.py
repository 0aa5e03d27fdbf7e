"""Synthetic detector data: valid COCO, tight boxes, determinism per (seed, index), shards, bad input."""

import json
from pathlib import Path

import numpy as np
import pytest
from pycocotools.coco import COCO

import cli
from synth.annotate import group_disjoint, visible_masks
from synth.coco import merge_shards
from synth.config import CLASS_NAMES, SynthConfig
from synth.generate import generate
from synth.scene import Target

TINY = dict(images=4, seed=3, width=160, height=120)


def _anns(out: Path) -> list[dict]:
    return json.loads((out / "annotations.json").read_text())["annotations"]


def _image_bytes(out: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted((out / "images").iterdir())}


@pytest.fixture(scope="module")
def full(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "full"
    generate(out, SynthConfig(**TINY), progress=False)
    return out


def test_tiny_run_is_valid_coco(full):
    coco = COCO(str(full / "annotations.json"))
    assert [c["name"] for c in coco.loadCats(coco.getCatIds())] == list(CLASS_NAMES)
    assert coco.getCatIds() == list(range(1, 9))
    imgs = coco.loadImgs(coco.getImgIds())
    assert len(imgs) == 4 and all(im["id"] >= 1 for im in imgs)
    for im in imgs:
        assert (full / im["file_name"]).is_file() and im["file_name"].startswith("images/")
        assert (im["width"], im["height"]) == (160, 120)
    anns = coco.loadAnns(coco.getAnnIds())
    assert len(anns) > 0
    for a in anns:
        x, y, w, h = a["bbox"]
        assert a["id"] >= 1 and a["iscrowd"] == 0
        assert 0 <= x and 0 <= y and w > 0 and h > 0 and x + w <= 160 and y + h <= 120
        assert 0 < a["area"] <= w * h
        assert a["visible_fraction"] >= SynthConfig().min_visible_fraction
    assert (full / "contact_sheet.png").is_file() and (full / "scene_gt.json").is_file()
    assert not (full / ".textures").exists()
    summary = json.loads((full / "summary.json").read_text())
    assert summary["images"] == 4 and summary["annotations"] == len(anns)


def test_scene_gt_poses_match_annotations(full):
    gt = json.loads((full / "scene_gt.json").read_text())
    for entries in gt.values():
        for e in entries:
            R = np.array(e["cam_R_m2c"]).reshape(3, 3)
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
            assert 200 < e["cam_t_m2c"][2] < 3500  # mm in front of the camera
            assert 1 <= e["obj_id"] <= 7


def test_same_seed_same_dataset_any_worker_count(full, tmp_path):
    out = tmp_path / "again"
    generate(out, SynthConfig(**{**TINY, "workers": 2}), progress=False)
    assert _anns(out) == _anns(full)
    assert _image_bytes(out) == _image_bytes(full)


def test_shards_together_are_the_full_set(full, tmp_path):
    parts = []
    for i in range(2):
        parts.append(tmp_path / f"shard{i}")
        generate(parts[-1], SynthConfig(**TINY, shard=(i, 2)), progress=False)
        COCO(str(parts[-1] / "annotations.json"))  # each shard is a dataset on its own
    assert sorted(_image_bytes(parts[0])) == ["000000.jpg", "000002.jpg"]
    merged = tmp_path / "merged"
    merge_shards(parts, merged)
    assert _anns(merged) == _anns(full)
    assert _image_bytes(merged) == _image_bytes(full)


def test_other_seed_other_images(full, tmp_path):
    out = tmp_path / "seed4"
    generate(out, SynthConfig(**{**TINY, "images": 1, "seed": 4}), progress=False)
    assert _image_bytes(out)["000000.jpg"] != _image_bytes(full)["000000.jpg"]


def test_boxes_are_tight_around_the_visible_mask():
    seg = np.full((10, 12), -1, np.int32)
    seg[2:5, 3:7] = 4  # a part
    seg[6:9, 0:2] = 7  # hand palm
    seg[8, 11] = 8  # hand fingertip, same target
    seg[0, 0] = 2  # some other body
    targets = [Target("gear0", [4], np.zeros((1, 3))), Target("hand", [7, 8], np.zeros((1, 3))),
               Target("gear1", [5], np.zeros((1, 3)))]
    boxes, counts = visible_masks(seg, targets)
    assert boxes == [(3, 2, 7, 5), (0, 6, 12, 9), None]
    assert counts.tolist() == [12, 7, 0]


def test_disjoint_rois_share_a_render():
    rois = [(0, 0, 10, 10), (10, 0, 20, 10), (5, 5, 15, 15), (30, 30, 40, 40)]
    groups = group_disjoint(rois)
    for g in groups:
        for a in g:
            for b in g:
                if a != b:
                    ra, rb = rois[a], rois[b]
                    assert ra[2] <= rb[0] or rb[2] <= ra[0] or ra[3] <= rb[1] or rb[3] <= ra[1]
    assert sorted(k for g in groups for k in g) == [0, 1, 2, 3] and len(groups) == 2


@pytest.mark.parametrize("argv, message", [
    (["--images", "0"], "--images must be positive"),
    (["--images", "2", "--shard", "1-2"], "--shard must look like i/n"),
    (["--images", "2", "--shard", "2/2"], "0 <= i < n"),
    (["--images", "2", "--size", "big"], "--size must look like WxH"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, argv, message):
    assert cli.main(["synth", "--out", str(tmp_path / "x"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_existing_output_needs_force(tmp_path, capsys):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert cli.main(["synth", "--out", str(out), "--images", "1", "--size", "64x48", "--workers", "1"]) == 2
    assert "--force" in capsys.readouterr().err and (out / "keep.txt").exists()
    assert cli.main(["synth", "--out", str(out), "--images", "1", "--size", "64x48", "--workers", "1", "--force"]) == 0
    assert (out / "annotations.json").is_file() and not (out / "keep.txt").exists()
