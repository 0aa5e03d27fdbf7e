"""Unit tests for pipeline.representation.detector: YOLOX model, SimOTA, loss, NMS, weights, training loop."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from numpy.testing import assert_allclose

from pipeline.errors import UserError
from pipeline.representation.detector import CLASSES, Detection, Detector
from pipeline.representation.detector.augment import AugmentConfig, Augmenter, letterbox
from pipeline.representation.detector.dataset import CocoDataset
from pipeline.representation.detector.evaluate import coco_gt, coco_map
from pipeline.representation.detector.infer import nms
from pipeline.representation.detector.loss import YOLOXLoss
from pipeline.representation.detector.model import build_model, count_params, decode, make_grid
from pipeline.representation.detector.simota import simota_assign
from pipeline.representation.detector.train import TrainConfig, train
from pipeline.representation.detector.weights import load_weights, save_weights

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def _threads():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_classes_are_the_parts_then_the_hand():
    assert CLASSES == ("baseplate", "shaft1", "shaft2", "gear0", "gear1", "gear2", "gear3", "hand")


def test_nano_has_about_0_9_million_parameters():
    assert 0.85e6 < count_params(build_model("nano", len(CLASSES))) < 0.95e6
    assert 4.5e6 < count_params(build_model("tiny", len(CLASSES))) < 5.5e6


def test_output_shape_and_decoding():
    net = build_model("nano", 8).eval()
    with torch.no_grad():
        out = net(torch.rand(2, 3, 96, 128) * 255)
    assert out.shape == (2, 12 * 16 + 6 * 8 + 3 * 4, 4 + 1 + 8)
    assert ((out[..., 4:] >= 0) & (out[..., 4:] <= 1)).all()
    grid, strides = make_grid([(12, 16), (6, 8), (3, 4)])
    raw = torch.zeros(1, len(grid), 13)
    a = 12 * 16 + 5  # level 1 (stride 16), row 0, column 5
    raw[0, a, :4] = torch.tensor([0.5, 0.25, np.log(2.0), 0.0])
    box = decode(raw, grid, strides)[0, a, :4]
    assert_allclose(box.numpy(), [(5 + 0.5) * 16, 0.25 * 16, 2 * 16, 16], rtol=1e-6)


def _anchors(h=128, w=128):
    grid, strides = make_grid([(h // 8, w // 8), (h // 16, w // 16), (h // 32, w // 32)])
    return grid, strides, (grid + 0.5) * strides[:, None]


def test_simota_assigns_the_dynamic_k_best_anchors_inside_the_centre_prior():
    grid, strides, axy = _anchors()
    A = len(grid)
    gt = torch.tensor([[40.0, 40.0, 72.0, 72.0]])
    pred = torch.tensor([[0.0, 0.0, 1.0, 1.0]]).repeat(A, 1)  # IoU 0 everywhere ...
    cell = lambda x, y: (y // 8) * 16 + (x // 8)  # noqa: E731 - stride-8 anchor holding pixel (x, y)
    good = [cell(52, 52), cell(60, 52), cell(52, 60)]
    far = cell(120, 120)  # a perfect prediction from an anchor far outside the box and its centre region
    pred[good + [far]] = gt
    cls = torch.full((A, 8), 0.5)
    obj = torch.full((A,), 0.5)
    a = simota_assign(gt, torch.tensor([3]), pred, cls, obj, axy, strides)
    # top-10 IoUs of the candidates sum to 3 → k = 3: exactly the three perfect, central anchors
    assert sorted(a.fg.nonzero().squeeze(1).tolist()) == sorted(good)
    assert_allclose(a.iou.numpy(), 1.0)
    assert (a.gt_index == 0).all()


def test_simota_gives_a_contested_anchor_to_the_cheaper_gt_and_k_at_least_1():
    grid, strides, axy = _anchors()
    A = len(grid)
    gts = torch.tensor([[40.0, 40.0, 72.0, 72.0], [44.0, 44.0, 76.0, 76.0]])
    pred = torch.tensor([[0.0, 0.0, 1.0, 1.0]]).repeat(A, 1)
    shared = (56 // 8) * 16 + 56 // 8
    pred[shared] = gts[1]  # fits gt 1 better than gt 0, and both want it (their only IoU > 0)
    cls = torch.full((A, 8), 0.5)
    obj = torch.full((A,), 0.5)
    a = simota_assign(gts, torch.tensor([0, 1]), pred, cls, obj, axy, strides)
    assert a.fg[shared] and a.fg.sum() == 1  # k clamps to 1 for each gt; the shared anchor goes to gt 1 only
    assert a.gt_index.tolist() == [1]


def test_simota_without_gt_assigns_nothing():
    grid, strides, axy = _anchors()
    a = simota_assign(torch.zeros(0, 4), torch.zeros(0, dtype=torch.long), torch.rand(len(grid), 4),
                      torch.rand(len(grid), 8), torch.rand(len(grid)), axy, strides)
    assert not a.fg.any() and a.gt_index.numel() == 0


def test_a_few_training_steps_reduce_the_loss_on_a_tiny_batch():
    torch.manual_seed(0)
    net = build_model("nano", 8).train()
    crit = YOLOXLoss(8)
    x = torch.full((2, 3, 96, 96), 114.0)
    targets = []
    for b, (c, box) in enumerate([(0, (10, 20, 60, 70)), (4, (40, 30, 80, 60))]):
        x1, y1, x2, y2 = box
        x[b, :, y1:y2, x1:x2] = torch.tensor([200.0, 40.0, 40.0])[:, None, None] if c == 0 else 30.0
        targets.append(torch.tensor([[c, *box]], dtype=torch.float32))
    opt = torch.optim.AdamW(net.parameters(), lr=5e-3)
    losses = []
    for _ in range(10):
        parts = crit(net.forward_raw(x), targets, use_l1=True)
        opt.zero_grad()
        parts["total"].backward()
        opt.step()
        losses.append(float(parts["total"].detach()))
    assert all(np.isfinite(losses)) and parts["n_fg"] >= 2
    assert np.mean(losses[-3:]) < 0.9 * np.mean(losses[:3])


def test_nms_keeps_the_best_box_per_class():
    boxes = np.array([[10, 10, 50, 50], [12, 11, 52, 49], [11, 9, 49, 51], [10, 10, 50, 50], [100, 100, 120, 130]],
                     float)
    scores = np.array([0.6, 0.9, 0.7, 0.5, 0.4])
    labels = np.array([1, 1, 1, 2, 1])  # box 3 overlaps the best one but is another class: kept
    assert nms(boxes, scores, labels, 0.45).tolist() == [1, 3, 4]
    assert nms(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int), 0.45).tolist() == []


def test_letterbox_maps_boxes_by_one_scale_and_pads_bottom_right():
    img = np.zeros((300, 400, 3), np.uint8)
    out, r = letterbox(img, (480, 640))
    assert out.shape == (480, 640, 3) and r == pytest.approx(1.6)
    out, r = letterbox(np.zeros((480, 640, 3), np.uint8), (384, 512))
    assert r == pytest.approx(0.8) and out.shape == (384, 512, 3)
    out, r = letterbox(np.zeros((480, 480, 3), np.uint8), (480, 640))
    assert r == 1.0 and (out[:, 480:] == 114).all()


def _random_weights(tmp_path, model="nano", input_hw=(96, 128)) -> Path:
    torch.manual_seed(0)
    path = tmp_path / f"{model}.pt"
    save_weights(path, build_model(model, len(CLASSES)), model, input_hw, meta={"test": True})
    return path


def test_detector_api_returns_detections_in_original_pixels(tmp_path):
    det = Detector.load(_random_weights(tmp_path))
    img = np.random.default_rng(0).integers(0, 255, (150, 200, 3), dtype=np.uint8)
    dets = det.detect(img, score_thr=0.0)
    assert dets and all(isinstance(d, Detection) and d.label in CLASSES for d in dets)
    boxes = np.stack([d.box for d in dets])
    assert boxes.shape[1] == 4 and (boxes[:, [0, 2]] <= 200).all() and (boxes[:, [1, 3]] <= 150).all()
    assert all(dets[i].score >= dets[i + 1].score for i in range(len(dets) - 1))
    batch = det.detect_batch([img, img[:100]], score_thr=0.0)
    assert len(batch) == 2 and len(batch[0]) == len(dets)
    assert_allclose(batch[0][0].box, dets[0].box, atol=1e-3)
    with pytest.raises(ValueError):
        det.detect(img.astype(np.float32))


def test_a_frame_larger_than_the_input_size_is_not_shrunk(tmp_path):
    """A 1280x720 camera with a 600 px focal length shows the parts as large as the training camera: the frame runs
    at its own scale (padded to 736x1280), boxes come back in its pixels; a smaller frame still uses the input size."""
    det = Detector.load(_random_weights(tmp_path))
    assert det.run_hw((720, 1280)) == (736, 1280)
    h, w = det.input_hw
    assert det.run_hw((h, w)) == det.run_hw((h // 2, w // 2)) == (h, w)
    x, ratios = det.preprocess([np.zeros((720, 1280, 3), np.uint8)])
    assert tuple(x.shape[-2:]) == (736, 1280) and ratios == [1.0]
    img = np.random.default_rng(1).integers(0, 255, (720, 1280, 3), dtype=np.uint8)
    boxes = np.stack([d.box for d in det.detect(img, score_thr=0.0)])
    assert (boxes[:, [0, 2]] <= 1280).all() and (boxes[:, [1, 3]] <= 720).all() and boxes[:, 2].max() > 640


def test_fused_inference_matches_the_unfused_model(tmp_path):
    model, _ = load_weights(_random_weights(tmp_path))
    x = torch.rand(1, 3, 96, 128) * 255
    with torch.no_grad():
        ref = model(x)
    det = Detector(model, (96, 128))
    with torch.inference_mode():
        out = det.model(x.contiguous(memory_format=torch.channels_last))
    assert_allclose(out.numpy(), ref.numpy(), rtol=1e-3, atol=1e-2)


def test_onnxruntime_backend_gives_the_torch_detections(tmp_path):
    path = _random_weights(tmp_path)
    ort_det, torch_det = Detector.load(path, backend="onnxruntime"), Detector.load(path, backend="torch")
    assert (ort_det.backend, torch_det.backend) == ("onnxruntime", "torch")
    img = np.random.default_rng(1).integers(0, 255, (150, 200, 3), dtype=np.uint8)
    a, b = ort_det.detect(img, score_thr=0.0), torch_det.detect(img, score_thr=0.0)
    assert len(a) == len(b) > 0 and [d.label for d in a[:20]] == [d.label for d in b[:20]]
    assert_allclose(np.stack([d.box for d in a[:20]]), np.stack([d.box for d in b[:20]]), atol=1e-2)
    # a second image size through the same (dynamic-shape) ONNX Runtime InferenceSession, and another thread count
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        x = torch.rand(2, 3, 64, 96) * 255
        assert_allclose(ort_det.forward(x).numpy(), torch_det.forward(x).numpy(), rtol=1e-3, atol=1e-2)
    finally:
        torch.set_num_threads(n)
    with pytest.raises(ValueError, match="backend"):
        Detector.load(path, backend="tensorrt")


def _decoded(boxes_cxcywh_cls_score: list[tuple], n_anchors: int) -> torch.Tensor:
    """A decoded output (1, A, 5 + C) with the given boxes at the first anchors and nothing elsewhere."""
    out = torch.zeros(1, n_anchors, 5 + len(CLASSES))
    out[0, :, 2:4] = 1.0
    for k, (cx, cy, w, h, cls, score) in enumerate(boxes_cxcywh_cls_score):
        out[0, k, :4] = torch.tensor([cx, cy, w, h])
        out[0, k, 4] = 1.0
        out[0, k, 5 + CLASSES.index(cls)] = score
    return out


def test_plate_zoom_pass_adds_parts_found_in_the_magnified_cut(tmp_path):
    det = Detector.load(_random_weights(tmp_path, input_hw=(480, 640)), plate_zoom=2.0)
    calls = []

    def fake_forward(x):  # the full frame sees only the plate; the cut (zoomed 2x) sees a shaft and a cut-off gear
        calls.append(tuple(x.shape[-2:]))
        if len(calls) == 1:
            return _decoded([(300, 220, 100, 80, "baseplate", 0.9)], 10)
        return _decoded([(60, 50, 16, 36, "shaft1", 0.8), (1, 60, 30, 30, "gear0", 0.9)], 10)

    det.forward = fake_forward
    dets = det.detect(np.zeros((480, 640, 3), np.uint8))
    # plate box 250..350 x 180..260, grown 15 %: cut x 235..365, y 168..272 → zoomed 260 x 208 → run at 288 x 224
    assert calls == [(480, 640), (224, 288)]
    assert [d.label for d in dets] == ["baseplate", "shaft1"]  # gear0 touches the cut's border: dropped
    assert_allclose(dets[1].box, [235 + 52 / 2, 168 + 32 / 2, 235 + 68 / 2, 168 + 68 / 2], atol=1e-4)
    calls.clear()
    det.plate_zoom = 0.0  # weights not trained for it: one pass
    assert [d.label for d in det.detect(np.zeros((480, 640, 3), np.uint8))] == ["baseplate"] and len(calls) == 1


def test_weights_for_another_class_list_or_model_size_are_refused(tmp_path):
    path = _random_weights(tmp_path)
    blob = torch.load(path, weights_only=True)
    blob["classes"] = ["a", "b"]
    bad = tmp_path / "bad.pt"
    torch.save(blob, bad)
    with pytest.raises(UserError, match="classes"):
        Detector.load(bad)
    with pytest.raises(UserError, match="expected YOLOX-tiny"):
        Detector.load(path, expect_model="tiny")
    blob = torch.load(path, weights_only=True)
    blob["model"] = "tiny"  # the header says tiny, the tensors are nano's
    torch.save(blob, bad)
    with pytest.raises(UserError, match="does not fit"):
        Detector.load(bad)
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(UserError):
        Detector.load(tmp_path / "junk.pt")
    with pytest.raises(UserError, match="not found"):
        Detector.load(tmp_path / "missing.pt")


def test_coco_map_is_one_for_perfect_detections():
    boxes = [np.array([[0, 10, 10, 50, 40], [3, 60, 20, 90, 50]]), np.array([[3, 5, 5, 30, 30]])]
    gt = coco_gt([1, 2], [(96, 128)] * 2, boxes)
    dets = [{"image_id": i + 1, "category_id": int(b[0]) + 1, "bbox": [b[1], b[2], b[3] - b[1], b[4] - b[2]],
             "score": 0.9} for i, bs in enumerate(boxes) for b in bs]
    m = coco_map(gt, dets)
    assert m["map50"] == pytest.approx(1.0) and m["map50_95"] == pytest.approx(1.0)
    assert m["per_class"]["hand"] is None
    assert coco_map(gt, [])["map50"] == 0.0


def _tiny_dataset(root: Path, n: int = 6, seed: int = 0) -> Path:
    """Coloured rectangles on grey, COCO format, images under images/ (file_name without the folder)."""
    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True)
    images, anns = [], []
    for i in range(n):
        img = np.full((96, 128, 3), 120, np.uint8)
        for _ in range(2):
            c = int(rng.integers(0, 8))
            x, y = int(rng.integers(0, 90)), int(rng.integers(0, 60))
            w, h = int(rng.integers(12, 36)), int(rng.integers(12, 34))
            img[y:y + h, x:x + w] = (30 * c, 255 - 30 * c, 80)
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": c + 1, "bbox": [x, y, w, h],
                         "area": w * h, "iscrowd": 0})
        cv2.imwrite(str(root / "images" / f"{i:04d}.png"), img)
        images.append({"id": i + 1, "file_name": f"{i:04d}.png", "width": 128, "height": 96})
    cats = [{"id": k + 1, "name": c} for k, c in enumerate(CLASSES)]
    (root / "annotations.json").write_text(json.dumps({"images": images, "annotations": anns, "categories": cats}))
    return root


def test_augmenter_keeps_boxes_inside_the_crop(tmp_path):
    ds = CocoDataset(_tiny_dataset(tmp_path / "d"), (96, 128))
    aug = Augmenter(ds.load_letterboxed, len(ds), AugmentConfig(crop_hw=(64, 64), mixup_prob=1.0))
    rng = np.random.default_rng(0)
    for strong in (True, False):
        for i in range(len(ds)):
            img, boxes = aug.sample(i, rng, strong)
            assert img.shape == (64, 64, 3) and img.dtype == np.uint8 and boxes.shape[1] == 5
            assert (boxes[:, 1:] >= 0).all() and (boxes[:, [1, 3]] <= 64).all() and (boxes[:, [2, 4]] <= 64).all()
            assert (boxes[:, 3] > boxes[:, 1]).all() and (boxes[:, 4] > boxes[:, 2]).all()


def test_zoomed_crops_magnify_a_part_and_keep_its_box_on_it():
    img = np.full((96, 128, 3), 40, np.uint8)
    img[40:50, 60:66] = 250  # one bright 6 x 10 "shaft" and its box
    box = np.array([[CLASSES.index("shaft1"), 60, 40, 66, 50]], np.float32)
    aug = Augmenter(lambda i: (img, box), 1, AugmentConfig(crop_hw=(64, 64), zoom_prob=1.0, zoom_scale=(2.0, 3.0),
                                                           hsv_gain=(0, 0, 0), flip_prob=0.0))
    rng = np.random.default_rng(0)
    for strong in (True, False):
        for _ in range(10):
            crop, b = aug.sample(0, rng, strong)
            assert crop.shape == (64, 64, 3) and len(b) == 1  # the window is centred near the part: it is in it
            w, h = b[0, 3] - b[0, 1], b[0, 4] - b[0, 2]
            if 0 < b[0, 1] and b[0, 3] < 64 and 0 < b[0, 2] and b[0, 4] < 64:  # not cut by the window
                assert 12 - 1e-3 <= w <= 18 + 1e-3 and 20 - 1e-3 <= h <= 30 + 1e-3 and abs(h / w - 10 / 6) < 0.01
                inside = crop[int(b[0, 2]) + 2:int(b[0, 4]) - 2, int(b[0, 1]) + 2:int(b[0, 3]) - 2]
                assert inside.mean() > 200  # the box is on the magnified part


def test_train_writes_weights_checkpoint_curves_and_resumes(tmp_path):
    data = _tiny_dataset(tmp_path / "train")
    cfg = dict(dataset=data, out=tmp_path / "w" / "det.pt", model="nano", epochs=2, input_hw=(96, 128),
               crop_hw=(64, 64), batch=3, val=data, progress=False, threads=1)
    s = train(TrainConfig(**cfg, max_iters_per_epoch=1))
    assert s["epochs"] == 2 and len(s["history"]) == 2 and s["history"][-1]["val_map50"] is not None
    for p in ("det.pt", "det.pt.ckpt", "det_curves.png", "det_history.json", "det_config.json"):
        assert (tmp_path / "w" / p).is_file(), p
    det = Detector.load(tmp_path / "w" / "det.pt")
    assert det.input_hw == (96, 128) and det.meta["images"] == 6
    s2 = train(TrainConfig(**{**cfg, "epochs": 3}, max_iters_per_epoch=1, resume=True))
    assert [h["epoch"] for h in s2["history"]] == [1, 2, 3]
    with pytest.raises(UserError, match="input_hw"):
        train(TrainConfig(**{**cfg, "input_hw": (128, 128)}, max_iters_per_epoch=1, resume=True))


def test_fine_tuning_from_weights_on_two_datasets(tmp_path):
    """--init starts from given weights (fresh schedule) and several synth folders train as one dataset."""
    a, b = _tiny_dataset(tmp_path / "a"), _tiny_dataset(tmp_path / "b")
    cfg = dict(out=tmp_path / "w" / "det.pt", model="nano", epochs=1, input_hw=(96, 128), crop_hw=(64, 64),
               batch=3, progress=False, threads=1, max_iters_per_epoch=1)
    train(TrainConfig(dataset=a, **cfg))
    s = train(TrainConfig(dataset=[a, b], **{**cfg, "out": tmp_path / "w2" / "det.pt"}, init=tmp_path / "w" / "det.pt"))
    assert s["images"] == 12 and s["init"] == str(tmp_path / "w" / "det.pt") and s["dataset"] == [str(a), str(b)]
    with pytest.raises(UserError, match="YOLOX-nano"):
        train(TrainConfig(dataset=a, **{**cfg, "model": "tiny"}, init=tmp_path / "w" / "det.pt"))


def test_bad_datasets_are_one_line_user_errors(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="annotations.json"):
        CocoDataset(tmp_path / "empty", (96, 128))
    data = _tiny_dataset(tmp_path / "d")
    (data / "images" / "0002.png").write_bytes(b"\x89PNG broken")
    with pytest.raises(UserError, match="corrupt"):
        CocoDataset(data, (96, 128))
    coco = json.loads((data / "annotations.json").read_text())
    coco["categories"][0]["name"] = "spanner"
    (data / "annotations.json").write_text(json.dumps(coco))
    with pytest.raises(UserError, match="spanner"):
        CocoDataset(data, (96, 128))


def test_cli_train_detector_bad_dataset_exits_2_with_one_line(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "cli.py"), "train-detector", str(tmp_path), "--out",
                        str(tmp_path / "w.pt")], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "annotations.json" in r.stderr
