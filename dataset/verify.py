"""``verify``: is the dataset sound? Schemas, counts against the index, checksums, orphans, splits, erasures.

Every problem names the file it is about. Problems make the dataset unsound (the CLI exits 1); warnings
(leftover temporaries, takes added after a split was made) do not.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import simplejpeg

from dataset.errors import DatasetError
from dataset.layout import (
    INFO_FILE,
    MANIFEST_FILE,
    SCHEMAS,
    UNKNOWN_SUBJECT,
    read_info,
    read_manifest,
    schema_to_json,
)
from dataset.splits import check_leakage
from dataset.store import compute_counts, erased_hashes, sha256_file, stray_files, subject_hash


@dataclass(frozen=True)
class Problem:
    path: str
    problem: str

    def __str__(self) -> str:
        return f"{self.path}: {self.problem}"


@dataclass
class VerifyReport:
    """What ``verify`` found; ``ok`` is False when any problem was found."""

    root: Path
    problems: list[Problem] = field(default_factory=list)
    warnings: list[Problem] = field(default_factory=list)
    files_checked: int = 0
    rows_checked: int = 0
    bytes_hashed: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def bad_files(self) -> list[str]:
        return sorted({p.path for p in self.problems})

    def lines(self) -> list[str]:
        head = "sound" if self.ok else f"UNSOUND: {len(self.problems)} problem(s)"
        out = [
            f"{self.root}: {head}; {self.files_checked} files, {self.rows_checked} rows, "
            f"{self.bytes_hashed:,} bytes hashed"
        ]
        out += [f"  problem: {p}" for p in self.problems]
        out += [f"  warning: {w}" for w in self.warnings]
        return out


def _check_file(report: VerifyReport, root: Path, table: str, rec: dict[str, Any], checksums: bool) -> bool:
    rel = rec["path"]
    path = root / rel
    if not path.is_file():
        report.problems.append(Problem(rel, "missing (the manifest names it)"))
        return False
    report.files_checked += 1
    ok = True
    size = path.stat().st_size
    if size != rec["bytes"]:
        report.problems.append(Problem(rel, f"size {size} bytes, the manifest says {rec['bytes']}"))
        ok = False
    if checksums:
        digest = sha256_file(path)
        report.bytes_hashed += size
        if digest != rec["sha256"]:
            report.problems.append(Problem(rel, "sha256 differs from the manifest's: the file was changed"))
            ok = False
    try:
        pf = pq.ParquetFile(path)
        schema = pf.schema_arrow
    except (OSError, pa.ArrowException) as exc:
        report.problems.append(Problem(rel, f"not a readable Parquet file: {exc}"))
        return False
    if not schema.equals(SCHEMAS[table], check_metadata=False):
        report.problems.append(Problem(rel, f"schema is not the {table} schema of layout {SCHEMAS[table]}"))
        ok = False
    if pf.metadata.num_rows != rec["rows"]:
        report.problems.append(Problem(rel, f"{pf.metadata.num_rows} rows, the manifest says {rec['rows']}"))
        ok = False
    report.rows_checked += pf.metadata.num_rows
    return ok


def _read(report: VerifyReport, root: Path, rel: str, columns: list[str] | None = None) -> pa.Table | None:
    try:
        return pq.read_table(root / rel, columns=columns)
    except (OSError, pa.ArrowException) as exc:
        report.problems.append(Problem(rel, f"unreadable: {exc}"))
        return None


def _check_session(
    report: VerifyReport, root: Path, sid: str, rec: dict[str, Any], good: set[str], deep: bool
) -> None:
    files = rec["files"]
    subject, fld = rec.get("subject"), rec.get("field")
    for t, f in files.items():
        want = f"{subject or UNKNOWN_SUBJECT}/{fld or UNKNOWN_SUBJECT}/"
        if want not in f["path"] or not f["path"].startswith(f"{t}/"):
            report.problems.append(Problem(f["path"], f"not in the partition of session {sid} ({t}/{want})"))
    if subject is None:
        return
    takes_rel, crops_rel = files["takes"]["path"], files["crops"]["path"]
    if takes_rel not in good or crops_rel not in good:
        return
    takes = _read(report, root, takes_rel)
    crops = _read(report, root, crops_rel, ["take_uid", "subject", "field", "valid"])
    if takes is None or crops is None:
        return
    for name, tbl, path in (("takes", takes, takes_rel), ("crops", crops, crops_rel)):
        for col, expected in (("subject", subject), ("field", fld)):
            other = set(tbl[col].to_pylist()) - {expected}
            if other:
                report.problems.append(
                    Problem(path, f"{name} rows of {col} {sorted(other)} in the {expected} partition")
                )
    uids = takes["take_uid"].to_pylist()
    if len(set(uids)) != len(uids):
        report.problems.append(Problem(takes_rel, "a take_uid appears twice in the take index"))
    want_rows = dict(zip(uids, takes["crop_rows"].to_pylist()))
    want_valid = dict(zip(uids, takes["valid_rows"].to_pylist()))
    have_rows = Counter(crops["take_uid"].to_pylist())
    valid_uids = crops.filter(pc.field("valid"))["take_uid"].to_pylist()
    have_valid = Counter(valid_uids)
    strays = set(have_rows) - set(want_rows)
    if strays:
        report.problems.append(
            Problem(crops_rel, f"rows of {len(strays)} take(s) not in the index, e.g. {sorted(strays)[0]}")
        )
    for uid in want_rows:
        if have_rows.get(uid, 0) != want_rows[uid] or have_valid.get(uid, 0) != want_valid[uid]:
            report.problems.append(
                Problem(
                    crops_rel,
                    f"take {uid}: {have_rows.get(uid, 0)} rows ({have_valid.get(uid, 0)} valid), the index "
                    f"{takes_rel} says {want_rows[uid]} ({want_valid[uid]} valid)",
                )
            )
            break
    c = rec["counts"]
    if c["crops"] != crops.num_rows or c["takes"] != takes.num_rows or c["valid"] != len(valid_uids):
        report.problems.append(Problem(MANIFEST_FILE, f"session {sid}: counts {c} do not match its files"))
    if deep:
        _decode_all(report, root, crops_rel)


def _decode_all(report: VerifyReport, root: Path, rel: str) -> None:
    pf = pq.ParquetFile(root / rel)
    for i in range(pf.metadata.num_row_groups):
        for j, img in enumerate(pf.read_row_group(i, columns=["image"])["image"].to_pylist()):
            if not img or img["bytes"] is None:
                continue
            try:
                simplejpeg.decode_jpeg_header(img["bytes"])
                simplejpeg.decode_jpeg(img["bytes"])
            except (ValueError, RuntimeError) as exc:
                report.problems.append(Problem(rel, f"row group {i} row {j}: JPEG does not decode: {exc}"))
                return


def verify(root: str | Path, *, checksums: bool = True, deep: bool = False) -> VerifyReport:
    """Check the dataset at ``root``; ``deep`` also decodes every JPEG."""
    root = Path(root)
    report = VerifyReport(root)
    try:
        info = read_info(root)
        manifest = read_manifest(root)
    except DatasetError as exc:
        path = INFO_FILE if INFO_FILE in str(exc) else MANIFEST_FILE
        report.problems.append(Problem(path, str(exc)))
        return report
    current = {name: schema_to_json(s) for name, s in SCHEMAS.items()}
    if info.get("schemas") != current:
        report.problems.append(
            Problem(INFO_FILE, "schemas differ from this ciskit's layout: rebuild the dataset")
        )
    good: set[str] = set()
    for rec in manifest["sessions"].values():
        for t, f in rec["files"].items():
            if _check_file(report, root, t, f, checksums):
                good.add(f["path"])
    for sid, rec in sorted(manifest["sessions"].items()):
        _check_session(report, root, sid, rec, good, deep)
    counts = compute_counts(manifest)
    if info.get("counts") != counts:
        report.problems.append(
            Problem(INFO_FILE, "counts do not match the manifest (an interrupted change?)")
        )
    _check_splits(report, root, info, manifest, checksums)
    orphans, temps = stray_files(root, manifest)
    for p in orphans:
        report.problems.append(
            Problem(p.relative_to(root).as_posix(), "orphan: a data file the manifest does not name")
        )
    for p in temps:
        report.warnings.append(Problem(p.relative_to(root).as_posix(), "leftover temporary file"))
    _check_erasures(report, root, info, manifest)
    return report


def _check_splits(
    report: VerifyReport, root: Path, info: dict[str, Any], manifest: dict[str, Any], checksums: bool
) -> None:
    all_uids: set[str] = set()
    for rec in manifest["sessions"].values():
        if "takes" in rec["files"] and rec["files"]["takes"]["path"] and rec.get("subject"):
            t = _read(report, root, rec["files"]["takes"]["path"], ["take_uid", "dataset_status"])
            if t is not None:
                all_uids |= set(t.filter(pc.field("dataset_status") == "included")["take_uid"].to_pylist())
    for name, rec in sorted(manifest["splits"].items()):
        if name not in info.get("splits", {}):
            report.problems.append(Problem(INFO_FILE, f"split {name} has no parameters"))
        if not _check_file(report, root, "split", rec, checksums):
            continue
        table = _read(report, root, rec["path"])
        if table is None:
            continue
        try:
            check_leakage(table, info.get("splits", {}).get(name, {}).get("scheme", "protocol"), rec["path"])
        except DatasetError as exc:
            report.problems.append(Problem(rec["path"], str(exc)))
        for side in ("train", "test"):
            if table.filter(pc.field("side") == side).num_rows == 0:
                report.warnings.append(Problem(rec["path"], f"the {side} side is empty (after an erasure?)"))
        unknown = set(table["take_uid"].to_pylist()) - all_uids
        if unknown:
            report.problems.append(
                Problem(rec["path"], f"{len(unknown)} take(s) not in the dataset, e.g. {sorted(unknown)[0]}")
            )
        missing = all_uids - set(table["take_uid"].to_pylist())
        if missing and not info["splits"].get(name, {}).get("exclude_indistinguishable"):
            report.warnings.append(
                Problem(
                    rec["path"], f"{len(missing)} included take(s) are in no side (added after the split?)"
                )
            )
    for name in info.get("splits", {}):
        if name not in manifest["splits"]:
            report.problems.append(Problem(INFO_FILE, f"split {name} has parameters but no file"))


def _check_erasures(report: VerifyReport, root: Path, info: dict[str, Any], manifest: dict[str, Any]) -> None:
    try:
        erased = erased_hashes(root)
    except DatasetError as exc:
        report.problems.append(Problem("meta/audit.jsonl", str(exc)))
        return
    key = info.get("audit_key", "")
    for rec in manifest["sessions"].values():
        if rec.get("subject") and key and subject_hash(key, rec["subject"]) in erased:
            report.problems.append(
                Problem(MANIFEST_FILE, f"session {rec['session_id']} belongs to an erased subject")
            )
