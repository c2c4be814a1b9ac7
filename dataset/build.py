"""``build_dataset``: bring a dataset up to date with a work dir, one committed session at a time."""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
import secrets
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from dataset import sources
from dataset.errors import DatasetError
from dataset.layout import (
    CACHE_DIR,
    INFO_FILE,
    MANIFEST_FILE,
    META_DIR,
    ROW_GROUP_ROWS,
    SCHEMAS,
    SPLITS_DIR,
    TABLES,
    check_name,
    empty_manifest,
    read_info,
    read_manifest,
    schema_to_json,
)
from dataset.store import collect_garbage, commit, erased_hashes, new_info, remove_files, writer_lock
from dataset.writer import BuildReport, SessionBuild, build_session, protocol_info
from protocols import ProtocolError, load_protocol

log = logging.getLogger(__name__)


def _load_state(root: Path, rebuild: bool) -> tuple[dict[str, Any], dict[str, Any] | None]:
    if not (root / MANIFEST_FILE).is_file():
        # a first build that stopped before its first commit leaves only these; anything else is not ours
        ours = {META_DIR, CACHE_DIR, SPLITS_DIR, *TABLES}
        if root.is_dir() and any(p.name not in ours for p in root.iterdir()):
            raise DatasetError(f"{root}: exists and is not a ciskit dataset; choose an empty or new folder")
        return empty_manifest(), None
    manifest = read_manifest(root)
    info = read_info(root)
    current = {name: schema_to_json(s) for name, s in SCHEMAS.items()}
    if info.get("schemas") != current:
        if not rebuild:
            raise DatasetError(
                f"{root / INFO_FILE}: the dataset was written with other schemas than this ciskit writes; "
                "rebuild it with `ciskit dataset build --rebuild`"
            )
        info["schemas"] = current
    return manifest, info


def _protocol_for(ref: str, protocol: str | Path | None) -> dict[str, Any]:
    name = ref.split("@v")[0]
    try:
        proto = load_protocol(protocol if protocol is not None else name)
    except ProtocolError as exc:
        raise DatasetError(f"cannot load protocol {ref} of the takes: {exc} (pass --protocol FILE)") from exc
    if proto.ref != ref:
        raise DatasetError(f"the takes were captured with protocol {ref}, but {proto.source} is {proto.ref}")
    return protocol_info(proto)


def _run(
    jobs: list[tuple[str, str]], workers: int, args: dict[str, Any]
) -> Iterator[tuple[str, SessionBuild | None, str | None]]:
    """Yield (session_id, result, error message) as sessions finish."""
    if workers <= 1:
        for sid, fp in jobs:
            try:
                yield sid, build_session(session_id=sid, fingerprint=fp, **args), None
            except DatasetError as exc:
                yield sid, None, str(exc)
        return
    ctx = multiprocessing.get_context("forkserver")
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {
            pool.submit(build_session, session_id=sid, fingerprint=fp, **args): sid for sid, fp in jobs
        }
        for fut in cf.as_completed(futures):
            sid = futures[fut]
            try:
                yield sid, fut.result(), None
            except DatasetError as exc:
                yield sid, None, str(exc)


def build_dataset(
    work_dir: str | Path,
    out: str | Path,
    *,
    protocol: str | Path | None = None,
    workers: int = 1,
    rebuild: bool = False,
    row_group_rows: int = ROW_GROUP_ROWS,
    progress: bool = False,
) -> BuildReport:
    """Build or update the dataset at ``out`` from ``work_dir`` (ingest + labels); see :mod:`dataset.layout`.

    Sessions whose inputs are unchanged are kept as they are; new or changed ones are (re)written and
    committed one by one. ``protocol`` overrides the shipped protocol named by the takes (a YAML path).
    """
    t0 = time.perf_counter()
    work_dir, root = Path(work_dir), Path(out)
    sources.check_work_dir(work_dir)
    if row_group_rows < 16:
        raise DatasetError(f"row_group_rows must be at least 16, found {row_group_rows}")
    root.mkdir(parents=True, exist_ok=True)
    built, skipped, refused, failed = [], [], [], []
    rows = nbytes = 0
    with writer_lock(root):
        manifest, info = _load_state(root, rebuild)
        collect_garbage(root, manifest)
        audit_key = info["audit_key"] if info else secrets.token_hex(16)
        jobs = []
        for sid in sources.session_ids(work_dir):
            check_name(sid, "session id")
            fp = sources.session_fingerprint(work_dir, sid)
            rec = manifest["sessions"].get(sid)
            if (
                not rebuild
                and rec is not None
                and rec["fingerprint"] == fp
                and rec["row_group_rows"] == row_group_rows
            ):
                skipped.append(sid)
            else:
                jobs.append((sid, fp))
        if not jobs and not skipped:
            raise DatasetError(f"{work_dir}: no ingested sessions found under ingest/")
        manifest["generation"] += 1
        args = {
            "work_dir": str(work_dir),
            "root": str(root),
            "generation": manifest["generation"],
            "row_group_rows": row_group_rows,
            "erased": erased_hashes(root),
            "audit_key": audit_key,
        }
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(jobs), unit="session", desc="dataset build")
        for sid, result, error in _run(jobs, workers, args):
            if bar is not None:
                bar.update(1)
            if error is not None:
                log.warning("session %s not built: %s", sid, error)
                failed.append((sid, error))
                continue
            assert result is not None
            if result.refused:
                log.warning("session %s skipped: %s (erase it from the work dir too)", sid, result.refused)
                refused.append(sid)
                continue
            rec = result.record
            assert rec is not None
            new_paths = [f["path"] for f in rec["files"].values()]
            try:
                ref = rec["protocol"]
                if info is None:
                    info = new_info(_protocol_for(ref, protocol) if ref else None, audit_key)
                elif ref is not None and info["protocol"] is None:
                    info["protocol"] = _protocol_for(ref, protocol)
                elif ref is not None and info["protocol"]["ref"] != ref:
                    raise DatasetError(
                        f"session {sid} was captured with {ref}, the dataset with {info['protocol']['ref']}"
                    )
            except DatasetError as exc:
                remove_files(root, new_paths)
                log.warning("session %s not built: %s", sid, exc)
                failed.append((sid, str(exc)))
                continue
            old = manifest["sessions"].get(sid)
            manifest["sessions"][sid] = rec
            info["row_group_rows"] = row_group_rows
            info = commit(root, manifest, info)
            if old is not None:
                stale = [f["path"] for f in old["files"].values() if f["path"] not in new_paths]
                remove_files(root, stale)
            built.append(sid)
            rows += int(rec["counts"]["crops"])
            nbytes += sum(int(f["bytes"]) for f in rec["files"].values())
        if bar is not None:
            bar.close()
        if info is not None and not built:
            info = commit(root, manifest, info)  # the generation number moved on
        counts = dict(info["counts"]) if info is not None else {}
    return BuildReport(
        root=root,
        built=tuple(sorted(built)),
        skipped=tuple(skipped),
        refused=tuple(sorted(refused)),
        failed=tuple(sorted(failed)),
        rows_written=rows,
        bytes_written=nbytes,
        seconds=time.perf_counter() - t0,
        counts=counts,
    )
