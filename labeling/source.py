"""The one place labelling reads ingest's output (capture's work-dir layout).

Capture's public face exports ``read_takes``, ``read_errors``, ``crop_shards`` and ``read_crops``; they are
used when present. Until they land, the same names are served here straight from the documented layout::

    WORK_DIR/ingest/takes/<session_id>/<take_id>.parquet    TAKE_SCHEMA, one row
    WORK_DIR/ingest/crops/<session_id>/<take_id>.parquet    CROP_SCHEMA, frame x eye
    WORK_DIR/ingest/errors/<session_id>/<name>.parquet      ERROR_SCHEMA

Files whose name starts with '.' or '_' are temporaries or manifests and are never read.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

import capture
from capture.records import CROP_SCHEMA, ERROR_SCHEMA, TAKE_SCHEMA


def _shards(folder: Path) -> list[tuple[str, str, Path]]:
    if not folder.is_dir():
        return []
    return [
        (s.name, f.stem, f)
        for s in sorted(folder.iterdir())
        if s.is_dir() and not s.name.startswith((".", "_"))
        for f in sorted(s.glob("*.parquet"))
        if not f.name.startswith((".", "_"))
    ]


def _concat(paths: list[Path], schema: pa.Schema) -> pa.Table:
    tables = [pq.read_table(p, schema=schema) for p in paths]
    return pa.concat_tables(tables) if tables else schema.empty_table()


def read_takes(work_dir: Path) -> pa.Table:
    """Every take row ingest wrote (TAKE_SCHEMA), ok and failed."""
    if hasattr(capture, "read_takes"):
        return capture.read_takes(work_dir)
    return _concat([p for _, _, p in _shards(Path(work_dir) / "ingest" / "takes")], TAKE_SCHEMA)


def read_errors(work_dir: Path) -> pa.Table:
    """Every error row ingest wrote (ERROR_SCHEMA)."""
    if hasattr(capture, "read_errors"):
        return capture.read_errors(work_dir)
    return _concat([p for _, _, p in _shards(Path(work_dir) / "ingest" / "errors")], ERROR_SCHEMA)


def crop_shards(work_dir: Path) -> list[tuple[str, str, Path]]:
    """(session_id, take_id, path) of every crop shard."""
    if hasattr(capture, "crop_shards"):
        return [(s, t, Path(p)) for s, t, p in capture.crop_shards(work_dir)]
    return _shards(Path(work_dir) / "ingest" / "crops")


def read_crops(path: Path, columns: list[str] | None = None) -> pa.Table:
    """One crop shard (CROP_SCHEMA), only ``columns`` where given (leave out crop_jpeg to stay fast)."""
    if hasattr(capture, "read_crops"):
        return capture.read_crops(path, columns=columns)
    return pq.read_table(path, columns=columns, schema=CROP_SCHEMA)
