"""Erase one subject from a dataset: crops, index rows, errors, split rows, derived caches, manifest, counts.

Order (under the writer lock): split files are rewritten without the subject; an audit entry is appended;
the manifest without the subject's sessions is committed; then the subject's files and directories are
deleted and ``cache/`` (derived data only) is wiped. A crash after the commit leaves only unreferenced
files, which rerunning ``erase`` (or any build) removes, and which ``verify`` names until then.

The audit entry keeps no personal data and not the pseudonym: time, counts, and an HMAC-SHA256 of the
pseudonym under the dataset's own random key (``info.json: audit_key``). That keyed hash lets ``build``
refuse to bring the subject back from a work dir that still holds them, and lets an auditor holding the
pseudonym confirm the erasure; without the pseudonym it says nothing about who was erased.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from dataset.errors import DatasetError
from dataset.layout import AUDIT_FILE, CACHE_DIR, SPLIT_SCHEMA, TABLES, check_name, toolkit_version
from dataset.reader import CiskitDataset, open_dataset
from dataset.splits import SIDES, check_leakage
from dataset.store import (
    collect_garbage,
    commit,
    prune_empty_dirs,
    remove_files,
    sha256_file,
    subject_hash,
    utc_now,
    writer_lock,
)
from protocols import atomic_path, write_text_atomic

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ErasureReport:
    """What erasing one subject removed."""

    sessions: int
    crop_rows: int
    take_rows: int
    error_rows: int
    split_rows: int
    files_removed: int
    audit_entry: dict[str, Any]

    def lines(self) -> list[str]:
        return [
            f"erased 1 subject: {self.sessions} session(s), {self.crop_rows} crop rows, {self.take_rows} take "
            f"rows, {self.error_rows} error rows, {self.split_rows} split rows, {self.files_removed} files",
            f"audit entry appended to {AUDIT_FILE} (keyed hash only, no pseudonym)",
        ]


def _rewrite_split(root: Path, rec: dict[str, Any], subject: str, scheme: str) -> tuple[dict[str, Any], int]:
    path = root / rec["path"]
    table = pq.read_table(path, schema=SPLIT_SCHEMA)
    keep = table.filter(pc.field("subject") != subject)
    removed = table.num_rows - keep.num_rows
    if removed:
        check_leakage(keep, scheme, rec["path"])
        with atomic_path(path) as tmp:
            pq.write_table(keep, tmp, compression="zstd")
    new = dict(rec, rows=keep.num_rows, bytes=path.stat().st_size, sha256=sha256_file(path))
    new["row_groups"] = pq.ParquetFile(path).metadata.num_row_groups
    return new, removed


def _split_counts(table: pa.Table, takes_by_uid: dict[str, tuple[int, int]]) -> dict[str, dict[str, int]]:
    out = {}
    for side in SIDES:
        uids = table.filter(pc.field("side") == side)["take_uid"].to_pylist()
        out[side] = {
            "takes": len(uids),
            "crops": sum(takes_by_uid.get(u, (0, 0))[0] for u in uids),
            "valid": sum(takes_by_uid.get(u, (0, 0))[1] for u in uids),
        }
    return out


def _remove_dirs(root: Path, dirs: list[Path]) -> int:
    n = 0
    for d in dirs:
        if d.exists():
            n += sum(1 for p in d.rglob("*") if p.is_file())
            shutil.rmtree(d)
            prune_empty_dirs(root, d.parent)
    return n


def erase_subject(root: str | Path, subject: str) -> ErasureReport:
    """Remove every trace of ``subject`` from the dataset at ``root`` and log the erasure."""
    root = Path(root)
    check_name(subject, "subject")
    with writer_lock(root):
        ds = open_dataset(root)
        manifest, info = ds.manifest, ds.info
        leftovers = [p for t in TABLES for p in (root / t).glob(subject)]
        sessions = {sid: r for sid, r in manifest["sessions"].items() if r.get("subject") == subject}
        if not sessions and not leftovers:
            raise DatasetError(f"{root}: no subject {subject!r} in the dataset (subjects: {ds.subjects})")
        removed_files = collect_garbage(root, manifest)
        if not sessions:  # an interrupted erasure, committed and logged: finish deleting its files
            removed_files += _remove_dirs(root, leftovers)
            log.info("finished an interrupted erasure in %s: %d files removed", root, removed_files)
            return ErasureReport(0, 0, 0, 0, 0, removed_files, {})
        crop_rows = sum(int(r["counts"]["crops"]) for r in sessions.values())
        take_rows = sum(int(r["counts"]["takes"]) for r in sessions.values())
        error_rows = sum(int(r["counts"]["errors"]) for r in sessions.values())

        # splits first: their new files are the only ones rewritten in place (atomically)
        split_rows = 0
        for name, rec in list(manifest["splits"].items()):
            params = info.get("splits", {}).get(name, {})
            new_rec, n = _rewrite_split(root, rec, subject, params.get("scheme", "protocol"))
            manifest["splits"][name] = new_rec
            split_rows += n
            if n and params:
                if subject in params.get("test_subject_ids", []):
                    params["test_subject_ids"] = [s for s in params["test_subject_ids"] if s != subject]
                params["rows_erased"] = int(params.get("rows_erased", 0)) + n
        dead = [f["path"] for r in sessions.values() for f in r["files"].values()]
        for sid in sessions:
            del manifest["sessions"][sid]
        if manifest["splits"]:
            takes = CiskitDataset(root, info, manifest).takes(["take_uid", "crop_rows", "valid_rows"])
            by_uid = {
                u: (int(c), int(v))
                for u, c, v in zip(
                    takes["take_uid"].to_pylist(),
                    takes["crop_rows"].to_pylist(),
                    takes["valid_rows"].to_pylist(),
                )
            }
            for name, rec in manifest["splits"].items():
                if name in info.get("splits", {}):
                    table = pq.read_table(root / rec["path"], schema=SPLIT_SCHEMA)
                    counts = _split_counts(table, by_uid)
                    info["splits"][name]["counts"] = counts
                    for side, c in counts.items():
                        if c["takes"] == 0:
                            log.warning(
                                "split %s has no %s takes left after the erasure: make it again", name, side
                            )

        entry = {
            "time_utc": utc_now(),
            "action": "erase",
            "subject_hmac": subject_hash(info["audit_key"], subject),
            "sessions": len(sessions),
            "crop_rows": crop_rows,
            "take_rows": take_rows,
            "error_rows": error_rows,
            "split_rows": split_rows,
            "files": len(dead),
            "toolkit_version": toolkit_version(),
        }
        audit = root / AUDIT_FILE
        old = audit.read_text(encoding="utf-8") if audit.is_file() else ""
        write_text_atomic(audit, old + json.dumps(entry, sort_keys=True) + "\n")
        commit(root, manifest, info)

        removed_files += remove_files(root, dead)
        removed_files += _remove_dirs(root, leftovers)
        if (root / CACHE_DIR).exists():
            shutil.rmtree(root / CACHE_DIR)
    log.info("erased a subject from %s: %d sessions, %d crop rows", root, len(sessions), crop_rows)
    return ErasureReport(len(sessions), crop_rows, take_rows, error_rows, split_rows, removed_files, entry)
