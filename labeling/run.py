"""Label a work dir: one label file per ingested ok take, incremental and atomic.

The per-take function :func:`label_take` is pure (take row + crop shard + protocol + thresholds -> one file
written atomically), so a rerun after a crash, or with the same thresholds, gives the same files; takes
whose labels are current (same thresholds hash, same ingest fingerprint, same protocol) are skipped.
Crops are read without their JPEG bytes: re-applying thresholds touches only the measurement columns.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import multiprocessing
import struct
import time
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from labeling import LabelingError, source
from labeling.checks import mirror_evidence_of
from labeling.labels import CROP_KEY_COLUMNS, ProtocolCache, label_table
from labeling.schema import LABEL_SCHEMA_VERSION
from labeling.store import MANIFEST, META_KEY, label_shards, labels_path, labels_root, read_provenance
from labeling.validity import (
    SHARD_COLUMNS,
    Thresholds,
    score_crops,
    thresholds_from_protocol,
    with_take_measures,
)
from protocols import Protocol, atomic_path, write_text_atomic

log = logging.getLogger(__name__)

CROP_COLUMNS = list(dict.fromkeys([*CROP_KEY_COLUMNS, *SHARD_COLUMNS]))


@dataclass(frozen=True)
class LabelRunSummary:
    """What one run did; ``failed`` holds (take_id, message) for takes that could not be labelled."""

    work_dir: str
    takes_ok: int
    labelled: int
    skipped: int
    removed: int
    rows: int
    rows_valid: int
    seconds: float
    thresholds: dict[str, dict[str, float]] = field(default_factory=dict)  # protocol ref -> thresholds
    failed: list[tuple[str, str]] = field(default_factory=list)
    # session-level doubts about what ingest found (labeling.checks: selfies that look mirrored)
    warnings: list[str] = field(default_factory=list)

    @property
    def rows_per_s(self) -> float:
        return self.rows / self.seconds if self.seconds > 0 else float("nan")

    def lines(self) -> list[str]:
        share = f"{100 * self.rows_valid / self.rows:.2f} % valid" if self.rows else "no rows"
        out = [
            f"{self.work_dir}: {self.takes_ok} ok takes: {self.labelled} labelled, {self.skipped} current "
            f"(skipped), {len(self.failed)} failed, {self.removed} stale label files removed",
            f"  {self.rows} crops labelled in {self.seconds:.2f} s ({self.rows_per_s:,.0f} rows/s), {share}",
        ]
        out += [f"  FAILED {tid}: {msg}" for tid, msg in self.failed]
        out += [f"  WARNING {msg}" for msg in self.warnings]
        return out


def ingest_fingerprint(take: Mapping[str, Any], crop_path: Path) -> str:
    """sha256 of the take row and of the crop shard's size and Parquet footer.

    The footer holds every column chunk's offsets, sizes and statistics, so a rewritten shard changes it;
    reading it costs one small read instead of hashing megabytes of JPEG.
    """
    h = hashlib.sha256(json.dumps(dict(take), sort_keys=True, default=str).encode())
    size = crop_path.stat().st_size
    h.update(str(size).encode())
    with open(crop_path, "rb") as fh:
        if size < 12:
            raise LabelingError(f"{crop_path}: {size} bytes is not a Parquet file")
        fh.seek(size - 8)
        tail = fh.read(8)
        (footer_len,) = struct.unpack("<I", tail[:4])
        if tail[4:] != b"PAR1" or footer_len > size - 12:
            raise LabelingError(f"{crop_path}: not a Parquet file (no footer)")
        fh.seek(size - 8 - footer_len)
        h.update(fh.read(footer_len))
    return h.hexdigest()


def label_take(
    work_dir: Path,
    take: Mapping[str, Any],
    crop_path: Path,
    protocol: Protocol,
    thresholds: Thresholds,
    provenance: Mapping[str, Any],
) -> tuple[Path, int, int]:
    """Label one take: read its crop measurements, score them, write its label file atomically.

    Returns (path, rows, valid rows).
    """
    crops = with_take_measures(source.read_crops(crop_path, columns=CROP_COLUMNS), thresholds)
    validity = score_crops(crops, thresholds, phone_pose_ok=bool(take["phone_pose_ok"]))
    table = label_table(take, protocol, crops, validity, thresholds.sha256)
    meta = {META_KEY: json.dumps(dict(provenance), sort_keys=True).encode()}
    table = table.replace_schema_metadata(meta)
    out = labels_path(work_dir, str(take["session_id"]), str(take["take_id"]))
    with atomic_path(out) as tmp:
        pq.write_table(table, tmp, row_group_size=64 * 1024)
    return out, table.num_rows, int(validity.valid.sum())


def _label_job_safe(job: tuple[Any, ...]) -> tuple[int, int, str | None]:
    """One :func:`label_take` call (also in a worker process): (rows, valid rows, error or None)."""
    try:
        _, n, nv = label_take(*job)
    except (LabelingError, OSError, pa.ArrowInvalid) as exc:
        return 0, 0, str(exc)
    return n, nv, None


def label_work_dir(
    work_dir: Path | str,
    protocol: Protocol | None = None,
    overrides: Mapping[str, float] | None = None,
    *,
    force: bool = False,
    progress: bool = False,
    workers: int = 1,
) -> LabelRunSummary:
    """Label every ingested ok take of ``work_dir``; skip current ones unless ``force``.

    ``protocol``: use this one for every take instead of the one named in each take row. ``overrides``:
    threshold values replacing the protocol's. ``workers`` > 1 labels takes in that many processes. A
    take that fails is reported in the summary (its old labels are removed) and the run goes on; label
    files of takes that are no longer ingested ok are removed.
    """
    work = Path(work_dir)
    if not (work / "ingest").is_dir():
        raise LabelingError(f"{work}: not a work dir (no ingest/ folder); run `ciskit ingest` first")
    if workers < 1:
        raise LabelingError(f"workers must be at least 1, found {workers}")
    t0 = time.perf_counter()
    takes = source.read_takes(work)
    shards = {(s, t): p for s, t, p in source.crop_shards(work)}
    protocols = ProtocolCache(protocol)
    thresholds_by_ref: dict[str, Thresholds] = {}
    ok_rows = [r for r in takes.to_pylist() if r["status"] == "ok"]
    skipped = rows = rows_valid = 0
    failed: list[tuple[str, str]] = []
    keep: set[tuple[str, str]] = set()
    jobs: list[tuple[tuple[str, str], tuple[Any, ...]]] = []

    def fail(key: tuple[str, str], exc: BaseException) -> None:
        log.error("labelling take %s/%s failed: %s", *key, exc)
        failed.append((key[1], str(exc)))
        with contextlib.suppress(FileNotFoundError):
            labels_path(work, *key).unlink()  # labels of an older ingest must not pass for current

    for take in ok_rows:
        key = (str(take["session_id"]), str(take["take_id"]))
        keep.add(key)
        try:
            proto = protocols.for_take(take)
            if proto.ref not in thresholds_by_ref:
                thresholds_by_ref[proto.ref] = thresholds_from_protocol(proto, overrides)
            thr = thresholds_by_ref[proto.ref]
            crop_path = shards.get(key)
            if crop_path is None:
                raise LabelingError("ingested ok but it has no crop shard")
            prov = {
                "label_schema_version": LABEL_SCHEMA_VERSION,
                "thresholds_sha256": thr.sha256,
                "thresholds": dict(thr.values),
                "ingest_sha256": ingest_fingerprint(take, crop_path),
                "protocol": proto.ref,
                "protocol_sha256": proto.sha256,
            }
        except (LabelingError, OSError) as exc:
            fail(key, exc)
            continue
        out = labels_path(work, *key)
        if not force and out.is_file() and read_provenance(out) == prov:
            skipped += 1
        else:
            jobs.append((key, (work, take, crop_path, proto, thr, prov)))

    bar: Any = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="take", desc="label")
    labelled = 0
    # forkserver, not fork: the caller may hold threads (Ray's client, MediaPipe, tqdm's monitor) and a
    # forked child inherits their locks; the CI suite deadlocked here after the Ray tests.
    pool = (
        ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("forkserver"))
        if workers > 1 and len(jobs) > 1
        else None
    )
    try:
        results = (
            pool.map(_label_job_safe, [j for _, j in jobs], chunksize=8)
            if pool
            else map(_label_job_safe, [j for _, j in jobs])
        )
        for (key, _), (n, nv, err) in zip(jobs, results):
            if err is not None:
                fail(key, LabelingError(err))
            else:
                labelled += 1
                rows += n
                rows_valid += nv
            if bar is not None:
                bar.update(1)
    finally:
        if pool is not None:
            pool.shutdown()
        if bar is not None:
            bar.close()

    removed = 0
    for s, t, path in label_shards(work):
        if (s, t) not in keep:
            log.info("removing labels of %s/%s: no longer an ingested ok take", s, t)
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
            removed += 1
    summary = LabelRunSummary(
        work_dir=str(work),
        takes_ok=len(ok_rows),
        labelled=labelled,
        skipped=skipped,
        removed=removed,
        rows=rows,
        rows_valid=rows_valid,
        seconds=time.perf_counter() - t0,
        thresholds={ref: dict(t.values) for ref, t in thresholds_by_ref.items()},
        failed=failed,
        warnings=[e.message() for e in mirror_evidence_of(ok_rows, shards) if e.looks_mirrored],
    )
    labels_root(work).mkdir(parents=True, exist_ok=True)
    write_text_atomic(labels_root(work) / MANIFEST, json.dumps(asdict(summary), indent=2, sort_keys=True))
    return summary
