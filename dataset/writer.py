"""Build a dataset from a work dir: one pure function per session, committed one session at a time.

A session is one subject in one field, so it maps onto one partition directory. ``build_session`` reads
the session's takes, crops and labels, joins crops to labels on (take_id, frame_index, eye), and writes
three files under names no live file has (the build's generation number is in them): the crops, the takes
index and the errors. The parent then commits them into the manifest and deletes the session's previous
files. A session whose inputs are unchanged (same names, sizes, modification times) is not rewritten, so
adding a session rewrites nothing else and a rerun after a crash resumes where it stopped.

One bad take fails that take (its status and an error row say why), not its session; one bad session fails
that session, not the build.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from capture.records import CROP_SCHEMA
from dataset import sources
from dataset.errors import DatasetError
from dataset.layout import (
    CROPS_SCHEMA,
    ERRORS_SCHEMA,
    IMAGE_TYPE,
    LAYOUT_VERSION,
    ROW_GROUP_ROWS,
    SORT_KEYS,
    TAKES_SCHEMA,
    UNKNOWN_SUBJECT,
    check_name,
    data_path,
)
from dataset.store import sha256_file, subject_hash, utc_now, writer_options
from labeling import LABEL_SCHEMA
from protocols import Protocol, atomic_path

log = logging.getLogger(__name__)

_TAKE_ORDER = [(k, "ascending") for k in SORT_KEYS[:6]]
_ROW_ORDER = [("frame_index", "ascending"), ("eye", "ascending")]


@dataclass(frozen=True)
class SessionBuild:
    """What building one session produced: its manifest record, or why it was refused."""

    session_id: str
    record: dict[str, Any] | None
    refused: str | None = None


@dataclass(frozen=True)
class BuildReport:
    """Summary of one ``build_dataset`` run."""

    root: Path
    built: tuple[str, ...]
    skipped: tuple[str, ...]
    refused: tuple[str, ...]
    failed: tuple[tuple[str, str], ...]
    rows_written: int
    bytes_written: int
    seconds: float
    counts: dict[str, Any] = field(default_factory=dict)

    @property
    def rows_per_s(self) -> float:
        return self.rows_written / self.seconds if self.seconds > 0 else 0.0


def protocol_info(proto: Protocol) -> dict[str, Any]:
    """What the dataset keeps of its protocol: identity, grid, poses, and each field's geometry."""
    return {
        "name": proto.name,
        "version": proto.version,
        "ref": proto.ref,
        "sha256": proto.sha256,
        "grid": {"rows": proto.grid.rows, "cols": proto.grid.cols},
        "poses": {"yaw_deg": list(proto.poses.yaw_deg), "pitch_deg": list(proto.poses.pitch_deg)},
        "positions": proto.positions.names(),
        "runs": {
            "position_pose_deg": list(proto.runs.position_pose_deg),
            "pose_region": list(proto.runs.pose_region),
        },
        "fields": {
            f.name: {
                "highlight": {
                    "kind": f.highlight.kind,
                    "width_m": f.highlight.width_m,
                    "height_m": f.highlight.height_m,
                    "centre_height_m": f.highlight.centre_height_m,
                },
                "region_side_m": f.region_side_m,
                "grid_near_m": f.grid_near_m,
                "indistinguishable_rows": list(f.indistinguishable_rows),
            }
            for f in proto.fields.values()
        },
    }


class _TakeProblem(Exception):
    def __init__(self, status: str, path: Path, message: str):
        super().__init__(message)
        self.status = status
        self.path = path


class _RowGroupWriter:
    """Writes crop rows in row groups of about ``target`` rows, cut where (region, pose) changes."""

    def __init__(self, writer: pq.ParquetWriter, target: int):
        self.writer = writer
        self.target = target
        self.buffer: list[pa.Table] = []
        self.rows = 0
        self.key: tuple[Any, ...] | None = None
        self.row_groups = 0

    def add(self, table: pa.Table, key: tuple[Any, ...]) -> None:
        # a row group that ends where a (region, pose) slice ends is skipped whole by queries of other slices
        if self.rows and key != self.key and self.rows >= self.target // 2:
            self._flush(self.rows)
        self.key = key
        self.buffer.append(table)
        self.rows += table.num_rows
        while self.rows >= self.target:
            self._flush(self.target)

    def _flush(self, n: int) -> None:
        data = pa.concat_tables(self.buffer)
        self.writer.write_table(data.slice(0, n), row_group_size=n)
        self.row_groups += 1
        rest = data.slice(n)
        self.buffer = [rest] if rest.num_rows else []
        self.rows = rest.num_rows

    def close(self) -> None:
        if self.rows:
            self._flush(self.rows)


