"""From crops with labels to model inputs.

A :class:`CropSource` gives two things per split side: the label columns as an Arrow table (for the
baselines and the target statistics; no images) and a torch ``IterableDataset`` of row dicts with an
``image`` (uint8 H x W x 3) and the label columns. :class:`DatasetSource` reads a ciskit dataset through
``dataset.CropStream``; :class:`TableSource` serves an in-memory Arrow table with the same columns (tests,
benchmarks). :func:`make_loader` turns either into batches of tensors.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from training.columns import AUX, KEYS, LABEL_COLUMNS, SIDES, SPOT, TARGETS, label_matrix, num, spot_matrix
from training.config import TrainConfig
from training.errors import TrainingError

log = logging.getLogger(__name__)

# torchvision's ImageNet statistics, so a local pretrained trunk sees what it was trained on.
IMAGE_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGE_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


@dataclass(frozen=True)
class Normalisation:
    """Per-column mean and std of the targets and the highlight size, from the training side."""

    target_mean: tuple[float, ...]
    target_std: tuple[float, ...]
    aux_mean: tuple[float, ...]
    aux_std: tuple[float, ...]

    @classmethod
    def from_labels(cls, labels: pa.Table) -> Normalisation:
        if labels.num_rows == 0:
            raise TrainingError("no training rows: the split's train side has no valid crops")
        t = label_matrix(labels, TARGETS)
        a = label_matrix(labels, AUX)
        return cls(*_mean_std(t), *_mean_std(a))

    def encode_targets(self, y: np.ndarray) -> np.ndarray:
        """(N, 5) targets in their units -> standardised."""
        return (y - np.asarray(self.target_mean)) / np.asarray(self.target_std)

    def decode_targets(self, z: np.ndarray) -> np.ndarray:
        """(N, 5) standardised -> metres and degrees."""
        return z * np.asarray(self.target_std) + np.asarray(self.target_mean)

    def encode_aux(self, a: np.ndarray) -> np.ndarray:
        return (a - np.asarray(self.aux_mean)) / np.asarray(self.aux_std)

    def to_dict(self) -> dict[str, list[float]]:
        return {k: list(v) for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Sequence[float]]) -> Normalisation:
        return cls(
            **{k: tuple(float(x) for x in d[k]) for k in ("target_mean", "target_std", "aux_mean", "aux_std")}
        )


def _mean_std(x: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    mean = x.mean(axis=0)
    std = x.std(axis=0)
    # A constant column (one field, one pose) carries no information: leave it at zero after encoding.
    std = np.where(std > 1e-9, std, 1.0)
    return tuple(float(v) for v in mean), tuple(float(v) for v in std)


class CropSource:
    """Where crops come from: labels (no images) and a stream of row dicts, per split side."""

    name = "crops"

    def labels(self, side: str, columns: Sequence[str] = LABEL_COLUMNS) -> pa.Table:
        """The side's valid rows, ``columns`` (of LABEL_COLUMNS) only."""
        raise NotImplementedError

    def stream(self, side: str, *, shuffle: bool, seed: int, epoch: int = 0) -> IterableDataset:
        """Row dicts (``image`` uint8 H x W x 3 plus LABEL_COLUMNS); the order depends on (seed, epoch) only."""
        raise NotImplementedError

    @property
    def pose_region(self) -> tuple[int, int] | None:
        """The protocol's pose region where the source knows it (else the metrics read it off the data)."""
        return None


