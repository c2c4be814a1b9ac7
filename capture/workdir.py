"""The ingest work-dir layout and its readers (what labelling and dataset read)::

    WORK_DIR/ingest/takes/<session_id>/<take_id>.parquet     one TAKE_SCHEMA row (status ok | failed)
    WORK_DIR/ingest/crops/<session_id>/<take_id>.parquet     CROP_SCHEMA rows of the take (ok takes only)
    WORK_DIR/ingest/errors/<session_id>/<take_id>.parquet    ERROR_SCHEMA rows of the take
    WORK_DIR/ingest/errors/<session_id>/_session.parquet     ERROR_SCHEMA rows of the session itself
    WORK_DIR/ingest/calibration/<session_id>/camera-*.yaml   intrinsics computed from ChArUco photos

Every file is written atomically (a '.'-prefixed temporary, fsync, rename) and the take row last, so a
take row means the take is finished; readers skip '.' and '_' files except the session error files.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq

from capture.records import CROP_SCHEMA, ERROR_SCHEMA, TAKE_SCHEMA, CaptureError

INGEST_DIR = "ingest"
SESSION_ERRORS = "_session"


def ingest_root(work_dir: Path | str) -> Path:
    return Path(work_dir) / INGEST_DIR


def take_path(work_dir: Path | str, session_id: str, take_id: str) -> Path:
    return ingest_root(work_dir) / "takes" / session_id / f"{take_id}.parquet"


def crops_path(work_dir: Path | str, session_id: str, take_id: str) -> Path:
    return ingest_root(work_dir) / "crops" / session_id / f"{take_id}.parquet"


def errors_path(work_dir: Path | str, session_id: str, take_id: str | None = None) -> Path:
    return ingest_root(work_dir) / "errors" / session_id / f"{take_id or SESSION_ERRORS}.parquet"


def calibration_dir(work_dir: Path | str, session_id: str) -> Path:
    return ingest_root(work_dir) / "calibration" / session_id


def _files(folder: Path, *, keep_session: bool = False) -> list[Path]:
    if not folder.is_dir():
        return []
    out = []
    for p in sorted(folder.glob("*/*.parquet")):
        if p.name.startswith(".") or (
            p.name.startswith("_") and not (keep_session and p.stem == SESSION_ERRORS)
        ):
            continue
        out.append(p)
    return out


def _read_all(files: list[Path], schema: pa.Schema) -> pa.Table:
    if not files:
        return schema.empty_table()
    return pads.dataset([str(f) for f in files], schema=schema, format="parquet").to_table()


def read_takes(work_dir: Path | str) -> pa.Table:
    """Every take row (TAKE_SCHEMA), ok and failed, sorted by session and take."""
    table = _read_all(_files(ingest_root(work_dir) / "takes"), TAKE_SCHEMA)
    return table.sort_by([("session_id", "ascending"), ("take_id", "ascending")])


def read_errors(work_dir: Path | str) -> pa.Table:
    """Every error row (ERROR_SCHEMA): take-level and session-level."""
    return _read_all(_files(ingest_root(work_dir) / "errors", keep_session=True), ERROR_SCHEMA)


def crop_shards(work_dir: Path | str) -> list[tuple[str, str, Path]]:
    """(session_id, take_id, crops file) of every ok take, sorted."""
    takes = read_takes(work_dir)
    out = []
    for sid, tid, status in zip(
        takes.column("session_id").to_pylist(),
        takes.column("take_id").to_pylist(),
        takes.column("status").to_pylist(),
    ):
        path = crops_path(work_dir, sid, tid)
        if status == "ok" and path.is_file():
            out.append((sid, tid, path))
    return out


def read_crops(
    path_or_work_dir: Path | str, take_id: str | None = None, columns: list[str] | None = None
) -> pa.Table:
    """Crop rows (CROP_SCHEMA, or ``columns`` of it) of one shard file, or of a work dir's ok takes.

    With a work dir, ``take_id`` (``"<take_id>"`` or ``"<session_id>/<take_id>"``) selects those takes;
    a bare take id matches it in every session (every subject records the same plan).
    """
    path = Path(path_or_work_dir)
    if path.is_file():
        return pq.read_table(path, columns=columns, schema=CROP_SCHEMA)
    if not path.is_dir():
        raise CaptureError(
            f"{path}: neither a crops file nor a work dir", reason="missing_file", path=str(path)
        )
    shards = crop_shards(path)
    if take_id is not None:
        sid, _, tid = take_id.rpartition("/")
        shards = [s for s in shards if s[1] == tid and (not sid or s[0] == sid)]
    schema = CROP_SCHEMA if columns is None else pa.schema([CROP_SCHEMA.field(c) for c in columns])
    if not shards:
        return schema.empty_table()
    return pads.dataset([str(s[2]) for s in shards], schema=CROP_SCHEMA, format="parquet").to_table(
        columns=columns
    )
