"""Inference: letterbox → fused YOLOX → score filter → class-aware NMS (→ optional zoomed pass over the baseplate).

    >>> det = Detector.load()                           # assets/models/yolox_nano.pt
    >>> for d in det.detect(rgb_uint8_hxwx3, score_thr=0.3):
    ...     print(d.label, d.score, d.box)              # box: x1, y1, x2, y2 in the original image's pixels

A detection's score is objectness × class probability of the best class of its anchor point (YOLOX). NMS is
per class, so a gear standing on the baseplate is not suppressed by it; torchvision's ``batched_nms`` is used if
torchvision is installed, else OpenCV's ``cv2.dnn.NMSBoxesBatched`` (both exact, same result).

Backend: the network runs in ONNX Runtime when it is installed (the fused PyTorch model exported in memory at load
time, dynamic batch and image size; same outputs as PyTorch to ~3e-4 px, about 1.7x the frame rate on this CPU),
else in PyTorch (channels-last, inference mode). ``DETECTOR_BACKEND=torch`` forces PyTorch. ONNX Runtime's
intra-op threads follow ``torch.get_num_threads()`` (one ``InferenceSession`` per thread count), so callers set
threads once.

Plate zoom (weights trained with zoomed crops, ``train --zoom-prob``): the mounted shaft stubs are 7×9 to 8×18 px,
at the limit of the stride-8 head. After the full frame, the baseplate's box (grown by ``PLATE_MARGIN``) is cut
out, magnified ``plate_zoom`` times and run again at its own size (a multiple of 32, no letterbox upscaling); its
part detections, mapped back, join the full frame's before one class-aware NMS. Boxes touching the cut's border are
dropped (a part cut by it). It costs about a third of a frame (the plate covers ~1/20 of the image).
"""

from __future__ import annotations

import io
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from pipeline.representation.detector.augment import PAD_VALUE, letterbox
from pipeline.representation.detector.classes import CLASSES, DEFAULT_WEIGHTS
from pipeline.representation.detector.model import STRIDES, YOLOX, decode_probs, flatten_levels, make_grid
from pipeline.representation.detector.weights import load_weights

try:
    from torchvision.ops import batched_nms as _tv_batched_nms

    NMS_BACKEND = "torchvision"
except ImportError:
    _tv_batched_nms = None
    NMS_BACKEND = "opencv"

try:
    import onnx  # noqa: F401  (torch.onnx.export needs it)
    import onnxruntime as _ort
except ImportError:
    _ort = None

PRE_NMS_TOP_K = 1000
MAX_DETECTIONS = 100
PLATE_MARGIN = 0.15  # the zoomed pass's cut: the baseplate's box grown by this fraction of its size on each side
PLATE_MIN_SCORE = 0.3  # ... of a baseplate detected at least this surely
EDGE_PX = 2.0  # a zoomed-pass box within this many (zoomed) pixels of the cut's border is a cut-off part: dropped


@dataclass
class Detection:
    label: str
    score: float
    box: np.ndarray  # (4,) x1, y1, x2, y2, float pixels in the original image


def nms(boxes_xyxy: np.ndarray, scores: np.ndarray, labels: np.ndarray, iou_thr: float) -> np.ndarray:
    """Class-aware non-maximum suppression: indices of the kept boxes, highest score first."""
    if len(boxes_xyxy) == 0:
        return np.zeros(0, np.int64)
    if _tv_batched_nms is not None:
        keep = _tv_batched_nms(torch.as_tensor(boxes_xyxy, dtype=torch.float32), torch.as_tensor(scores).float(),
                               torch.as_tensor(labels), iou_thr)
        return keep.numpy().astype(np.int64)
    xywh = np.concatenate([boxes_xyxy[:, :2], boxes_xyxy[:, 2:] - boxes_xyxy[:, :2]], 1).astype(np.float64)
    keep = cv2.dnn.NMSBoxesBatched(xywh, scores.astype(np.float32), labels.astype(np.int32), 0.0, float(iou_thr))
    keep = np.asarray(keep, np.int64).reshape(-1)
    return keep[np.argsort(-scores[keep], kind="stable")]