class TableSource(CropSource):
    """An in-memory table with an ``image`` column (JPEG bytes or H x W x 3 uint8 lists) and label columns.

    ``split`` maps take_id -> 'train' | 'test' (a table with take_id, side, as ``dataset.read_split``
    returns). Rows with ``valid == False`` are dropped when the column is there, as CropStream does.
    """

    def __init__(self, table: pa.Table, split: pa.Table, name: str = "table"):
        missing = [c for c in (*LABEL_COLUMNS, "image") if c not in table.column_names]
        if missing:
            raise TrainingError(f"{name}: crop table lacks columns {missing}")
        if "valid" in table.column_names:
            table = table.filter(pc.equal(table.column("valid"), True))
        self.table = table
        self.name = name
        self._side = dict(zip(split.column("take_id").to_pylist(), split.column("side").to_pylist()))

    def _rows(self, side: str) -> pa.Table:
        _check_side(side)
        mask = pa.array([self._side.get(t) == side for t in self.table.column("take_id").to_pylist()])
        return self.table.filter(mask)

    def labels(self, side: str, columns: Sequence[str] = LABEL_COLUMNS) -> pa.Table:
        return self._rows(side).select(list(columns))

    def stream(self, side: str, *, shuffle: bool, seed: int, epoch: int = 0) -> IterableDataset:
        return _TableStream(self._rows(side), shuffle=shuffle, seed=[seed, epoch])


class _TableStream(IterableDataset):
    """Rows of a table as dicts; shuffled by seed, then dealt out across DataLoader workers."""

    def __init__(self, table: pa.Table, *, shuffle: bool, seed: list[int]):
        self.table = table
        self.shuffle = shuffle
        self.seed = seed

    def __iter__(self) -> Iterator[dict[str, Any]]:
        order = np.arange(self.table.num_rows)
        if self.shuffle:
            order = np.random.default_rng(self.seed).permutation(order)
        info = get_worker_info()
        if info is not None:
            order = order[info.id :: info.num_workers]
        for start in range(0, len(order), 256):
            chunk = self.table.take(pa.array(order[start : start + 256])).to_pylist()
            for row in chunk:
                row["image"] = decode_image(row["image"])
                yield row


def decode_image(value: Any) -> np.ndarray:
    """JPEG bytes or an array-like -> uint8 H x W x 3."""
    if isinstance(value, bytes | bytearray | memoryview):
        import simplejpeg

        return simplejpeg.decode_jpeg(bytes(value), colorspace="RGB")
    arr = np.asarray(value, dtype=np.uint8)
    if arr.ndim == 2:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    return arr


class DatasetSource(CropSource):
    """A ciskit dataset folder and one of its splits, read through ``dataset.CropStream``."""

    def __init__(self, root: str | Path, split: str):
        import dataset

        self.root = Path(root)
        self.split = split
        self.name = f"{self.root.name}:{split}"
        if not (self.root / "meta" / "info.json").is_file():
            raise TrainingError(
                f"{self.root}: not a ciskit dataset (no meta/info.json; `ciskit dataset build`)"
            )
        self._dataset = dataset
        self._ds = dataset.open_dataset(self.root)
        splits = dataset.list_splits(self.root)
        if split not in splits:
            raise TrainingError(
                f"{self.root}: no split {split!r}; splits are {splits} (make one with `ciskit dataset split`)"
            )

    def labels(self, side: str, columns: Sequence[str] = LABEL_COLUMNS) -> pa.Table:
        _check_side(side)
        split = self._dataset.read_split(self._ds, self.split)
        # take_uid (session/take), not take_id: every subject records the same take ids
        uids = split.filter(pc.equal(split.column("side"), side)).column("take_uid").combine_chunks()
        # filtered in the scan, so neither take_uid nor unused columns are held for millions of rows
        wanted = pc.field("valid") & pc.field("take_uid").isin(uids)
        return self._ds.table(columns=list(columns), filter=wanted)

    def stream(self, side: str, *, shuffle: bool, seed: int, epoch: int = 0) -> IterableDataset:
        _check_side(side)
        stream = self._dataset.CropStream(
            self.root,
            split=self.split,
            side=side,
            valid_only=True,
            columns=list(LABEL_COLUMNS),
            shuffle=shuffle,
            seed=seed,
        )
        stream.set_epoch(epoch)
        return stream

    @property
    def pose_region(self) -> tuple[int, int] | None:
        runs = (self._ds.info.get("protocol") or {}).get("runs") or {}
        region = runs.get("pose_region")
        return (int(region[0]), int(region[1])) if region else None


