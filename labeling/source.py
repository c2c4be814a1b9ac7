"""The one place labelling reads ingest's output: capture's public work-dir readers.

Everything labelling knows about ``WORK_DIR/ingest/`` goes through here, so capture can change its layout
without labelling noticing; their errors become :class:`labeling.LabelingError` naming the file.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa

import capture
from labeling import LabelingError


def _errors() -> tuple[type[BaseException], ...]:
    return (capture.CaptureError, OSError, pa.ArrowInvalid, KeyError)


def read_takes(work_dir: Path) -> pa.Table:
    """Every take row ingest wrote (TAKE_SCHEMA), ok and failed."""
    try:
        return capture.read_takes(work_dir)
    except _errors() as exc:
        raise LabelingError(f"{work_dir}: cannot read ingest's take rows: {exc}") from exc


def read_errors(work_dir: Path) -> pa.Table:
    """Every error row ingest wrote (ERROR_SCHEMA)."""
    try:
        return capture.read_errors(work_dir)
    except _errors() as exc:
        raise LabelingError(f"{work_dir}: cannot read ingest's error rows: {exc}") from exc


def crop_shards(work_dir: Path) -> list[tuple[str, str, Path]]:
    """(session_id, take_id, path) of the crop shard of every ingested ok take."""
    return [(s, t, Path(p)) for s, t, p in capture.crop_shards(work_dir)]


def read_crops(path: Path, columns: list[str] | None = None) -> pa.Table:
    """One crop shard (CROP_SCHEMA), only ``columns`` where given (leave out crop_jpeg to stay fast)."""
    try:
        return capture.read_crops(path, columns=columns)
    except _errors() as exc:
        raise LabelingError(f"{path}: cannot read crops: {exc}") from exc
