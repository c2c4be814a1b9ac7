"""The one place the dataset reads the work dir that ingest and labelling wrote.

::

    WORK_DIR/ingest/takes/<session_id>/<take_id>.parquet    TAKE_SCHEMA, one row (status ok | failed)
    WORK_DIR/ingest/crops/<session_id>/<take_id>.parquet    CROP_SCHEMA, frame x eye, with crop_jpeg
    WORK_DIR/ingest/errors/<session_id>/<take_id>.parquet   ERROR_SCHEMA rows of a take
    WORK_DIR/ingest/errors/<session_id>/_session.parquet    ERROR_SCHEMA rows of the session itself
    WORK_DIR/labels/<session_id>/<take_id>.parquet          LABEL_SCHEMA, same key (take_id, frame_index, eye)

Capture's public readers work on a whole work dir (``read_takes`` opens every take file), while a
dataset build goes session by session in worker processes, so this module reads the documented layout
one session at a time, checking every file against the producer's schema; labelling's ``labels_path`` names
the label files. Names starting with '.' or '_' are temporaries or manifests and are never read, except
ingest's ``_session.parquet`` errors.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

import labeling
from capture.records import CROP_SCHEMA, ERROR_SCHEMA, TAKE_SCHEMA
from dataset.errors import DatasetError
from labeling import LABEL_SCHEMA

INGEST_TAKES = "ingest/takes"
INGEST_CROPS = "ingest/crops"
INGEST_ERRORS = "ingest/errors"
LABELS = "labels"
SESSION_ERRORS = "_session.parquet"  # ingest's errors of the session itself: the one '_' file to read


def _visible(p: Path) -> bool:
    return not p.name.startswith((".", "_"))


def _session_dirs(folder: Path) -> list[Path]:
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_dir() and _visible(p))


def _shards(folder: Path, *, keep: tuple[str, ...] = ()) -> list[Path]:
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.glob("*.parquet") if _visible(p) or p.name in keep)


def check_work_dir(work_dir: Path) -> None:
    """DatasetError unless ``work_dir`` looks like an ingest work dir."""
    if not (Path(work_dir) / "ingest").is_dir():
        raise DatasetError(f"{work_dir}: not a work dir (no ingest/ folder); run `ciskit ingest` first")


def session_ids(work_dir: Path) -> list[str]:
    """Every session that ingest wrote takes or errors for, sorted."""
    names = {p.name for p in _session_dirs(Path(work_dir) / INGEST_TAKES)}
    names |= {p.name for p in _session_dirs(Path(work_dir) / INGEST_ERRORS)}
    return sorted(names)


def session_inputs(work_dir: Path, session_id: str) -> list[Path]:
    """Every input file of one session (takes, crops, errors, labels)."""
    w = Path(work_dir)
    return [
        *_shards(w / INGEST_TAKES / session_id),
        *_shards(w / INGEST_CROPS / session_id),
        *_shards(w / INGEST_ERRORS / session_id, keep=(SESSION_ERRORS,)),
        *_shards(w / LABELS / session_id),
    ]


def session_fingerprint(work_dir: Path, session_id: str) -> str:
    """A hash of the session's input files' names, sizes and modification times (make's rule of change)."""
    h = hashlib.sha256()
    w = Path(work_dir)
    for p in session_inputs(w, session_id):
        st = p.stat()
        h.update(f"{p.relative_to(w).as_posix()}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def _read(path: Path, schema: pa.Schema, what: str) -> pa.Table:
    try:
        # ParquetFile.read, single-threaded: half the cost of read_table on small per-take files
        table = pq.ParquetFile(path).read(use_threads=False)
    except (OSError, pa.ArrowException) as exc:
        raise DatasetError(f"{path}: unreadable {what} file: {exc}") from exc
    have = set(table.column_names)
    missing = [n for n in schema.names if n not in have]
    if missing:
        hint = (
            " (an older ciskit wrote it: run ciskit ingest again, which redoes such takes)"
            if what == "take"
            else ""
        )
        raise DatasetError(f"{path}: {what} file lacks columns {missing}{hint}")
    if table.column_names != schema.names:
        table = table.select(schema.names)
    if not table.schema.equals(schema, check_metadata=False):
        try:
            table = table.cast(schema)
        except (pa.ArrowException, ValueError) as exc:
            raise DatasetError(f"{path}: {what} columns do not match the {what} schema: {exc}") from exc
    for f in schema:
        if not f.nullable and table[f.name].null_count:
            raise DatasetError(f"{path}: column {f.name} has nulls but the {what} schema forbids them")
    return table


def read_session_takes(work_dir: Path, session_id: str) -> pa.Table:
    """The TAKE_SCHEMA rows of one session (one file per take)."""
    paths = _shards(Path(work_dir) / INGEST_TAKES / session_id)
    tables = [_read(p, TAKE_SCHEMA, "take") for p in paths]
    return pa.concat_tables(tables) if tables else TAKE_SCHEMA.empty_table()


def read_session_errors(work_dir: Path, session_id: str) -> pa.Table:
    """The ERROR_SCHEMA rows of one session."""
    paths = _shards(Path(work_dir) / INGEST_ERRORS / session_id, keep=(SESSION_ERRORS,))
    tables = [_read(p, ERROR_SCHEMA, "error") for p in paths]
    return pa.concat_tables(tables) if tables else ERROR_SCHEMA.empty_table()


def crops_path(work_dir: Path, session_id: str, take_id: str) -> Path:
    return Path(work_dir) / INGEST_CROPS / session_id / f"{take_id}.parquet"


def labels_path(work_dir: Path, session_id: str, take_id: str) -> Path:
    return Path(labeling.labels_path(work_dir, session_id, take_id))


def read_take_crops(work_dir: Path, session_id: str, take_id: str) -> pa.Table:
    """CROP_SCHEMA rows of one take; DatasetError naming the file when missing or unreadable."""
    path = crops_path(work_dir, session_id, take_id)
    if not path.is_file():
        raise DatasetError(f"{path}: missing crops file of an ok take")
    return _read(path, CROP_SCHEMA, "crop")


def read_take_labels(work_dir: Path, session_id: str, take_id: str) -> pa.Table | None:
    """LABEL_SCHEMA rows of one take, or None when the take is not labelled yet."""
    path = labels_path(work_dir, session_id, take_id)
    if not path.is_file():
        return None
    return _read(path, LABEL_SCHEMA, "label")