def _check_side(side: str) -> None:
    if side not in SIDES:
        raise TrainingError(f"split side must be one of {SIDES}, found {side!r}")


# What defines a cell of the paper's evaluation, Pred(i, j, p): a region at one pose, per field and run kind.
CELL_COLUMNS = ("field", "kind", "region_row", "region_col", "yaw_deg", "pitch_deg")


class RegionWeights:
    """Per-crop loss weights inverse to the number of training crops of the crop's cell (region, pose).

    The evaluation gives every region the same weight (LOffset averages regions, not crops), but valid crops
    are not spread evenly: edge regions lose more to invalid frames and the pose region holds the pose run
    too, so an unweighted loss spends most of its effort where crops are plentiful and pulls the scarce
    regions towards the mean. Weights have mean 1 over the training rows the loader yields (after
    ``frame_stride``), so the loss keeps its scale; they depend on the labels only, not on any draw.
    """

    def __init__(self, labels: pa.Table, frame_stride: int = 1):
        missing = [c for c in (*CELL_COLUMNS, "frame_index") if c not in labels.column_names]
        if missing:
            raise TrainingError(f"region weights: label table lacks columns {missing}")
        df = labels.select([*CELL_COLUMNS, "frame_index"]).to_pandas()
        if frame_stride > 1:
            df = df[df["frame_index"] % frame_stride == 0]
        if df.empty:
            raise TrainingError("region weights: no training rows")
        counts = df.groupby(
            [df[c] if c not in ("yaw_deg", "pitch_deg") else df[c].round(1) for c in CELL_COLUMNS]
        ).size()
        n, cells = int(counts.sum()), len(counts)
        self.table: dict[tuple[Any, ...], float] = {
            tuple(_cell_value(c, v) for c, v in zip(CELL_COLUMNS, key)): n / (cells * int(k))
            for key, k in counts.items()
        }

    def of(self, row: dict[str, Any]) -> float:
        """The weight of a row dict (1.0 for a cell the training side does not hold)."""
        return self.table.get(tuple(_cell_value(c, row[c]) for c in CELL_COLUMNS), 1.0)


def _cell_value(column: str, value: Any) -> Any:
    if column in ("yaw_deg", "pitch_deg"):
        return round(float(value), 1)
    if column in ("region_row", "region_col"):
        return int(value)
    return str(value)


class Prepare:
    """Row dict -> model inputs: resized normalised image, standardised highlight size and targets."""

    def __init__(self, input_px: int, norm: Normalisation, weights: RegionWeights | None = None):
        self.input_px = input_px
        self.norm = norm
        self.weights = weights

    def shrink(self, row: dict[str, Any]) -> dict[str, Any]:
        """The row with its image decoded and, where larger than input_px, resized: what a shuffle buffer
        holds (a 64 px uint8 crop is 12 KB; a 224 px model keeps the stored 128 px crop, 49 KB)."""
        img = self._image(row)
        if img.shape[0] > self.input_px or img.shape[1] > self.input_px:
            img = self._resize(img)
        return {**row, "image": img}

    def _image(self, row: dict[str, Any]) -> np.ndarray:
        img = decode_image(row["image"]) if not isinstance(row["image"], np.ndarray) else row["image"]
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        return img

    def _resize(self, img: np.ndarray) -> np.ndarray:
        # INTER_AREA: a small bright spot keeps its energy when shrunk instead of flickering away.
        return cv2.resize(img, (self.input_px, self.input_px), interpolation=cv2.INTER_AREA)

    def __call__(self, row: dict[str, Any]) -> dict[str, Any]:
        img = self._image(row)
        if img.shape[0] != self.input_px or img.shape[1] != self.input_px:
            img = self._resize(img)
        x = (img.astype(np.float32) / 255.0 - IMAGE_MEAN) / IMAGE_STD
        truth = np.array([num(row[c]) for c in TARGETS])
        aux = np.array([num(row[c]) for c in AUX])
        out: dict[str, Any] = {
            "image": torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1))),
            "aux": torch.from_numpy(self.norm.encode_aux(aux).astype(np.float32)),
            "target": torch.from_numpy(self.norm.encode_targets(truth).astype(np.float32)),
            "truth": torch.from_numpy(truth),
            "highlight": torch.from_numpy(aux),
            "spot": torch.from_numpy(spot_matrix({c: [row[c]] for c in SPOT})[0]),
        }
        if self.weights is not None:
            out["weight"] = torch.tensor(self.weights.of(row), dtype=torch.float32)
        for k in KEYS:
            out[k] = row[k]
        return out


