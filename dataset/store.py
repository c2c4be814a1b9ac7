"""Committing changes to a dataset: the writer lock, the manifest as commit point, info.json, clean-up.

Every change (build, split, erase) writes its new files under new names first (temporary name, fsync,
rename: protocols.atomic), then replaces ``meta/manifest.json`` atomically: that rename is the commit.
Files the old manifest named and the new one does not are deleted only after it. A crash at any moment
leaves the last committed dataset whole; what it leaves behind are unreferenced files, which the next
change removes and which ``verify`` reports until then.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import hmac
import json
import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from dataset.errors import DatasetError
from dataset.layout import (
    AUDIT_FILE,
    CACHE_DIR,
    INFO_FILE,
    LAYOUT_NAME,
    LAYOUT_VERSION,
    LOCK_FILE,
    MANIFEST_FILE,
    PATH_TEMPLATES,
    ROW_GROUP_ROWS,
    SCHEMAS,
    SORT_KEYS,
    SPLITS_DIR,
    TABLES,
    schema_to_json,
    toolkit_version,
)
from protocols import write_text_atomic

log = logging.getLogger(__name__)

DATA_DIRS = (*TABLES, SPLITS_DIR)


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


@contextlib.contextmanager
def writer_lock(root: Path) -> Iterator[None]:
    """Exclusive right to change the dataset at ``root``; DatasetError when another process holds it."""
    path = Path(root) / LOCK_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            raise DatasetError(f"{root}: another ciskit process is changing this dataset") from exc
        yield
    finally:
        os.close(fd)


def new_info(protocol: dict[str, Any] | None, audit_key: str) -> dict[str, Any]:
    """info.json of a new, empty dataset."""
    return {
        "layout": LAYOUT_NAME,
        "layout_version": LAYOUT_VERSION,
        "toolkit_version": toolkit_version(),
        "created_utc": utc_now(),
        "updated_utc": utc_now(),
        "protocol": protocol,
        "path_templates": PATH_TEMPLATES,
        "partitioning": ["subject", "field"],
        "sort_order": list(SORT_KEYS),
        "row_group_rows": ROW_GROUP_ROWS,
        "image": {"column": "image", "format": "jpeg", "content": "eye crops only (never faces)"},
        "schemas": {name: schema_to_json(s) for name, s in SCHEMAS.items()},
        "counts": {},
        "splits": {},
        "audit_key": audit_key,
    }


def compute_counts(manifest: dict[str, Any]) -> dict[str, Any]:
    """Dataset counts summed from the manifest's session records."""
    keys = ("takes", "takes_included", "crops", "images", "valid", "errors")
    total = dict.fromkeys(keys, 0)
    by_field: dict[str, dict[str, int]] = {}
    subjects: set[str] = set()
    data_bytes = 0
    for rec in manifest["sessions"].values():
        c = rec["counts"]
        for k in keys:
            total[k] += int(c.get(k, 0))
        if rec.get("subject"):
            subjects.add(rec["subject"])
            f = by_field.setdefault(rec["field"], dict.fromkeys(keys, 0))
            for k in keys:
                f[k] += int(c.get(k, 0))
        data_bytes += sum(int(f["bytes"]) for f in rec["files"].values())
    return {
        "sessions": len(manifest["sessions"]),
        "subjects": len(subjects),
        **total,
        "bytes": data_bytes,
        "by_field": dict(sorted(by_field.items())),
    }


