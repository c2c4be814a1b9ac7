"""Training in the shape of torchvision's references/classification: train_one_epoch, evaluate, main.

``main(config, out)`` fits the baselines, trains VGG16 for ``config.epochs`` and checkpoints after every
epoch; ``main(..., resume=True)`` continues from the last checkpoint. On CPU a resumed run ends
bit-identical to an uninterrupted one: the data order depends only on (seed, epoch) and every RNG state
travels in the checkpoint.
"""

from __future__ import annotations

import contextlib
import json
import logging
import random
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import torch
from torch import nn

from protocols import write_text_atomic
from training.baselines import baselines_from_dict, baselines_to_dict, fit_baselines
from training.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from training.columns import AUX, SPOT, TARGETS
from training.config import TrainConfig, save_config
from training.data import (
    KEYS,
    CropSource,
    DatasetSource,
    Normalisation,
    RegionWeights,
    count_rows,
    make_loader,
)
from training.errors import TrainingError
from training.model import build_model, count_parameters

log = logging.getLogger(__name__)

# Settings a resumed run may change without changing what it computes (epochs extends the schedule).
RESUMABLE = {"epochs", "device", "num_workers", "threads", "progress", "dataset"}
CHECKPOINT = Path("checkpoints") / "last.pt"
# What the target statistics, the baselines and the progress count need of the training labels.
FIT_COLUMNS = ("frame_index", "field", "kind", "region_row", "region_col", *TARGETS, *AUX, *SPOT)


def set_seeds(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def set_threads(threads: int) -> None:
    """torch's CPU thread count; 0 leaves torch's default. Results on CPU do not depend on it."""
    if threads > 0 and torch.get_num_threads() != threads:
        torch.set_num_threads(threads)


def sample_rows(table: pa.Table, max_rows: int, seed: int) -> pa.Table:
    """At most ``max_rows`` rows, a seeded sample in table order (the baselines' design matrix is dense)."""
    if table.num_rows <= max_rows:
        return table
    keep = np.sort(np.random.default_rng([seed, 7]).choice(table.num_rows, max_rows, replace=False))
    return table.take(pa.array(keep))


def resolve_device(name: str) -> torch.device:
    """'auto' -> cuda where one is there, else cpu; 'cuda' without one is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise TrainingError("--device cuda: no CUDA device is available (torch.cuda.is_available() is False)")
    return torch.device(name)


@dataclass(frozen=True)
class Precision:
    """How tensors run on a device: autocast dtype (None: float32), grad scaling, memory format."""

    amp_dtype: torch.dtype | None = None
    channels_last: bool = False

    @classmethod
    def for_device(cls, device: torch.device, config: TrainConfig) -> Precision:
        if device.type != "cuda":
            return cls()  # CPU: float32, contiguous, bit-exact
        dtype = None
        if config.amp:
            dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        return cls(dtype, config.channels_last)

    def autocast(self, device: torch.device) -> contextlib.AbstractContextManager:
        if self.amp_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=device.type, dtype=self.amp_dtype)

    def image(self, batch: dict[str, Any], device: torch.device) -> torch.Tensor:
        x = batch["image"].to(device, non_blocking=True)
        return x.contiguous(memory_format=torch.channels_last) if self.channels_last else x


def make_criterion(config: TrainConfig) -> nn.Module:
    return nn.SmoothL1Loss() if config.loss == "smooth_l1" else nn.MSELoss()


def sample_losses(criterion: nn.Module, out: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(N,) per-crop loss, averaged over the targets, with ``criterion``'s settings."""
    if isinstance(criterion, nn.SmoothL1Loss):
        el = nn.functional.smooth_l1_loss(out, target, reduction="none", beta=criterion.beta)
    elif isinstance(criterion, nn.MSELoss):
        el = nn.functional.mse_loss(out, target, reduction="none")
    else:
        raise TrainingError(f"no per-crop form of {type(criterion).__name__}")
    return el.mean(dim=1)


def make_optimizer(config: TrainConfig, model: nn.Module) -> torch.optim.Optimizer:
    if config.optimizer == "sgd":
        return torch.optim.SGD(
            model.parameters(), lr=config.lr, momentum=config.momentum, weight_decay=config.weight_decay
        )
    return torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)


def make_scheduler(
    config: TrainConfig, optimizer: torch.optim.Optimizer
) -> torch.optim.lr_scheduler.LRScheduler:
    if config.scheduler == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=config.epochs)
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lr_lambda=_constant)


def _constant(epoch: int) -> float:
    return 1.0


def _bar(it: Iterable, enabled: bool, total: int | None, desc: str) -> Iterable:
    if not enabled:
        return it
    from tqdm import tqdm

    return tqdm(it, total=total, desc=desc, unit="batch", leave=False)


