"""The training configuration: one dataclass, saved beside every run and inside every checkpoint.

Presets: ``paper`` (VGG16 at full width on 224 px crops, as the paper trains it), ``small`` and ``demo``
(a narrow VGG16 on 64 px crops that trains in minutes on two CPU cores, for tests and demos).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from protocols import write_text_atomic
from training.errors import TrainingError

CONFIG_VERSION = 1


@dataclass
class TrainConfig:
    """Everything a training run depends on. Field comments double as documentation in docs/training.md."""

    dataset: str = ""  # dataset root (``ciskit dataset build`` output)
    split: str = "protocol"  # split name inside the dataset (``ciskit dataset split``)
    epochs: int = 30
    batch_size: int = 64
    optimizer: str = "adamw"  # adamw | sgd
    lr: float = 1e-4
    momentum: float = 0.9  # sgd only
    weight_decay: float = 1e-4
    scheduler: str = "cosine"  # cosine | none (per epoch)
    loss: str = "smooth_l1"  # smooth_l1 | mse, on standardised targets
    seed: int = 0
    # model: VGG16 (torchvision's layer table) scaled by width_multiplier; the crop and the highlight size in
    input_px: int = 224  # crops are resized to input_px x input_px
    width_multiplier: float = (
        1.0  # 1.0 is VGG16 itself; 0.25 keeps every layer with a quarter of the channels
    )
    batch_norm: bool = True  # vgg16_bn's layers; trains from scratch far more reliably than plain vgg16
    pool_px: int = 7  # adaptive pool before the head (VGG16: 7)
    hidden: int = 4096  # width of the two hidden layers of the head (VGG16: 4096)
    dropout: float = 0.5
    weights_path: str | None = None  # optional local torchvision vgg16(_bn) state dict for the conv layers
    # data
    frame_stride: int = 1  # train on every n-th frame of each video (neighbouring frames are near copies)
    # rows mixed at random before batching: the dataset stores a take's crops together, so without it a
    # batch holds one or two regions and batch norm hides what tells them apart (0: off)
    shuffle_buffer: int = 8192
    # loss weights inverse to the training crops of each (region, pose) cell, as the evaluation weighs them
    region_balance: bool = True
    num_workers: int = 2  # DataLoader workers
    # hardware: mixed precision and channels_last apply only on CUDA; CPU runs are float32 and bit-exact
    device: str = "auto"  # cpu | cuda | auto
    amp: bool = True
    channels_last: bool = True
    threads: int = 0  # torch CPU threads (0: torch's default); 1 is far faster on a crowded machine
    deterministic: bool = False  # CUDA only: deterministic kernels (slower); CPU runs are always repeatable
    # baselines
    ridge_alpha: float = 1.0  # spot-feature regressor's ridge penalty (on standardised features)
    fit_max_rows: int = 1_000_000  # rows (seeded sample) for target statistics and the baselines' fit
    progress: bool = False  # tqdm bars
    version: int = field(default=CONFIG_VERSION)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise TrainingError naming the first setting that is out of range."""
        checks: list[tuple[str, bool, str]] = [
            ("epochs", self.epochs >= 1, "must be >= 1"),
            ("batch_size", self.batch_size >= 1, "must be >= 1"),
            ("optimizer", self.optimizer in ("adamw", "sgd"), "must be adamw or sgd"),
            ("lr", self.lr > 0, "must be > 0"),
            ("weight_decay", self.weight_decay >= 0, "must be >= 0"),
            ("scheduler", self.scheduler in ("cosine", "none"), "must be cosine or none"),
            ("loss", self.loss in ("smooth_l1", "mse"), "must be smooth_l1 or mse"),
            ("input_px", 32 <= self.input_px <= 1024, "must be within 32..1024 (five 2x poolings)"),
            ("width_multiplier", 0 < self.width_multiplier <= 4, "must be within (0, 4]"),
            ("pool_px", 1 <= self.pool_px <= 16, "must be within 1..16"),
            ("hidden", self.hidden >= 1, "must be >= 1"),
            ("dropout", 0 <= self.dropout < 1, "must be within [0, 1)"),
            ("frame_stride", self.frame_stride >= 1, "must be >= 1"),
            ("shuffle_buffer", self.shuffle_buffer >= 0, "must be >= 0"),
            ("num_workers", self.num_workers >= 0, "must be >= 0"),
            ("threads", self.threads >= 0, "must be >= 0"),
            ("device", self.device in ("cpu", "cuda", "auto"), "must be cpu, cuda or auto"),
            ("ridge_alpha", self.ridge_alpha >= 0, "must be >= 0"),
            ("fit_max_rows", self.fit_max_rows >= 1, "must be >= 1"),
        ]
        for name, ok, problem in checks:
            if not ok:
                raise TrainingError(f"config: {name}={getattr(self, name)!r} {problem}")

    def to_dict(self) -> dict[str, Any]:
        """Plain types only, so the dict can sit inside a weights_only checkpoint."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> TrainConfig:
        """Build from a dict; unknown keys and wrong types are errors that name ``source`` and the key."""
        if not isinstance(data, dict):
            raise TrainingError(f"{source}: expected a mapping of settings, found {type(data).__name__}")
        known = {f.name: f for f in dataclasses.fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key not in known:
                raise TrainingError(f"{source}: unknown setting {key!r}; known: {', '.join(sorted(known))}")
            kwargs[key] = _coerce(source, key, value, getattr(cls(), key))
        if kwargs.get("version", CONFIG_VERSION) > CONFIG_VERSION:
            raise TrainingError(
                f"{source}: config version {kwargs['version']} is newer than {CONFIG_VERSION}"
            )
        try:
            return cls(**kwargs)
        except TrainingError as exc:
            raise TrainingError(f"{source}: {exc}") from None

    def replace(self, **changes: Any) -> TrainConfig:
        return dataclasses.replace(self, **changes)


def _coerce(source: str, key: str, value: Any, default: Any) -> Any:
    if key == "weights_path":
        return None if value is None else str(value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise TrainingError(f"{source}: {key} must be true or false, found {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise TrainingError(f"{source}: {key} must be an integer, found {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TrainingError(f"{source}: {key} must be a number, found {value!r}")
        return float(value)
    if not isinstance(value, str):
        raise TrainingError(f"{source}: {key} must be a string, found {value!r}")
    return value


PRESETS: dict[str, dict[str, Any]] = {
    # The paper: VGG16 regressing position and pose from the eye image and the highlight size. It names the
    # network only; the rest are torchvision's VGG16 defaults and common fine-tuning settings.
    "paper": {},
    # Two CPU cores: a quarter-width VGG16 on 64 px crops, every second frame, a few epochs.
    "small": {
        "epochs": 6,
        "batch_size": 32,
        "lr": 1e-3,
        "input_px": 64,
        "width_multiplier": 0.25,
        "pool_px": 1,
        "hidden": 256,
        "dropout": 0.1,
        "frame_stride": 2,
        "num_workers": 0,
    },
}
# `make demo`: the small network on every 3rd frame (30 fps takes: neighbours are near copies), one thread
# (two torch threads were slower than one on a busy 2-core machine), so the demo's training takes minutes.
# 8 epochs at lr 5e-4: on the demo study the loss sits near the mean predictor's for 2-4 epochs before it
# falls; 1e-3 learnt the lateral position less well (LOffset flat on one of two studies), 3e-3 not at all.
PRESETS["demo"] = {**PRESETS["small"], "epochs": 8, "lr": 5e-4, "frame_stride": 3, "threads": 1}


def load_config(name_or_path: str | Path | None) -> TrainConfig:
    """A preset name (``paper``, ``small``), a YAML/JSON file, or None for the paper preset."""
    if name_or_path is None:
        return TrainConfig()
    if str(name_or_path) in PRESETS:
        return TrainConfig.from_dict(PRESETS[str(name_or_path)], source=f"preset {name_or_path}")
    path = Path(name_or_path)
    if not path.is_file():
        raise TrainingError(f"{path}: no such config file (or preset: {', '.join(PRESETS)})")
    text = path.read_text(encoding="utf-8")
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (yaml.YAMLError, json.JSONDecodeError) as exc:
        raise TrainingError(
            f"{path}: not valid {'JSON' if path.suffix == '.json' else 'YAML'}: {exc}"
        ) from None
    return TrainConfig.from_dict(data or {}, source=str(path))


def save_config(config: TrainConfig, path: Path) -> None:
    """Write the config as YAML (or JSON for a .json path), atomically."""
    data = config.to_dict()
    if path.suffix == ".json":
        text = json.dumps(data, indent=2, sort_keys=True) + "\n"
    else:
        text = yaml.safe_dump(data, sort_keys=False)
    write_text_atomic(path, text)