def commit(root: Path, manifest: dict[str, Any], info: dict[str, Any]) -> dict[str, Any]:
    """Atomically replace the manifest (the commit point), then info.json with counts derived from it.

    Returns the info as written.
    """
    root = Path(root)
    info = dict(info)
    info["counts"] = compute_counts(manifest)
    info["updated_utc"] = utc_now()
    info["toolkit_version"] = toolkit_version()
    write_text_atomic(root / MANIFEST_FILE, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    write_text_atomic(root / INFO_FILE, json.dumps(info, indent=2) + "\n")
    return info


def live_paths(manifest: dict[str, Any]) -> set[str]:
    out = {f["path"] for rec in manifest["sessions"].values() for f in rec["files"].values()}
    out |= {f["path"] for f in manifest["splits"].values()}
    return out


def stray_files(root: Path, manifest: dict[str, Any]) -> tuple[list[Path], list[Path]]:
    """(orphans, temporaries): visible data files the manifest does not name, and hidden leftovers."""
    root = Path(root)
    live = live_paths(manifest)
    orphans: list[Path] = []
    temps: list[Path] = []
    for d in DATA_DIRS:
        base = root / d
        if not base.is_dir():
            continue
        for p in sorted(base.rglob("*")):
            if not p.is_file():
                continue
            if p.name.startswith((".", "_")):
                temps.append(p)
            elif p.relative_to(root).as_posix() not in live:
                orphans.append(p)
    return orphans, temps


def remove_files(root: Path, paths: list[Path] | list[str]) -> int:
    """Delete files (relative to ``root`` or absolute) and the directories they leave empty."""
    root = Path(root)
    n = 0
    for p in paths:
        path = root / p
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
            n += 1
        prune_empty_dirs(root, path.parent)
    return n


def prune_empty_dirs(root: Path, folder: Path) -> None:
    """Remove ``folder`` and its parents while empty, up to (not including) the data directories."""
    root = Path(root).resolve()
    folder = Path(folder).resolve()
    stop = {root, *(root / d for d in DATA_DIRS), root / CACHE_DIR}
    while folder not in stop and root in folder.parents:
        try:
            folder.rmdir()
        except OSError:
            return
        folder = folder.parent


def collect_garbage(root: Path, manifest: dict[str, Any]) -> int:
    """Remove what an interrupted change left (call under :func:`writer_lock`); returns files removed."""
    orphans, temps = stray_files(root, manifest)
    for p in orphans:
        log.warning("removing %s: not in the manifest (left by an interrupted change)", p)
    return remove_files(root, [*orphans, *temps])


def _leaf_paths(schema: pa.Schema) -> list[str]:
    """Parquet column paths of a schema's leaves (``reasons.list.element``, ``image.bytes``)."""
    buf = pa.BufferOutputStream()
    pq.write_table(schema.empty_table(), buf)
    md = pq.ParquetFile(pa.BufferReader(buf.getvalue())).metadata
    return [md.schema.column(i).path for i in range(md.num_columns)]


def writer_options() -> dict[str, Any]:
    """ParquetWriter options for the crops table: JPEG bytes stored plain, no statistics or dictionary."""
    leaves = _leaf_paths(SCHEMAS["crops"])
    plain = [p for p in leaves if p != "image.bytes"]
    compression: dict[str, str] = dict.fromkeys(plain, "zstd")
    compression["image.bytes"] = "none"  # JPEG is compressed already: zstd saves ~10 % at 4-5x the time
    return {
        "compression": compression,
        "use_dictionary": plain,
        # min/max of JPEG bytes would copy two images per row group into the footer
        "write_statistics": plain,
        "data_page_size": 1 << 20,
    }


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 22):
            h.update(chunk)
    return h.hexdigest()


def subject_hash(audit_key: str, subject: str) -> str:
    """Keyed hash of a pseudonym: lets the audit log and the builder recognise an erased subject."""
    return hmac.new(bytes.fromhex(audit_key), subject.encode(), hashlib.sha256).hexdigest()


def erased_hashes(root: Path) -> frozenset[str]:
    """Keyed hashes of every subject erased from the dataset (from ``meta/audit.jsonl``)."""
    path = Path(root) / AUDIT_FILE
    if not path.is_file():
        return frozenset()
    out = set()
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
        except ValueError as exc:
            raise DatasetError(f"{path}:{i}: not a JSON line: {exc}") from exc
        if entry.get("action") == "erase" and entry.get("subject_hmac"):
            out.add(entry["subject_hmac"])
    return frozenset(out)
