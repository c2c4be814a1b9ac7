"""The label files on disk: layout, provenance metadata, and the public reader.

::

    WORK_DIR/labels/<session_id>/<take_id>.parquet    LABEL_SCHEMA, one row per crop of an ingested ok take
    WORK_DIR/labels/_manifest.json                     summary of the last ``ciskit label`` run

Each label file carries, in its Parquet schema metadata under ``ciskit.labels``, what made it: thresholds
(and their hash), the ingest fingerprint of its take, the protocol's hash. A rerun compares these to skip
takes whose labels are current.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from labeling import LabelingError
from labeling.schema import LABEL_SCHEMA

LABELS_DIR = "labels"
MANIFEST = "_manifest.json"
META_KEY = b"ciskit.labels"


def labels_root(work_dir: Path | str) -> Path:
    return Path(work_dir) / LABELS_DIR


def labels_path(work_dir: Path | str, session_id: str, take_id: str) -> Path:
    return labels_root(work_dir) / session_id / f"{take_id}.parquet"


def label_shards(work_dir: Path | str) -> list[tuple[str, str, Path]]:
    """(session_id, take_id, path) of every finished label file, sorted; temporaries are never listed."""
    root = labels_root(work_dir)
    if not root.is_dir():
        return []
    return [
        (s.name, f.stem, f)
        for s in sorted(root.iterdir())
        if s.is_dir() and not s.name.startswith((".", "_"))
        for f in sorted(s.glob("*.parquet"))
        if not f.name.startswith((".", "_"))
    ]


def read_provenance(path: Path) -> dict[str, Any] | None:
    """The ``ciskit.labels`` metadata of a label file, or None when it is unreadable or has none."""
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowInvalid):
        return None
    raw = meta.get(META_KEY)
    if raw is None:
        return None
    try:
        doc = json.loads(raw)
    except ValueError:
        return None
    return doc if isinstance(doc, dict) else None


def read_labels(work_dir: Path | str, columns: list[str] | None = None) -> pa.Table:
    """Every label row of a work dir (LABEL_SCHEMA, or only ``columns``), in (session, take) order.

    Join with capture's crops on (take_id, frame_index, eye).
    """
    if columns is not None:
        unknown = [c for c in columns if c not in LABEL_SCHEMA.names]
        if unknown:
            raise LabelingError(f"unknown label column(s) {unknown}; columns are {LABEL_SCHEMA.names}")
    schema = LABEL_SCHEMA if columns is None else pa.schema([LABEL_SCHEMA.field(c) for c in columns])
    tables = []
    for _, _, path in label_shards(work_dir):
        try:
            tables.append(pq.read_table(path, columns=columns, schema=LABEL_SCHEMA).select(schema.names))
        except (OSError, pa.ArrowInvalid) as exc:
            raise LabelingError(f"{path}: not a readable label file: {exc}") from exc
    if not tables:
        return schema.empty_table()
    return pa.concat_tables(tables).replace_schema_metadata(None)