class _Prepared(IterableDataset):
    """Keeps every ``frame_stride``-th frame, mixes rows in a seeded shuffle buffer, applies :class:`Prepare`
    (inside the DataLoader workers).

    Why the buffer: a ciskit dataset stores a take's crops together and its row groups hold a few takes of
    neighbouring regions, so ``CropStream`` (which shuffles row groups, then rows within one) hands out
    batches of one or two grid regions. Batch norm then normalises away exactly what tells the regions
    apart and the network collapses to the mean predictor (it did: ``make demo``'s VGG16 equalled the mean
    to the millimetre). ``buffer`` rows from several row groups are drawn at random, as in tf.data's
    ``shuffle(buffer_size)``; the draw depends only on (seed, epoch, worker), so a resumed run sees the
    same batches.
    """

    def __init__(
        self,
        inner: IterableDataset,
        prepare: Prepare,
        frame_stride: int,
        *,
        buffer: int = 0,
        seed: Sequence[int] = (0,),
    ):
        self.inner = inner
        self.prepare = prepare
        self.frame_stride = frame_stride
        self.buffer = buffer
        self.seed = list(seed)

    def _rows(self) -> Iterator[dict[str, Any]]:
        for row in self.inner:
            if self.frame_stride > 1 and int(row["frame_index"]) % self.frame_stride:
                continue
            yield row

    def __iter__(self) -> Iterator[dict[str, Any]]:
        if self.buffer <= 1:
            for row in self._rows():
                yield self.prepare(row)
            return
        info = get_worker_info()
        rng = np.random.default_rng([*self.seed, info.id if info is not None else 0, 11])
        held: list[dict[str, Any]] = []
        for row in self._rows():
            row = self.prepare.shrink(row)
            if len(held) < self.buffer:
                held.append(row)
                continue
            j = int(rng.integers(len(held)))
            out, held[j] = held[j], row
            yield self.prepare(out)
        for j in rng.permutation(len(held)):
            yield self.prepare(held[j])


def make_loader(
    source: CropSource,
    side: str,
    config: TrainConfig,
    norm: Normalisation,
    *,
    shuffle: bool,
    epoch: int = 0,
    frame_stride: int = 1,
    pin_memory: bool = False,
    weights: RegionWeights | None = None,
) -> DataLoader:
    """Batches of dicts: image (N, 3, P, P), aux (N, 2), target (N, 5), truth (N, 5), highlight (N, 2) in
    metres, spot (N, 5), weight (N,) where ``weights`` is given, and the key columns as lists.

    The shuffle order (the source's, then ``config.shuffle_buffer``'s) depends only on (seed, epoch), so a
    resumed run sees the same batches.
    """
    rows = source.stream(side, shuffle=shuffle, seed=config.seed, epoch=epoch)
    buffer = config.shuffle_buffer if shuffle else 0
    stream = _Prepared(
        rows, Prepare(config.input_px, norm, weights), frame_stride, buffer=buffer, seed=(config.seed, epoch)
    )
    return DataLoader(
        stream,
        batch_size=config.batch_size,
        num_workers=config.num_workers,
        pin_memory=pin_memory,
        persistent_workers=False,
    )


def count_rows(labels: pa.Table, frame_stride: int) -> int:
    """How many rows a loader yields with this frame stride (for progress bars)."""
    if frame_stride <= 1:
        return labels.num_rows
    fi = labels.column("frame_index").to_numpy()
    return int(np.count_nonzero(fi % frame_stride == 0))
