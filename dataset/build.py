"""``build_dataset``: bring a dataset up to date with a work dir, one committed session at a time."""

from __future__ import annotations

import concurrent.futures as cf
import functools
import logging
import multiprocessing
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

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


@dataclass(frozen=True)
class SessionJob:
    """One session's work, as a runner ships it to a worker: picklable, paths as strings."""

    work_dir: str
    root: str
    session_id: str
    fingerprint: str
    generation: int
    row_group_rows: int
    erased: frozenset[str]
    audit_key: str


@dataclass(frozen=True)
class SessionOutcome:
    """What :func:`run_session_job` returns: the session's build, or the DatasetError that failed it."""

    session_id: str
    build: SessionBuild | None
    error: str | None = None

    @property
    def rows(self) -> int:
        """Crop rows written (0 when failed or refused): the unit a progress bar counts."""
        rec = self.build.record if self.build is not None else None
        return int(rec["counts"]["crops"]) if rec else 0


def run_session_job(job: SessionJob) -> SessionOutcome:
    """Build one session's files (a pure per-unit function for any runner); a bad session is an outcome.

    It writes only new names (the generation is in them) atomically and never touches the manifest, so
    whichever process or node runs it, and however often, the files are the same.
    """
    try:
        build = build_session(
            work_dir=job.work_dir,
            root=job.root,
            session_id=job.session_id,
            generation=job.generation,
            row_group_rows=job.row_group_rows,
            erased=job.erased,
            audit_key=job.audit_key,
            fingerprint=job.fingerprint,
        )
    except DatasetError as exc:
        return SessionOutcome(job.session_id, None, str(exc))
    return SessionOutcome(job.session_id, build)


@dataclass(frozen=True)
class LocalResult:
    """One finished job, shaped like ``ciskit.engine.TaskResult`` (task, value, error)."""

    task: SessionJob
    value: SessionOutcome | None
    error: str | None = None


class Runner(Protocol):
    """``run(fn, jobs, *, on_result, progress, desc)``: calls ``fn(job)`` for every job somewhere and
    ``on_result(r)`` in this process as each finishes, ``r`` having ``task``, ``value`` and ``error`` (a
    message when ``fn`` could not finish: it raised, or its worker died). ``ciskit.engine.run_tasks``
    has this shape."""

    def __call__(
        self,
        fn: Callable[[SessionJob], SessionOutcome],
        jobs: list[SessionJob],
        *,
        on_result: Callable[[Any], None],
        progress: bool,
        desc: str,
    ) -> object: ...


def run_local(
    fn: Callable[[SessionJob], SessionOutcome],
    jobs: list[SessionJob],
    *,
    on_result: Callable[[Any], None],
    progress: bool = False,
    desc: str = "",
    workers: int = 1,
) -> None:
    """The default runner: in this process (``workers <= 1``) or a forkserver pool of ``workers``.

    An exception other than the outcome's DatasetError is a bug and propagates.
    """
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="session", desc=desc)
    try:
        if workers <= 1:
            for job in jobs:
                on_result(LocalResult(job, fn(job)))
                if bar is not None:
                    bar.update(1)
            return
        ctx = multiprocessing.get_context("forkserver")
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = {pool.submit(fn, job): job for job in jobs}
            for fut in cf.as_completed(futures):
                on_result(LocalResult(futures[fut], fut.result()))
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()


def _engine_error(error: str) -> str:
    """The last line of a runner's error (a traceback ends with the exception itself)."""
    lines = [ln for ln in error.strip().splitlines() if ln.strip()]
    return lines[-1].strip() if lines else "the session's worker gave no result"


def build_dataset(
    work_dir: str | Path,
    out: str | Path,
    *,
    protocol: str | Path | None = None,
    workers: int = 1,
    rebuild: bool = False,
    row_group_rows: int = ROW_GROUP_ROWS,
    progress: bool = False,
    run: Runner | None = None,
) -> BuildReport:
    """Build or update the dataset at ``out`` from ``work_dir`` (ingest + labels); see :mod:`dataset.layout`.

    Sessions whose inputs are unchanged are kept as they are; new or changed ones are (re)written and
    committed one by one. ``protocol`` overrides the shipped protocol named by the takes (a YAML path).
    ``run`` schedules the per-session work (:func:`run_session_job` over :class:`SessionJob` records)
    and has the shape of ``ciskit.engine.run_tasks``; the default is :func:`run_local` with ``workers``
    (which is ignored when ``run`` is given). Only this process commits: a session's files enter the
    manifest after they all exist, so the runner decides where the work happens, never what is live.
    """
    t0 = time.perf_counter()
    work_dir, root = Path(work_dir), Path(out)
    sources.check_work_dir(work_dir)
    if row_group_rows < 16:
        raise DatasetError(f"row_group_rows must be at least 16, found {row_group_rows}")
    root.mkdir(parents=True, exist_ok=True)
    built: list[str] = []
    skipped: list[str] = []
    refused: list[str] = []
    failed: list[tuple[str, str]] = []
    rows = nbytes = 0
    with writer_lock(root):
        manifest, info = _load_state(root, rebuild)
        collect_garbage(root, manifest)
        audit_key = info["audit_key"] if info else secrets.token_hex(16)
        todo: list[tuple[str, str]] = []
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
                todo.append((sid, fp))
        if not todo and not skipped:
            raise DatasetError(f"{work_dir}: no ingested sessions found under ingest/")
        manifest["generation"] += 1
        erased = erased_hashes(root)
        jobs = [
            SessionJob(
                work_dir=str(work_dir),
                root=str(root),
                session_id=sid,
                fingerprint=fp,
                generation=manifest["generation"],
                row_group_rows=row_group_rows,
                erased=erased,
                audit_key=audit_key,
            )
            for sid, fp in todo
        ]

        def commit_one(res: Any) -> None:
            """Runs in this process as each session finishes: commit it, or record why not."""
            nonlocal info, rows, nbytes
            sid = res.task.session_id
            outcome: SessionOutcome | None = res.value
            error = _engine_error(res.error) if res.error is not None else None
            if error is None and outcome is not None:
                error = outcome.error
            if error is None and (outcome is None or outcome.build is None):
                error = "the session's worker gave no result"
            if error is not None:
                if res.error is not None:
                    log.warning("session %s not built: %s", sid, res.error)
                else:
                    log.warning("session %s not built: %s", sid, error)
                failed.append((sid, error))
                return
            assert outcome is not None and outcome.build is not None
            result = outcome.build
            if result.refused:
                log.warning("session %s skipped: %s (erase it from the work dir too)", sid, result.refused)
                refused.append(sid)
                return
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
                return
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

        runner: Runner = run if run is not None else functools.partial(run_local, workers=workers)
        if jobs:
            runner(run_session_job, jobs, on_result=commit_one, progress=progress, desc="dataset build")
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
