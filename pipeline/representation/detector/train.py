"""``python cli.py train-detector``: train YOLOX on a COCO folder written by ``synth``.

    $ python cli.py train-detector runs/synth/train --val runs/synth/val --out runs/det/yolox_nano.pt --epochs 12
    >>> summary = train(TrainConfig(dataset=Path("runs/synth/train"), out=Path("runs/det/yolox_nano.pt")))

    COCO folder ─► letterbox (as at inference) ─► Mosaic/MixUp crops ─► HSV, flip ─► YOLOX ─► SimOTA loss
                                                   (plain crops in the last epochs, + L1)    │
                  every epoch: EMA model ─► val mAP (pycocotools) ─► WEIGHTS.ckpt (atomic) ◄┘
                  end: WEIGHTS (EMA, fp16) + WEIGHTS_curves.png + WEIGHTS_history.json

Optimiser: AdamW by default rather than the paper's SGD (lr 0.01 per 64 images, momentum 0.9, 300 epochs): a CPU
budget of about an hour allows a few thousand iterations from scratch, and AdamW gets much further in that many
steps with a far less sensitive learning rate; ``optimizer="sgd"`` gives the paper's SGD + Nesterov momentum.
Schedule as in YOLOX: quadratic warm-up, cosine decay to 5 % of the base rate, constant during the final no-aug
epochs. Weight decay is not applied to BatchNorm weights or biases. EMA of all weights and BN statistics, with a
decay ramped up over the first iterations and scaled to the run length (YOLOX uses 0.9998 for ~100k iterations).
"""

from __future__ import annotations

import io
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from pipeline.errors import UserError
from pipeline.io.atomic import atomic_write_bytes, atomic_write_json
from pipeline.report import table
from pipeline.representation.detector.augment import AugmentConfig, Augmenter
from pipeline.representation.detector.classes import CLASSES, DEFAULT_INPUT_HW
from pipeline.representation.detector.dataset import CocoDataset
from pipeline.representation.detector.ema import ModelEMA
from pipeline.representation.detector.loss import YOLOXLoss
from pipeline.representation.detector.model import SIZES, build_model, count_params
from pipeline.representation.detector.validate import Validator
from pipeline.representation.detector.weights import check_input_hw, load_weights, save_weights

CKPT_VERSION = 1


@dataclass
class TrainConfig:
    dataset: Path | tuple[Path, ...]  # one synth folder, or several (concatenated)
    out: Path
    model: str = "nano"
    epochs: int = 30
    input_hw: tuple[int, int] = DEFAULT_INPUT_HW  # letterbox size, the same at inference
    crop_hw: tuple[int, int] = (320, 320)  # training crops of the letterboxed image
    batch: int = 16
    optimizer: str = "adamw"  # adamw | sgd
    lr: float | None = None  # None: 4e-3 (AdamW) or 0.01 × batch / 64 (SGD)
    weight_decay: float | None = None  # None: 0.05 (AdamW) or 5e-4 (SGD)
    warmup_epochs: float = 1.0
    no_aug_epochs: int | None = None  # None: 15 % of the epochs (at least 1): no Mosaic/MixUp, + L1 loss
    min_lr_ratio: float = 0.05
    mixup_prob: float = 0.3
    zoom_prob: float = 0.0  # zoomed crops around a box (augment.py): trains the inference's second, zoomed pass
    zoom_scale: tuple[float, float] = (1.6, 2.4)
    val: Path | None = None
    val_images: int = 200  # at most this many (evenly spaced) val images per epoch
    seed: int = 0
    threads: int = 1
    resume: bool = False
    init: Path | None = None  # start from these weights (fine-tuning): fresh optimiser and schedule
    max_iters_per_epoch: int | None = None  # tests and timing runs
    progress: bool = True
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if isinstance(self.dataset, (list, tuple)):
            self.dataset = tuple(Path(d) for d in self.dataset)
            if len(self.dataset) == 1:
                self.dataset = self.dataset[0]
        else:
            self.dataset = Path(self.dataset)
        self.out = Path(self.out)
        self.init = Path(self.init) if self.init is not None else None
        self.val = Path(self.val) if self.val is not None else None
        if self.model not in SIZES:
            raise UserError(f"unknown model {self.model!r}; valid: {', '.join(SIZES)}")
        if self.optimizer not in ("adamw", "sgd"):
            raise UserError(f"unknown optimizer {self.optimizer!r}; valid: adamw, sgd")
        self.input_hw = check_input_hw(self.input_hw)
        self.crop_hw = check_input_hw(self.crop_hw)
        if self.epochs < 1 or self.batch < 1 or self.threads < 1:
            raise UserError("--epochs, --batch and --threads must be at least 1")
        if self.lr is None:
            self.lr = 4e-3 if self.optimizer == "adamw" else 0.01 * self.batch / 64
        if self.weight_decay is None:
            self.weight_decay = 0.05 if self.optimizer == "adamw" else 5e-4
        if self.no_aug_epochs is None:
            self.no_aug_epochs = max(1, round(0.15 * self.epochs)) if self.epochs > 1 else 0
        self.no_aug_epochs = min(self.no_aug_epochs, self.epochs)

    @property
    def ckpt_path(self) -> Path:
        return self.out.with_name(self.out.name + ".ckpt")

    def side_path(self, suffix: str) -> Path:
        return self.out.with_name(self.out.stem + suffix)

    def to_json(self) -> dict:
        d = asdict(self)
        def plain(v):
            if isinstance(v, Path):
                return str(v)
            if isinstance(v, (tuple, list)):
                return [plain(x) for x in v]
            return v

        return {k: plain(v) for k, v in d.items()}