def train_one_epoch(
    model: nn.Module,
    criterion: nn.Module,
    optimizer: torch.optim.Optimizer,
    loader: Iterable[dict[str, Any]],
    device: torch.device,
    epoch: int,
    *,
    precision: Precision = Precision(),
    scaler: torch.amp.GradScaler | None = None,
    progress: bool = False,
    total_batches: int | None = None,
) -> dict[str, float]:
    """One pass over ``loader``; returns the epoch's mean loss, image count and images/s."""
    model.train()
    loss_sum, n, t0 = 0.0, 0, time.perf_counter()
    for i, batch in enumerate(_bar(loader, progress, total_batches, f"epoch {epoch + 1}")):
        image = precision.image(batch, device)
        aux = batch["aux"].to(device, non_blocking=True)
        target = batch["target"].to(device, non_blocking=True)
        with precision.autocast(device):
            out = model(image, aux)
        if "weight" in batch:
            # region-balanced: weights have mean 1 over the epoch, so this is the balanced loss's estimate
            weight = batch["weight"].to(device, non_blocking=True)
            loss = (sample_losses(criterion, out.float(), target) * weight).mean()
        else:
            loss = criterion(out.float(), target)
        if not torch.isfinite(loss):
            raise TrainingError(f"loss became {loss.item()} at epoch {epoch + 1}, batch {i + 1}: lower lr")
        optimizer.zero_grad(set_to_none=True)
        if scaler is not None:
            scaler.scale(loss).backward()
            scaler.step(optimizer)
            scaler.update()
        else:
            loss.backward()
            optimizer.step()
        loss_sum += loss.item() * len(target)
        n += len(target)
    if n == 0:
        raise TrainingError(f"epoch {epoch + 1}: the training loader yielded no crops")
    seconds = time.perf_counter() - t0
    return {
        "epoch": epoch + 1,
        "loss": loss_sum / n,
        "images": n,
        "seconds": seconds,
        "images_per_s": n / seconds,
        "lr": optimizer.param_groups[0]["lr"],
    }


@dataclass
class FramePredictions:
    """Per-crop outputs of :func:`evaluate`: key columns, truth, prediction, spot, highlight (numpy)."""

    keys: dict[str, list[Any]] = field(default_factory=dict)
    truth: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    pred: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    spot: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    highlight: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    loss: float = float("nan")

    def __len__(self) -> int:
        return len(self.truth)


@torch.inference_mode()
def evaluate(
    model: nn.Module,
    loader: Iterable[dict[str, Any]],
    device: torch.device,
    norm: Normalisation,
    *,
    criterion: nn.Module | None = None,
    precision: Precision = Precision(),
    progress: bool = False,
    total_batches: int | None = None,
) -> FramePredictions:
    """Predict every crop of ``loader`` (in its order) and decode to metres and degrees."""
    model.eval()
    keys: dict[str, list[Any]] = {k: [] for k in KEYS}
    truth, pred, spot, hl = [], [], [], []
    loss_sum, n = 0.0, 0
    for batch in _bar(loader, progress, total_batches, "predict"):
        image = precision.image(batch, device)
        with precision.autocast(device):
            out = model(image, batch["aux"].to(device)).float()
        if criterion is not None:
            target = batch["target"].to(device)
            loss_sum += criterion(out, target).item() * len(target)
        n += len(out)
        pred.append(norm.decode_targets(out.cpu().double().numpy()))
        truth.append(batch["truth"].numpy())
        spot.append(batch["spot"].numpy())
        hl.append(batch["highlight"].numpy())
        for k in KEYS:
            v = batch[k]
            keys[k].extend(v.tolist() if isinstance(v, torch.Tensor) else list(v))
    if n == 0:
        return FramePredictions(keys=keys)
    return FramePredictions(
        keys,
        np.concatenate(truth),
        np.concatenate(pred),
        np.concatenate(spot),
        np.concatenate(hl),
        loss_sum / n if criterion is not None else float("nan"),
    )


@dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    checkpoint: Path
    epochs_done: int
    history: list[dict[str, float]]


