"""The one place inspection reads other stages' outputs, through their public faces.

Ingest's take records and crops come from ``capture.read_takes``, ``crop_shards`` and ``read_crops``;
labels from labelling's ``read_labels`` and ``labels_path``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

import capture
from inspection.recording import InspectionError

log = logging.getLogger(__name__)


def is_work_dir(path: Path) -> bool:
    """A pipeline work dir: it has ingest's output folders."""
    return (path / "ingest" / "takes").is_dir() or (path / "ingest" / "crops").is_dir()


def read_takes(work_dir: Path) -> pa.Table:
    """Every take row ingest wrote (TAKE_SCHEMA)."""
    return capture.read_takes(work_dir)


def crop_shard(work_dir: Path, session_id: str, take_id: str) -> Path | None:
    """Path of one take's crop shard, or None when ingest wrote none."""
    for s, t, p in capture.crop_shards(work_dir):
        if s == session_id and t == take_id:
            return Path(p)
    return None


def read_take_crops(
    work_dir: Path, session_id: str, take_id: str, columns: list[str] | None = None
) -> pa.Table | None:
    """One take's crop rows (CROP_SCHEMA, or only ``columns``), or None when there are none."""
    path = crop_shard(work_dir, session_id, take_id)
    if path is None:
        return None
    try:
        return capture.read_crops(path, columns=columns)
    except (OSError, pa.ArrowInvalid) as exc:
        raise InspectionError(f"{path}: not a readable crop shard: {exc}") from exc


def read_take_labels(work_dir: Path, session_id: str, take_id: str) -> pa.Table | None:
    """One take's label rows (LABEL_SCHEMA), or None when labelling has not run on it."""
    from labeling import LABEL_SCHEMA, labels_path

    path = labels_path(work_dir, session_id, take_id)
    if not path.is_file():
        return None
    try:
        return pq.read_table(path, schema=LABEL_SCHEMA)
    except (OSError, pa.ArrowInvalid) as exc:
        raise InspectionError(f"{path}: not a readable label file: {exc}") from exc


def valid_share_by_region(
    work_dir: Path, field: str, session_id: str | None = None
) -> dict[tuple[int, int], float]:
    """Share of valid crops per region of ``field`` (one session's, or the whole work dir's)."""
    from labeling import read_labels

    table = read_labels(work_dir, columns=["session_id", "field", "region_row", "region_col", "valid"])
    if not table.num_rows:
        return {}
    mask = pc.equal(table.column("field"), field)
    if session_id is not None:
        mask = pc.and_(mask, pc.equal(table.column("session_id"), session_id))
    table = table.filter(mask)
    if not table.num_rows:
        return {}
    table = table.append_column("valid_f", pc.cast(table.column("valid"), pa.float64()))
    grouped = table.group_by(["region_row", "region_col"]).aggregate([("valid_f", "mean")])
    return {
        (int(r), int(c)): float(v)
        for r, c, v in zip(
            grouped.column("region_row").to_pylist(),
            grouped.column("region_col").to_pylist(),
            grouped.column("valid_f_mean").to_pylist(),
        )
    }


def take_rows(work_dir: Path, session_id: str | None = None) -> list[dict[str, Any]]:
    """Ingest's take rows as dicts, for one session or all."""
    table = read_takes(work_dir)
    if session_id is not None and table.num_rows:
        table = table.filter(pc.equal(table.column("session_id"), session_id))
    return table.to_pylist()


def find_session_dir(candidates: list[Path], session_id: str) -> Path | None:
    """The session folder of ``session_id`` among ``candidates`` (session folders or their parents)."""
    from capture.session import SESSION_FILE, SessionError, read_session_info

    for cand in candidates:
        if not cand.is_dir():
            continue
        dirs = [cand] if (cand / SESSION_FILE).is_file() else sorted(p for p in cand.iterdir() if p.is_dir())
        for d in dirs:
            if not (d / SESSION_FILE).is_file():
                continue
            try:
                if read_session_info(d).session_id == session_id:
                    return d
            except SessionError as exc:
                log.debug("skipping %s: %s", d, exc)
    return None