def postprocess(out: torch.Tensor, ratios: list[float], image_hws: list[tuple[int, int]], score_thr: float,
                nms_iou: float) -> list[list[Detection]]:
    """Decoded model output (B, A, 5 + C) → detections per image in original pixels."""
    results = []
    for b in range(out.shape[0]):
        o = out[b]
        conf, label = (o[:, 5:] * o[:, 4:5]).max(1)
        keep = conf >= score_thr
        o, conf, label = o[keep], conf[keep], label[keep]
        if conf.numel() > PRE_NMS_TOP_K:
            top = conf.topk(PRE_NMS_TOP_K).indices
            o, conf, label = o[top], conf[top], label[top]
        boxes = torch.cat([o[:, :2] - o[:, 2:4] / 2, o[:, :2] + o[:, 2:4] / 2], 1) / ratios[b]
        h, w = image_hws[b]
        boxes[:, [0, 2]] = boxes[:, [0, 2]].clamp(0, w)
        boxes[:, [1, 3]] = boxes[:, [1, 3]].clamp(0, h)
        boxes, conf, label = boxes.numpy(), conf.numpy(), label.numpy()
        k = nms(boxes, conf, label, nms_iou)[:MAX_DETECTIONS]
        results.append([Detection(CLASSES[int(label[i])], float(conf[i]), boxes[i].astype(np.float64)) for i in k])
    return results


def _nchw(images: np.ndarray) -> torch.Tensor:
    """uint8 images (B, H, W, 3) → the network's contiguous float input (B, 3, H, W), 0..255."""
    return torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2), np.float32))


def _check_image(img: np.ndarray) -> None:
    if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an RGB uint8 image (H, W, 3), got {getattr(img, 'dtype', type(img))} "
                         f"{getattr(img, 'shape', '')}")


class _RawNet(torch.nn.Module):
    """The exported graph: images → raw outputs of all levels, flattened (B, A, 5 + C); decoding stays outside so
    the graph has no shape-dependent constants (any H, W multiple of 32)."""

    def __init__(self, model: YOLOX):
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return flatten_levels(self.model.forward_raw(x))


def _onnx_bytes(model: YOLOX, hw: tuple[int, int]) -> bytes:
    buf = io.BytesIO()
    with warnings.catch_warnings(), torch.inference_mode(False), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(_RawNet(model), torch.zeros(1, 3, *hw), buf, input_names=["images"], output_names=["raw"],
                          dynamic_axes={"images": {0: "b", 2: "h", 3: "w"}, "raw": {0: "b", 1: "a"}},
                          opset_version=17, dynamo=False)
    return buf.getvalue()


def _backend(requested: str | None) -> str:
    b = (requested or os.environ.get("DETECTOR_BACKEND") or ("onnxruntime" if _ort is not None else "torch")).lower()
    if b not in ("onnxruntime", "torch"):
        raise ValueError(f"unknown detector backend {b!r}; valid: onnxruntime, torch")
    if b == "onnxruntime" and _ort is None:
        raise ValueError("detector backend onnxruntime requested but onnxruntime or onnx is not installed")
    return b


def plate_zoom_of(meta: dict) -> float:
    """The zoomed pass's magnification for weights trained with zoomed crops (middle of their zoom range), else 0."""
    if float(meta.get("zoom_prob") or 0) <= 0:
        return 0.0
    lo, hi = meta.get("zoom_scale", (2.0, 2.0))
    return (float(lo) + float(hi)) / 2