def _take_crops(work_dir: Path, session_id: str, take: dict[str, Any]) -> pa.Table:
    """The take's crop rows in CROPS_SCHEMA, or _TakeProblem."""
    tid = take["take_id"]
    cpath = sources.crops_path(work_dir, session_id, tid)
    lpath = sources.labels_path(work_dir, session_id, tid)
    try:
        crops = sources.read_take_crops(work_dir, session_id, tid)
    except DatasetError as exc:
        raise _TakeProblem("unreadable", cpath, str(exc)) from exc
    try:
        labels = sources.read_take_labels(work_dir, session_id, tid)
    except DatasetError as exc:
        raise _TakeProblem("unreadable", lpath, str(exc)) from exc
    if labels is None:
        raise _TakeProblem("unlabelled", lpath, f"{lpath}: missing; run `ciskit label` on the work dir")
    crops = crops.take(pc.sort_indices(crops, sort_keys=_ROW_ORDER))
    labels = labels.take(pc.sort_indices(labels, sort_keys=_ROW_ORDER))
    if crops.num_rows != labels.num_rows:
        raise _TakeProblem(
            "label_mismatch", lpath, f"{lpath}: {labels.num_rows} label rows for {crops.num_rows} crops"
        )
    for col in ("take_id", "frame_index", "eye"):
        if not crops[col].combine_chunks().equals(labels[col].combine_chunks()):
            raise _TakeProblem("label_mismatch", lpath, f"{lpath}: its {col} column does not match {cpath}")
    if (pc.count_distinct(crops["take_id"]).as_py() or 0) > 1 or (
        crops.num_rows and crops["take_id"][0].as_py() != tid
    ):
        raise _TakeProblem("label_mismatch", cpath, f"{cpath}: holds rows of another take than {tid}")
    fi = crops["frame_index"].to_numpy()
    eye = np.asarray(crops["eye"].to_pylist(), dtype=object)
    if len(fi) > 1 and np.any((fi[1:] == fi[:-1]) & (eye[1:] == eye[:-1])):
        raise _TakeProblem("label_mismatch", cpath, f"{cpath}: a (frame_index, eye) key appears twice")

    n = crops.num_rows
    cols: dict[str, Any] = {"take_uid": pa.repeat(pa.scalar(f"{session_id}/{tid}"), n)}
    for f in LABEL_SCHEMA:
        cols[f.name] = labels[f.name]
    for f in CROP_SCHEMA:
        if f.name != "crop_jpeg" and f.name not in cols:
            cols[f.name] = crops[f.name]
    jpeg = crops["crop_jpeg"].combine_chunks()
    frame = pc.utf8_lpad(pc.cast(crops["frame_index"].combine_chunks(), pa.string()), 6, "0")
    name = pc.binary_join_element_wise(
        f"{session_id}/{tid}/", frame, "-", crops["eye"].combine_chunks(), ".jpg", ""
    )
    cols["image"] = pa.StructArray.from_arrays([jpeg, name], fields=list(IMAGE_TYPE), mask=pc.is_null(jpeg))
    return pa.table([cols[c] for c in CROPS_SCHEMA.names], schema=CROPS_SCHEMA)


def _file_record(root: Path, rel: str, rows: int, row_groups: int) -> dict[str, Any]:
    path = root / rel
    return {
        "path": rel,
        "rows": rows,
        "row_groups": row_groups,
        "bytes": path.stat().st_size,
        "sha256": sha256_file(path),
    }


def _write_small(root: Path, rel: str, table: pa.Table) -> dict[str, Any]:
    with atomic_path(root / rel) as tmp:
        pq.write_table(table, tmp, compression="zstd")
    return _file_record(root, rel, table.num_rows, pq.ParquetFile(root / rel).metadata.num_row_groups)


def _error_rows(
    errors: list[dict[str, Any]], session_id: str, subject: str | None, fld: str | None
) -> pa.Table:
    for e in errors:
        e.update(session_id=session_id, subject=subject, field=fld)
    return pa.Table.from_pylist(errors, schema=ERRORS_SCHEMA)


