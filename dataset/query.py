"""Slices of the crops by region, pose, position, subject, field and validity, with the bytes they read.

Subject and field pick files from the manifest; region and pose prune row groups by their statistics
(rows are sorted by region then pose inside each file, row groups are small). Bytes read are counted by
a filesystem wrapper around every read pyarrow makes, footers included: a measurement, not an estimate.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as pds

from dataset.errors import DatasetError
from dataset.iostats import counting_filesystem
from dataset.layout import CROPS_SCHEMA
from dataset.reader import CiskitDataset, open_dataset
from protocols import write_bytes_atomic, write_text_atomic

EXPORT_INDEX_COLUMNS = (
    "crop_id",
    "subject",
    "field",
    "session_id",
    "take_id",
    "video_id",
    "frame_index",
    "eye",
    "region_row",
    "region_col",
    "position",
    "yaw_deg",
    "pitch_deg",
    "position_x_m",
    "position_z_m",
    "height_m",
    "valid",
    "spot_area_px",
)


@dataclass(frozen=True)
class QueryResult:
    """The rows of a slice and what reading them cost."""

    table: pa.Table
    files_read: int
    files_total: int
    row_groups_read: int
    row_groups_total: int
    bytes_read: int  # measured: every byte pyarrow read, footers included (0 when not counted)
    bytes_total: int  # size of every crops file of the dataset
    seconds: float

    @property
    def rows(self) -> int:
        return self.table.num_rows

    @property
    def fraction_read(self) -> float:
        return self.bytes_read / self.bytes_total if self.bytes_total else 0.0

    def summary(self) -> str:
        t = self.table
        lines = [f"{t.num_rows} crops"]
        if "valid" in t.column_names:
            lines[0] += f", {int(pc.sum(t['valid']).as_py() or 0)} valid"
        if "take_uid" in t.column_names:
            lines[0] += f", {pc.count_distinct(t['take_uid']).as_py()} takes"
        if "subject" in t.column_names:
            lines[0] += f", {pc.count_distinct(t['subject']).as_py()} subjects"
        lines.append(
            f"read {self.files_read}/{self.files_total} files, {self.row_groups_read}/{self.row_groups_total} "
            f"row groups, {self.bytes_read:,} of {self.bytes_total:,} bytes ({100 * self.fraction_read:.2f} %) "
            f"in {self.seconds * 1000:.0f} ms"
        )
        return "\n".join(lines)


def _strings(value: str | Iterable[str] | None) -> list[str] | None:
    if value is None:
        return None
    return [value] if isinstance(value, str) else list(value)


def crop_filter(
    *,
    region: tuple[int, int] | None = None,
    yaw: float | None = None,
    pitch: float | None = None,
    position: str | Iterable[str] | None = None,
    kind: str | None = None,
    subject: str | Iterable[str] | None = None,
    field: str | Iterable[str] | None = None,
    valid: bool | None = None,
) -> pds.Expression | None:
    """The pyarrow expression for a slice; None when nothing is asked."""
    parts: list[pds.Expression] = []
    if region is not None:
        parts.append(pc.field("region_row") == pa.scalar(int(region[0]), pa.int16()))
        parts.append(pc.field("region_col") == pa.scalar(int(region[1]), pa.int16()))
    if yaw is not None:
        parts.append(pc.field("yaw_deg") == pa.scalar(float(yaw), pa.float32()))
    if pitch is not None:
        parts.append(pc.field("pitch_deg") == pa.scalar(float(pitch), pa.float32()))
    if kind is not None:
        parts.append(pc.field("kind") == kind)
    for name, val in (("position", position), ("subject", subject), ("field", field)):
        vals = _strings(val)
        if vals is not None:
            parts.append(pc.field(name).isin(vals))
    if valid is not None:
        parts.append(pc.field("valid") == valid)
    if not parts:
        return None
    expr = parts[0]
    for p in parts[1:]:
        expr = expr & p
    return expr


def query(
    dataset: CiskitDataset | str | Path,
    *,
    region: tuple[int, int] | None = None,
    yaw: float | None = None,
    pitch: float | None = None,
    position: str | Iterable[str] | None = None,
    kind: str | None = None,
    subject: str | Iterable[str] | None = None,
    field: str | Iterable[str] | None = None,
    valid: bool | None = None,
    columns: Sequence[str] | None = None,
    count_bytes: bool = True,
) -> QueryResult:
    """Read the crops of a slice (all columns unless ``columns``), counting the bytes read."""
    ds = dataset if isinstance(dataset, CiskitDataset) else open_dataset(dataset)
    if columns is not None:
        unknown = [c for c in columns if c not in CROPS_SCHEMA.names]
        if unknown:
            raise DatasetError(f"unknown crop column(s) {unknown}; columns are {CROPS_SCHEMA.names}")
    expr = crop_filter(
        region=region,
        yaw=yaw,
        pitch=pitch,
        position=position,
        kind=kind,
        subject=subject,
        field=field,
        valid=valid,
    )
    all_files = ds.file_records("crops")
    t0 = time.perf_counter()
    fs, handler = counting_filesystem() if count_bytes else (None, None)
    scan = ds.scan("crops", subjects=subject, fields=field, filesystem=fs)
    tables, files_read, groups_read = [], 0, 0
    for frag in scan.get_fragments():
        assert isinstance(frag, pds.ParquetFileFragment)
        part = frag.subset(expr) if expr is not None else frag  # footer only: statistics decide
        files_read += 1
        if expr is not None and not part.row_groups:
            continue
        groups_read += len(part.row_groups) if expr is not None else frag.metadata.num_row_groups
        tables.append(part.to_table(schema=scan.schema, columns=columns, filter=expr))
    if tables:
        table = pa.concat_tables(tables)
    else:
        table = pa.schema([CROPS_SCHEMA.field(c) for c in columns] if columns else CROPS_SCHEMA).empty_table()
    return QueryResult(
        table=table,
        files_read=files_read,
        files_total=len(all_files),
        row_groups_read=groups_read,
        row_groups_total=sum(int(f["row_groups"]) for f in all_files),
        bytes_read=handler.bytes_read if handler is not None else 0,
        bytes_total=sum(int(f["bytes"]) for f in all_files),
        seconds=time.perf_counter() - t0,
    )


def export_jpegs(table: pa.Table, out_dir: str | Path) -> int:
    """Write each row's crop as ``OUT_DIR/<session>/<take>/<frame>-<eye>.jpg`` and an ``index.csv`` of
    their labels; returns the number of images written (rows without an image are listed, not written)."""
    if "image" not in table.column_names:
        raise DatasetError("export needs the image column; query without `columns` or include 'image'")
    out = Path(out_dir)
    images = table["image"].to_pylist()
    cols = [c for c in EXPORT_INDEX_COLUMNS if c in table.column_names]
    values = {c: table[c].to_pylist() for c in cols}
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["file", *cols])
    n = 0
    for i, img in enumerate(images):
        rel = img["path"] if img else ""
        if rel and (Path(rel).is_absolute() or ".." in Path(rel).parts):
            raise DatasetError(f"image path {rel!r} of row {i} leaves the export folder")
        if img and img.get("bytes"):
            write_bytes_atomic(out / rel, img["bytes"])
            n += 1
        w.writerow([rel, *(values[c][i] for c in cols)])
    write_text_atomic(out / "index.csv", buf.getvalue())
    return n