def parse_wxh(text: str, what: str = "size") -> tuple[int, int]:
    """"640x480" (W x H, as on the command line) → (480, 640) (H, W, as everywhere in the code)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UserError(f"{what} {text!r}: expected WxH, e.g. 640x480") from None
    return check_input_hw((h, w))


def lr_at(it: int, total: int, warmup: int, no_aug: int, base: float, min_ratio: float) -> float:
    """YOLOX schedule: quadratic warm-up, cosine to ``min_ratio · base``, then flat for the no-aug iterations."""
    lo = base * min_ratio
    if it < warmup:
        return base * ((it + 1) / warmup) ** 2
    if it >= total - no_aug:
        return lo
    span = max(total - no_aug - warmup, 1)
    return lo + 0.5 * (base - lo) * (1 + math.cos(math.pi * (it - warmup) / span))


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    decay, no_decay = [], []
    for m in model.modules():
        for name, p in m.named_parameters(recurse=False):
            (no_decay if isinstance(m, torch.nn.BatchNorm2d) or name == "bias" else decay).append(p)
    groups = [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    if cfg.optimizer == "adamw":
        return torch.optim.AdamW(groups, lr=cfg.lr, betas=(0.9, 0.999))
    return torch.optim.SGD(groups, lr=cfg.lr, momentum=0.9, nesterov=True)


def _batch(aug: Augmenter, idx: np.ndarray, rng: np.random.Generator, strong: bool):
    imgs, targets = [], []
    for i in idx:
        img, boxes = aug.sample(int(i), rng, strong)
        imgs.append(img)
        targets.append(torch.from_numpy(boxes))
    x = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float()
    return x.contiguous(memory_format=torch.channels_last), targets


def save_checkpoint(path: Path, state: dict) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path, cfg: TrainConfig) -> dict:
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - anything unreadable is "not a checkpoint"
        raise UserError(f"cannot read checkpoint {path} ({type(e).__name__})") from e
    if not isinstance(ck, dict) or ck.get("version") != CKPT_VERSION:
        raise UserError(f"{path} is not a train-detector checkpoint")
    old = ck["config"]
    for key, want in (("model", cfg.model), ("input_hw", list(cfg.input_hw)), ("classes", list(CLASSES))):
        have = old.get(key) if key != "classes" else ck.get("classes")
        if have != want:
            raise UserError(f"checkpoint {path} has {key} = {have}, this run asks for {want} (start without --resume)")
    return ck


def plot_curves(path: Path, loss_log: list[list[float]], history: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    if loss_log:
        log = np.asarray(loss_log)
        k = max(1, len(log) // 100)
        smooth = lambda v: np.convolve(v, np.ones(k) / k, mode="valid")  # noqa: E731
        it = log[k - 1:, 0]
        for j, name in enumerate(("total", "iou", "obj", "cls", "l1"), start=1):
            v = smooth(log[:, j])
            a1.plot(it, np.where(v > 0, v, np.nan), label=name, lw=1.5 if j == 1 else 1)  # L1: last epochs only
        a1.set_yscale("log")
    a1.set(xlabel="iteration", ylabel="loss (moving mean)", title="training loss")
    a1.legend()
    ep = [h["epoch"] for h in history if h.get("val_map50") is not None]
    if ep:
        a2.plot(ep, [h["val_map50"] for h in history if h.get("val_map50") is not None], "o-", label="mAP@0.5")
        a2.plot(ep, [h["val_map50_95"] for h in history if h.get("val_map50") is not None], "s-",
                label="mAP@0.5:0.95")
        a2.legend()
    a2.set(xlabel="epoch", ylabel="val mAP (EMA model)", title="validation", ylim=(0, 1))
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def train(cfg: TrainConfig) -> dict:
    torch.set_num_threads(cfg.threads)
    cv2.setNumThreads(1)
    ds = CocoDataset(cfg.dataset, cfg.input_hw)
    validator = Validator(cfg.val, cfg.input_hw, cfg.val_images) if cfg.val is not None else None
    aug = Augmenter(ds.load_letterboxed, len(ds), AugmentConfig(crop_hw=cfg.crop_hw, mixup_prob=cfg.mixup_prob,
                                                                    zoom_prob=cfg.zoom_prob, zoom_scale=cfg.zoom_scale))

    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model, len(CLASSES))
    if cfg.init is not None and not (cfg.resume and cfg.ckpt_path.is_file()):  # a resumed run has its own state
        init_model, info = load_weights(cfg.init, expect_model=cfg.model)
        model.load_state_dict(init_model.state_dict())
        print(f"fine-tuning from {cfg.init} ({info['meta'].get('epochs', '?')} epochs on "
              f"{info['meta'].get('dataset', '?')})")
    model = model.train().to(memory_format=torch.channels_last)
    opt = make_optimizer(model, cfg)
    crit = YOLOXLoss(len(CLASSES))
    ipe = -(-len(ds) // cfg.batch)
    if cfg.max_iters_per_epoch:
        ipe = min(ipe, cfg.max_iters_per_epoch)
    total = ipe * cfg.epochs
    ema = ModelEMA(model, total_iters=total)
    start_epoch, history, loss_log, train_s = 0, [], [], 0.0
    if cfg.resume and cfg.ckpt_path.is_file():
        ck = load_checkpoint(cfg.ckpt_path, cfg)
        model.load_state_dict(ck["model"])
        ema.load_state_dict(ck["ema"])
        opt.load_state_dict(ck["optimizer"])
        start_epoch, history, loss_log, train_s = ck["epoch"], ck["history"], ck["loss_log"], ck["train_s"]
        print(f"resuming from {cfg.ckpt_path} after epoch {start_epoch}")
    elif cfg.resume:
        print(f"--resume: no checkpoint at {cfg.ckpt_path}, starting from scratch")

    counts = ds.n_boxes_per_class()
    print(f"YOLOX-{cfg.model} ({count_params(model) / 1e6:.2f} M params), {len(ds)} images "
          f"({', '.join(f'{c} {n}' for c, n in zip(CLASSES, counts))}), input {cfg.input_hw[1]}x{cfg.input_hw[0]}, "
          f"crops {cfg.crop_hw[1]}x{cfg.crop_hw[0]}, batch {cfg.batch}, {ipe} it/epoch, {cfg.epochs} epochs "
          f"(last {cfg.no_aug_epochs} without Mosaic/MixUp), {cfg.optimizer} lr {cfg.lr:g}, threads {cfg.threads}")
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(cfg.side_path("_config.json"), cfg.to_json())
    warmup = int(cfg.warmup_epochs * ipe)
    no_aug_iters = cfg.no_aug_epochs * ipe
    for epoch in range(start_epoch, cfg.epochs):
        strong = epoch < cfg.epochs - cfg.no_aug_epochs
        rng = np.random.default_rng([cfg.seed, epoch])  # per epoch: a resumed run draws the same samples
        order = rng.permutation(len(ds))[: ipe * cfg.batch]
        bar = tqdm(range(ipe), desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="it", disable=not cfg.progress)
        t0, sums = time.perf_counter(), np.zeros(5)
        model.train()
        for k in bar:
            it = epoch * ipe + k
            for g in opt.param_groups:
                g["lr"] = lr_at(it, total, warmup, no_aug_iters, cfg.lr, cfg.min_lr_ratio)
            x, targets = _batch(aug, order[k * cfg.batch:(k + 1) * cfg.batch], rng, strong)
            parts = crit(model.forward_raw(x), targets, use_l1=not strong)
            opt.zero_grad(set_to_none=True)
            parts["total"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            ema.update(model)
            vals = [float(parts[n].detach()) for n in ("total", "iou", "obj", "cls", "l1")]
            if not np.isfinite(vals[0]):
                raise RuntimeError(f"training diverged at iteration {it} (loss {vals[0]})")
            loss_log.append([it, *vals])
            sums += vals
            bar.set_postfix(loss=f"{sums[0] / (k + 1):.3f}", lr=f"{opt.param_groups[0]['lr']:.2e}")
        bar.close()
        epoch_s = time.perf_counter() - t0
        train_s += epoch_s
        rec = {"epoch": epoch + 1, "mosaic": strong, "loss": sums[0] / ipe,
               **{f"loss_{n}": s / ipe for n, s in zip(("iou", "obj", "cls", "l1"), sums[1:])},
               "epoch_s": round(epoch_s, 1), "val_map50": None, "val_map50_95": None}
        if validator is not None:
            m = validator(ema.module)
            rec.update(val_map50=m["map50"], val_map50_95=m["map50_95"], val_s=m["seconds"])
        history.append(rec)
        print(f"epoch {epoch + 1}: loss {rec['loss']:.3f}, {epoch_s:.0f} s"
              + (f", val mAP@0.5 {rec['val_map50']:.3f}, mAP@0.5:0.95 {rec['val_map50_95']:.3f}"
                 if rec["val_map50"] is not None else ""))
        save_checkpoint(cfg.ckpt_path, {"version": CKPT_VERSION, "config": cfg.to_json(), "classes": list(CLASSES),
                                        "epoch": epoch + 1, "model": model.state_dict(), "ema": ema.state_dict(),
                                        "optimizer": opt.state_dict(), "history": history, "loss_log": loss_log,
                                        "train_s": train_s})
        plot_curves(cfg.side_path("_curves.png"), loss_log, history)
        atomic_write_json(cfg.side_path("_history.json"), history)

    last = history[-1] if history else {}
    meta = {"dataset": cfg.to_json()["dataset"], "init": str(cfg.init) if cfg.init else None, "images": len(ds),
            "boxes_per_class": dict(zip(CLASSES, counts.tolist())),
            "epochs": cfg.epochs, "seed": cfg.seed, "crop_hw": list(cfg.crop_hw), "batch": cfg.batch,
            "optimizer": cfg.optimizer, "lr": cfg.lr, "train_s": round(train_s, 1), "threads": cfg.threads,
            "zoom_prob": cfg.zoom_prob, "zoom_scale": list(cfg.zoom_scale),
            "val": str(cfg.val) if cfg.val else None, "val_map50": last.get("val_map50"),
            "val_map50_95": last.get("val_map50_95"), "params": count_params(model)}
    save_weights(cfg.out, ema.module, cfg.model, cfg.input_hw, meta)
    rows = [[h["epoch"], "yes" if h["mosaic"] else "no", round(h["loss"], 4), h["epoch_s"],
             "-" if h["val_map50"] is None else round(h["val_map50"], 4),
             "-" if h["val_map50_95"] is None else round(h["val_map50_95"], 4)] for h in history]
    print(table(["epoch", "mosaic", "loss", "time s", "val mAP@.5", "val mAP@.5:.95"], rows))
    print(f"trained in {train_s / 60:.1f} min → {cfg.out} (checkpoint {cfg.ckpt_path}, curves "
          f"{cfg.side_path('_curves.png')})")
    return {"out": str(cfg.out), **meta, "history": history}