def build_session(
    work_dir: str | Path,
    root: str | Path,
    session_id: str,
    generation: int,
    row_group_rows: int = ROW_GROUP_ROWS,
    erased: frozenset[str] = frozenset(),
    audit_key: str = "",
    fingerprint: str = "",
) -> SessionBuild:
    """Write one session's crops, takes and errors files under new names; return its manifest record."""
    work_dir, root = Path(work_dir), Path(root)
    check_name(session_id, "session id")
    takes = sources.read_session_takes(work_dir, session_id)
    ingest_errors = sources.read_session_errors(work_dir, session_id)
    errors = [dict(r, source="ingest") for r in ingest_errors.to_pylist()]
    subjects = set(takes["subject"].to_pylist())
    fields = set(takes["field"].to_pylist())
    protocols_seen = set(takes["protocol"].to_pylist())
    if len(subjects) > 1 or len(fields) > 1 or len(protocols_seen) > 1:
        raise DatasetError(
            f"{work_dir / sources.INGEST_TAKES / session_id}: one session must be one subject, field and "
            f"protocol; found subjects {sorted(subjects)}, fields {sorted(fields)}, protocols {sorted(protocols_seen)}"
        )
    record: dict[str, Any] = {
        "session_id": session_id,
        "generation": generation,
        "fingerprint": fingerprint,
        "built_utc": utc_now(),
        "row_group_rows": row_group_rows,
        "layout_version": LAYOUT_VERSION,
    }
    if not subjects:  # the whole session failed in ingest: keep its errors, nothing else is known
        rel = data_path("errors", UNKNOWN_SUBJECT, UNKNOWN_SUBJECT, session_id, generation)
        files = {"errors": _write_small(root, rel, _error_rows(errors, session_id, None, None))}
        counts = {"takes": 0, "takes_included": 0, "crops": 0, "images": 0, "valid": 0, "errors": len(errors)}
        record.update(subject=None, field=None, protocol=None, files=files, counts=counts)
        return SessionBuild(session_id, record)

    subject, fld, proto_ref = subjects.pop(), fields.pop(), protocols_seen.pop()
    check_name(subject, "subject")
    check_name(fld, "field")
    if audit_key and subject_hash(audit_key, subject) in erased:
        return SessionBuild(session_id, None, refused=f"subject of session {session_id} was erased")

    takes = takes.take(pc.sort_indices(takes, sort_keys=_TAKE_ORDER))
    crops_rel = data_path("crops", subject, fld, session_id, generation)
    index_rows: list[dict[str, Any]] = []
    n_crops = n_images = n_valid = 0
    with atomic_path(root / crops_rel) as tmp:
        pw = pq.ParquetWriter(
            tmp,
            CROPS_SCHEMA,
            sorting_columns=pq.SortingColumn.from_ordering(
                CROPS_SCHEMA, [(k, "ascending") for k in SORT_KEYS]
            ),
            **writer_options(),
        )
        rg = _RowGroupWriter(pw, row_group_rows)
        try:
            for take in takes.to_pylist():
                row = dict(
                    take, take_uid=f"{session_id}/{take['take_id']}", dataset_error=None, crops_file=None
                )
                row.update(
                    video_id=(take["video_sha256"] or "")[:16], crop_rows=0, image_rows=0, valid_rows=0
                )
                if take["status"] != "ok":
                    row.update(dataset_status="ingest_failed", dataset_error=take["error"])
                    index_rows.append(row)
                    continue
                try:
                    table = _take_crops(work_dir, session_id, take)
                except _TakeProblem as p:
                    log.warning("take %s/%s left out: %s", session_id, take["take_id"], p)
                    row.update(dataset_status=p.status, dataset_error=str(p))
                    errors.append(
                        {
                            "session": session_id,
                            "take_id": take["take_id"],
                            "stage": "dataset",
                            "path": str(p.path),
                            "reason": p.status,
                            "message": str(p),
                            "fatal": True,
                            "time_utc": utc_now(),
                            "source": "dataset",
                        }
                    )
                    index_rows.append(row)
                    continue
                key = tuple(take[k] for k in SORT_KEYS[:4])
                rg.add(table, key)
                images = table.num_rows - table["image"].null_count
                valid = int(pc.sum(table["valid"]).as_py() or 0)
                if table.num_rows:
                    row["video_id"] = table["video_id"][0].as_py()
                row.update(
                    dataset_status="included",
                    crop_rows=table.num_rows,
                    image_rows=images,
                    valid_rows=valid,
                    crops_file=crops_rel,
                )
                n_crops += table.num_rows
                n_images += images
                n_valid += valid
                index_rows.append(row)
            rg.close()
        finally:
            pw.close()
    files = {"crops": _file_record(root, crops_rel, n_crops, rg.row_groups)}
    index = pa.Table.from_pylist(index_rows, schema=TAKES_SCHEMA)
    files["takes"] = _write_small(root, data_path("takes", subject, fld, session_id, generation), index)
    err_table = _error_rows(errors, session_id, subject, fld)
    files["errors"] = _write_small(root, data_path("errors", subject, fld, session_id, generation), err_table)
    included = sum(1 for r in index_rows if r["dataset_status"] == "included")
    record.update(
        subject=subject,
        field=fld,
        protocol=proto_ref,
        files=files,
        counts={
            "takes": len(index_rows),
            "takes_included": included,
            "crops": n_crops,
            "images": n_images,
            "valid": n_valid,
            "errors": len(errors),
        },
    )
    return SessionBuild(session_id, record)