class Detector:
    """YOLOX detector of the seven parts and the hand (``CLASSES``)."""

    def __init__(self, model: YOLOX, input_hw: tuple[int, int], model_name: str = "nano", meta: dict | None = None,
                 backend: str | None = None, plate_zoom: float | None = None):
        self.model = model.eval().fuse().to(memory_format=torch.channels_last)
        self.input_hw = tuple(input_hw)
        self.model_name = model_name
        self.meta = meta or {}
        self.classes = CLASSES
        self.backend = _backend(backend)
        self.plate_zoom = plate_zoom_of(self.meta) if plate_zoom is None else float(plate_zoom)
        self._onnx = _onnx_bytes(self.model, self.input_hw) if self.backend == "onnxruntime" else None
        self._sessions: dict[int, object] = {}
        self._grids: dict[tuple[int, int], tuple[torch.Tensor, torch.Tensor]] = {}

    def _session(self):
        threads = torch.get_num_threads()
        if threads not in self._sessions:
            so = _ort.SessionOptions()
            so.intra_op_num_threads = threads
            so.inter_op_num_threads = 1
            # idle workers sleep instead of spinning: a shared CPU (the tracker runs next), and no slower (measured)
            so.add_session_config_entry("session.intra_op.allow_spinning", "0")
            self._sessions[threads] = _ort.InferenceSession(self._onnx, so, providers=["CPUExecutionProvider"])
        return self._sessions[threads]

    def _grid(self, hw: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        if hw not in self._grids:
            self._grids[hw] = make_grid([(hw[0] // s, hw[1] // s) for s in STRIDES])
        return self._grids[hw]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Letterboxed batch (B, 3, H, W) float 0..255 → decoded (B, A, 4 + 1 + C), as ``YOLOX.forward``."""
        if self.backend == "torch":
            with torch.inference_mode():
                return self.model(x.contiguous(memory_format=torch.channels_last))
        xn = x.numpy() if x.is_contiguous() else np.ascontiguousarray(x.numpy())
        raw = torch.from_numpy(self._session().run(None, {"images": xn})[0])
        return decode_probs(raw, *self._grid(tuple(x.shape[-2:])))

    @classmethod
    def load(cls, path: Path = DEFAULT_WEIGHTS, expect_model: str | None = None, backend: str | None = None,
             plate_zoom: float | None = None) -> Detector:
        """Weights written by ``train-detector``; ``backend`` and ``plate_zoom`` as in the module doc (None: the
        default backend, and the zoom the weights were trained for)."""
        model, info = load_weights(Path(path), expect_model)
        return cls(model, info["input_hw"], info["model"], info["meta"], backend, plate_zoom)

    def run_hw(self, hw: tuple[int, int]) -> tuple[int, int]:
        """Letterbox size for a frame of ``hw``: the model's input size, or for a larger frame its own size padded to
        a multiple of 32 (no downscaling). The network learned the parts at the size a 600 px focal length shows them
        from about a metre; fitting a 1280x720 frame of a camera with that focal length into 640x480 would halve
        them (a mounted shaft's stub to ~4 px). tests/representation/test_detector_infer.py pins it."""
        if hw[0] <= self.input_hw[0] and hw[1] <= self.input_hw[1]:
            return self.input_hw
        return -(-hw[0] // 32) * 32, -(-hw[1] // 32) * 32

    def preprocess(self, images: list[np.ndarray]) -> tuple[torch.Tensor, list[float]]:
        batch, ratios = [], []
        sizes = [self.run_hw(img.shape[:2]) for img in images]
        hw = (max(s[0] for s in sizes), max(s[1] for s in sizes))  # one batch, one size
        for img in images:
            _check_image(img)
            lb, r = letterbox(img, hw)
            batch.append(lb)
            ratios.append(r)
        return _nchw(np.stack(batch)), ratios

    def detect_batch(self, images: list[np.ndarray], score_thr: float = 0.3,
                     nms_iou: float = 0.45) -> list[list[Detection]]:
        if len(images) == 0:
            return []
        x, ratios = self.preprocess(images)
        out = postprocess(self.forward(x), ratios, [img.shape[:2] for img in images], score_thr, nms_iou)
        if self.plate_zoom > 1:
            out = [self._with_plate_pass(img, dets, score_thr, nms_iou) for img, dets in zip(images, out)]
        return out

    def _with_plate_pass(self, img: np.ndarray, dets: list[Detection], score_thr: float,
                         nms_iou: float) -> list[Detection]:
        """``dets`` of the full frame plus the parts found in the zoomed cut around the baseplate (module doc)."""
        plates = [d for d in dets if d.label == "baseplate" and d.score >= PLATE_MIN_SCORE]
        if not plates:
            return dets
        b = plates[0].box
        m = PLATE_MARGIN * (b[2:] - b[:2])
        x0, y0 = np.maximum(np.floor(b[:2] - m), 0).astype(int)
        x1, y1 = np.minimum(np.ceil(b[2:] + m), [img.shape[1], img.shape[0]]).astype(int)
        z = self.plate_zoom
        cut = cv2.resize(img[y0:y1, x0:x1], None, fx=z, fy=z, interpolation=cv2.INTER_LINEAR)
        hw = (-(-cut.shape[0] // 32) * 32, -(-cut.shape[1] // 32) * 32)
        canvas = np.full((*hw, 3), PAD_VALUE, np.uint8)
        canvas[:cut.shape[0], :cut.shape[1]] = cut
        zd = postprocess(self.forward(_nchw(canvas[None])), [1.0], [cut.shape[:2]], score_thr, nms_iou)[0]
        ch, cw = cut.shape[:2]
        inner = [Detection(d.label, d.score, d.box / z + np.array([x0, y0, x0, y0], np.float64)) for d in zd
                 if d.label not in ("baseplate", "hand") and d.box[0] > EDGE_PX and d.box[1] > EDGE_PX
                 and d.box[2] < cw - EDGE_PX and d.box[3] < ch - EDGE_PX]
        if not inner:
            return dets
        both = dets + inner
        keep = nms(np.array([d.box for d in both]), np.array([d.score for d in both]),
                   np.array([CLASSES.index(d.label) for d in both]), nms_iou)[:MAX_DETECTIONS]
        return [both[i] for i in keep]

    def detect(self, image: np.ndarray, score_thr: float = 0.3, nms_iou: float = 0.45) -> list[Detection]:
        """Detections in one RGB uint8 image (H, W, 3), highest score first."""
        return self.detect_batch([image], score_thr, nms_iou)[0]
