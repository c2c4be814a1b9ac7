"""``CropStream``: the crops as a torch ``IterableDataset`` that streams row groups.

The unit of work is one row group of one crops file (about 1k rows). Units are dealt round-robin to every
(distributed rank, DataLoader worker) pair, so each crop is read by exactly one of them per epoch; the
order of units (and of rows inside a unit) is shuffled per epoch when asked (``set_epoch``). Row groups
that cannot hold a wanted take (by their take_uid statistics) or a valid crop are never read.

Samples are dicts: ``image`` is an RGB ``uint8`` numpy array of shape (H, W, 3) (the default collate makes
it a (B, H, W, 3) uint8 tensor; permute and scale it in your transform), plus the label columns as numpy
scalars (floats NaN where null), strings as ``str`` and ``spot_bbox`` as a float32 array of 4. With
``batch_rows=N`` the stream yields dicts of whole batches instead (``image`` (N, H, W, 3), labels as
arrays or lists): use ``DataLoader(stream, batch_size=None)``; the last batch of each worker may be short.
Rows without an image are never yielded.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import simplejpeg
import torch
from torch.utils.data import IterableDataset, get_worker_info

from dataset.errors import DatasetError
from dataset.layout import CROPS_SCHEMA
from dataset.reader import open_dataset
from dataset.splits import SIDES, read_split

DEFAULT_COLUMNS = (
    "subject",
    "field",
    "region_row",
    "region_col",
    "position_x_m",
    "position_z_m",
    "height_m",
    "yaw_deg",
    "pitch_deg",
    "highlight_width_m",
    "highlight_height_m",
    "highlight_area_m2",
    "take_id",
    "take_uid",
    "session_id",
    "video_id",
    "frame_index",
    "eye",
    "valid",
    "spot_area_px",
    "spot_cx_px",
    "spot_cy_px",
    "spot_bbox",
)


def _rank_world() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def _stat(md: pq.RowGroupMetaData, col: int) -> tuple[Any, Any] | None:
    s = md.column(col).statistics
    if s is None or not s.has_min_max:
        return None
    return s.min, s.max


def _column_values(arr: pa.ChunkedArray | pa.Array) -> Any:
    """numpy for numbers (NaN where null), list of str for strings, (n, k) float32 for fixed lists."""
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    t = arr.type
    if pa.types.is_fixed_size_list(t):
        k = t.list_size
        vals = arr.values.slice(arr.offset * k, len(arr) * k).to_numpy(zero_copy_only=False)
        out = vals.astype(np.float32).reshape(len(arr), k)
        if arr.null_count:
            out[np.asarray(arr.is_null())] = np.nan
        return out
    if pa.types.is_string(t) or pa.types.is_large_string(t) or pa.types.is_list(t):
        return arr.to_pylist()
    if pa.types.is_floating(t):
        return arr.to_numpy(zero_copy_only=False)
    if arr.null_count:
        return arr.to_numpy(zero_copy_only=False).astype(np.float64)
    return arr.to_numpy(zero_copy_only=False)


class CropStream(IterableDataset):
    """Stream crops (optionally one side of a stored split) to torch, sharded over workers and ranks."""

    def __init__(
        self,
        root: str | Path,
        *,
        split: str | None = None,
        side: str | None = None,
        valid_only: bool = True,
        columns: Sequence[str] | None = None,
        shuffle: bool = False,
        seed: int = 0,
        batch_rows: int | None = None,
        transform: Callable[[dict[str, Any]], Any] | None = None,
        subjects: Sequence[str] | None = None,
        fields: Sequence[str] | None = None,
    ):
        super().__init__()
        ds = open_dataset(root)
        if (split is None) != (side is None):
            raise DatasetError("give both split and side ('train' or 'test'), or neither")
        if side is not None and side not in SIDES:
            raise DatasetError(f"side must be one of {SIDES}, found {side!r}")
        self.columns = tuple(columns) if columns is not None else DEFAULT_COLUMNS
        unknown = [c for c in self.columns if c not in CROPS_SCHEMA.names or c == "image"]
        if unknown:
            raise DatasetError(f"unknown label column(s) {unknown}; columns are {CROPS_SCHEMA.names}")
        if batch_rows is not None and batch_rows < 1:
            raise DatasetError(f"batch_rows must be positive, found {batch_rows}")
        self.root = ds.root
        self.valid_only = valid_only
        self.shuffle = shuffle
        self.seed = seed
        self.batch_rows = batch_rows
        self.transform = transform
        self.epoch = 0
        self.take_uids: list[str] | None = None
        self._uid_set: pa.Array | None = None
        if split is not None:
            t = read_split(ds, split)
            self.take_uids = sorted(t.filter(pc.field("side") == side)["take_uid"].to_pylist())
            self._uid_set = pa.array(self.take_uids, pa.string())
        self._read_cols = sorted({*self.columns, "take_uid", "valid", "image"}, key=CROPS_SCHEMA.names.index)
        # (relative path, row group, rows); pruned by statistics so workers never open what they would drop
        self.units: list[tuple[str, int, int]] = []
        self._metadata: dict[str, pq.FileMetaData] = {}
        for rec in ds.file_records("crops", subjects=subjects, fields=fields):
            md = pq.read_metadata(ds.root / rec["path"])
            self._metadata[rec["path"]] = md
            names = [md.schema.column(i).path for i in range(md.num_columns)]
            uid_col, valid_col = names.index("take_uid"), names.index("valid")
            for i in range(md.num_row_groups):
                rg = md.row_group(i)
                if rg.num_rows == 0 or not self._may_hold(rg, uid_col, valid_col):
                    continue
                self.units.append((rec["path"], i, rg.num_rows))

    def _may_hold(self, rg: pq.RowGroupMetaData, uid_col: int, valid_col: int) -> bool:
        if self.valid_only:
            v = _stat(rg, valid_col)
            if v is not None and v[1] is False:
                return False
        if self.take_uids is not None:
            s = _stat(rg, uid_col)
            if s is not None:
                lo = bisect.bisect_left(self.take_uids, s[0])
                return lo < len(self.take_uids) and self.take_uids[lo] <= s[1]
        return True

    @property
    def max_rows(self) -> int:
        """Rows in the row groups the stream reads: an upper bound on the crops it yields per epoch."""
        return sum(n for _, _, n in self.units)

    def set_epoch(self, epoch: int) -> None:
        """Reshuffle for a new epoch (call it on the dataset before iterating, as with DistributedSampler)."""
        self.epoch = epoch

    def my_units(self) -> list[tuple[str, int, int]]:
        """The units this (rank, worker) reads this epoch."""
        rank, world = _rank_world()
        info = get_worker_info()
        wid, nworkers = (info.id, info.num_workers) if info is not None else (0, 1)
        order = np.arange(len(self.units))
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(len(self.units))
        return [self.units[i] for i in order[rank * nworkers + wid :: world * nworkers]]

    def _read(self, rel: str, group: int) -> pa.Table:
        pf = pq.ParquetFile(self.root / rel, metadata=self._metadata.get(rel))
        table = pf.read_row_group(group, columns=self._read_cols)
        mask = pc.is_valid(table["image"])
        if self.valid_only:
            mask = pc.and_(mask, table["valid"])
        if self._uid_set is not None:
            mask = pc.and_(mask, pc.is_in(table["take_uid"], value_set=self._uid_set))
        return table.filter(mask)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        info = get_worker_info()
        rng = np.random.default_rng(
            [self.seed, self.epoch, _rank_world()[0], info.id if info is not None else 0]
        )
        pending: list[dict[str, Any]] = []
        for rel, group, _ in self.my_units():
            table = self._read(rel, group)
            if table.num_rows == 0:
                continue
            if self.shuffle:
                table = table.take(pa.array(rng.permutation(table.num_rows)))
            jpegs = table["image"].combine_chunks().field("bytes").to_pylist()
            images = [simplejpeg.decode_jpeg(b, colorspace="RGB") for b in jpegs]
            labels = {c: _column_values(table[c]) for c in self.columns}
            if self.batch_rows is None:
                for i, img in enumerate(images):
                    sample = {"image": img, **{c: v[i] for c, v in labels.items()}}
                    yield self.transform(sample) if self.transform else sample
                continue
            pending.append({"image": images, **labels})
            while sum(len(p["image"]) for p in pending) >= self.batch_rows:
                batch, pending = _take_batch(pending, self.batch_rows)
                yield self.transform(batch) if self.transform else batch
        if self.batch_rows is not None and pending:
            batch, _ = _take_batch(pending, sum(len(p["image"]) for p in pending))
            yield self.transform(batch) if self.transform else batch


def _take_batch(pending: list[dict[str, Any]], n: int) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """First ``n`` rows of the pending chunks as one batch (images stacked), and what is left."""
    parts, rest, need = [], [], n
    for chunk in pending:
        k = len(chunk["image"])
        if need <= 0:
            rest.append(chunk)
        elif k <= need:
            parts.append(chunk)
            need -= k
        else:
            parts.append({c: v[:need] for c, v in chunk.items()})
            rest.append({c: v[need:] for c, v in chunk.items()})
            need = 0
    batch: dict[str, Any] = {"image": np.stack([img for p in parts for img in p["image"]])}
    for c in parts[0]:
        if c == "image":
            continue
        vals = [p[c] for p in parts]
        batch[c] = np.concatenate(vals) if isinstance(vals[0], np.ndarray) else [x for v in vals for x in v]
    return batch, rest