def main(
    config: TrainConfig,
    out: Path,
    *,
    resume: bool = False,
    source: CropSource | None = None,
    stop_after_epoch: int | None = None,
    on_epoch: Callable[[dict[str, float]], None] | None = None,
) -> TrainResult:
    """Train into run folder ``out``: config.yaml, baselines.json, history.json, checkpoints/last.pt.

    ``source`` defaults to the dataset at ``config.dataset`` with ``config.split``. ``stop_after_epoch``
    ends the call early (a time-boxed job); a later ``resume=True`` call continues where it stopped.
    ``on_epoch`` is called with each epoch's stats once its checkpoint is on disk.
    """
    out = Path(out)
    ckpt_path = out / CHECKPOINT
    state: dict[str, Any] | None = None
    if resume:
        state = load_checkpoint(ckpt_path)
        config = _resumed_config(
            TrainConfig.from_dict(state["config"], source=str(ckpt_path)), config, ckpt_path
        )
    elif ckpt_path.exists():
        raise TrainingError(
            f"{out}: already holds a run ({ckpt_path}); pass --resume to continue it or pick a new --out"
        )
    if source is None:
        if not config.dataset:
            raise TrainingError("config: dataset is empty (give the dataset folder)")
        source = DatasetSource(config.dataset, config.split)
    device = resolve_device(config.device)
    precision = Precision.for_device(device, config)
    set_threads(config.threads)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = not config.deterministic
        torch.backends.cudnn.deterministic = config.deterministic

    set_seeds(config.seed)
    train_labels = source.labels("train", FIT_COLUMNS)
    fit_labels = sample_rows(train_labels, config.fit_max_rows, config.seed)
    norm = Normalisation.from_labels(fit_labels)
    baselines = fit_baselines(fit_labels, config.ridge_alpha)
    out.mkdir(parents=True, exist_ok=True)
    save_config(config, out / "config.yaml")
    write_text_atomic(out / "baselines.json", json.dumps(baselines_to_dict(baselines), indent=1) + "\n")

    model = build_model(config).to(device)
    if precision.channels_last:
        model = model.to(memory_format=torch.channels_last)
    criterion = make_criterion(config)
    optimizer = make_optimizer(config, model)
    scheduler = make_scheduler(config, optimizer)
    scaler = torch.amp.GradScaler("cuda") if precision.amp_dtype == torch.float16 else None
    history: list[dict[str, float]] = []
    start = 0
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        if isinstance(scheduler, torch.optim.lr_scheduler.CosineAnnealingLR):
            scheduler.T_max = config.epochs  # an extended run stretches the rest of its schedule
        if scaler is not None and state.get("scaler"):
            scaler.load_state_dict(state["scaler"])
        norm = Normalisation.from_dict(state["normalisation"])
        baselines = baselines_from_dict(state["baselines"])
        history = list(state["history"])
        start = int(state["epoch"])
        set_rng_state(state["rng"])
        log.info("resuming %s at epoch %d of %d", out, start + 1, config.epochs)
    log.info(
        "training %s on %s (%s): %d parameters, %d training crops",
        source.name,
        device,
        precision,
        count_parameters(model),
        train_labels.num_rows,
    )
    n_train = count_rows(train_labels, config.frame_stride)
    weights = RegionWeights(train_labels, config.frame_stride) if config.region_balance else None
    total_batches = -(-n_train // config.batch_size)
    for epoch in range(start, config.epochs):
        loader = make_loader(
            source,
            "train",
            config,
            norm,
            shuffle=True,
            epoch=epoch,
            frame_stride=config.frame_stride,
            pin_memory=device.type == "cuda",
            weights=weights,
        )
        stats = train_one_epoch(
            model,
            criterion,
            optimizer,
            loader,
            device,
            epoch,
            precision=precision,
            scaler=scaler,
            progress=config.progress,
            total_batches=total_batches,
        )
        scheduler.step()
        history.append(stats)
        log.info(
            "epoch %d/%d: loss %.4f, %.1f images/s",
            epoch + 1,
            config.epochs,
            stats["loss"],
            stats["images_per_s"],
        )
        save_checkpoint(
            ckpt_path,
            {
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "scaler": scaler.state_dict() if scaler is not None else {},
                "epoch": epoch + 1,
                "rng": rng_state(),
                "config": config.to_dict(),
                "normalisation": norm.to_dict(),
                "baselines": baselines_to_dict(baselines),
                "history": history,
            },
        )
        write_text_atomic(out / "history.json", json.dumps(history, indent=1) + "\n")
        if on_epoch is not None:
            on_epoch(stats)
        if stop_after_epoch is not None and epoch + 1 >= stop_after_epoch:
            break
    done = history[-1]["epoch"] if history else start
    return TrainResult(out, ckpt_path, int(done), history)


def _resumed_config(saved: TrainConfig, given: TrainConfig, path: Path) -> TrainConfig:
    """The checkpoint's config with the few settings a resume may change taken from ``given``."""
    a, b = saved.to_dict(), given.to_dict()
    changed = sorted(k for k in a if a[k] != b[k] and k not in RESUMABLE)
    if changed:
        raise TrainingError(
            f"{path}: cannot resume with different settings {changed} "
            f"(saved {[a[k] for k in changed]}, given {[b[k] for k in changed]}); start a new run instead"
        )
    if given.epochs < saved.epochs:
        log.warning("resuming with epochs=%d < saved %d: the run ends early", given.epochs, saved.epochs)
    return saved.replace(**{k: b[k] for k in RESUMABLE})
