"""inspection: look at a session, a take, the dataset or a run's predictions in the Rerun viewer.

Sits beside the pipeline and reads every stage's outputs through their public faces. Public face:

* :func:`detect_target` -> :class:`Target`: what a path is (session folder, work dir, dataset, run folder).
* :func:`record` writes a target's recording (an .rrd with its default layout) -> :class:`RecordSummary`;
  :func:`record_session`, :func:`record_dataset`, :func:`record_run` do one kind each.
* :class:`RecordingOptions`: frame step, frame width, JPEG quality, batch size.
* :func:`verify_rrd`, :func:`serve_rrd` (binds 127.0.0.1 by default), :func:`spawn_viewer`,
  :func:`read_rrd_rows`, :func:`rrd_entity_paths`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from inspection.recording import (
    DEFAULT_BIND,
    InspectionError,
    RecordingOptions,
    read_rrd_rows,
    rrd_entity_paths,
    serve_command,
    serve_rrd,
    spawn_viewer,
    verify_rrd,
)
from inspection.session import RecordSummary, record_session

TARGET_KINDS = ("session", "work", "dataset", "run")


@dataclass(frozen=True)
class Target:
    """A thing to inspect: its kind (one of TARGET_KINDS) and folder."""

    kind: str
    path: Path


def detect_target(path: Path | str) -> Target:
    """Tell a session folder, a work dir, a dataset folder and a run folder apart by what they hold."""
    from capture.session import SESSION_FILE
    from inspection.datasetview import is_dataset
    from inspection.run import is_run_dir
    from inspection.sources import is_work_dir

    p = Path(path)
    if not p.exists():
        raise InspectionError(f"{p}: no such file or folder")
    if not p.is_dir():
        raise InspectionError(f"{p}: expected a folder (session, work dir, dataset or run), found a file")
    if (p / SESSION_FILE).is_file():
        return Target("session", p)
    if is_dataset(p):
        return Target("dataset", p)
    if is_run_dir(p):
        return Target("run", p)
    if is_work_dir(p):
        return Target("work", p)
    raise InspectionError(
        f"{p}: not a session folder (no session.yaml), a work dir (no ingest/), a dataset (no meta/info.json) "
        "or a run folder (no predictions)"
    )


def record_dataset(root: Path, out: Path, **kwargs: object) -> RecordSummary:
    """Write a recording of a dataset: counts per region and pose, sample crops; see inspection.datasetview."""
    from inspection.datasetview import record_dataset as _record

    return _record(root, out, **kwargs)  # type: ignore[arg-type]


def record_run(run_dir: Path, out: Path, **kwargs: object) -> RecordSummary:
    """Write a recording of a run's predictions in the room; see inspection.run."""
    from inspection.run import record_run as _record

    return _record(run_dir, out, **kwargs)  # type: ignore[arg-type]


def record(
    target: Target,
    out: Path,
    *,
    take_ids: list[str] | None = None,
    session_id: str | None = None,
    work_dir: Path | None = None,
    session_dirs: list[Path] | None = None,
    options: RecordingOptions | None = None,
) -> RecordSummary:
    """Write the recording of any target with its default layout."""
    if target.kind == "session":
        return record_session(
            out, session_dir=target.path, work_dir=work_dir, take_ids=take_ids, options=options
        )
    if target.kind == "work":
        return record_session(
            out,
            work_dir=target.path,
            session_id=session_id,
            take_ids=take_ids,
            session_dirs=session_dirs or [],
            options=options,
        )
    if target.kind == "dataset":
        return record_dataset(target.path, out)
    if target.kind == "run":
        return record_run(target.path, out)
    raise InspectionError(f"unknown target kind {target.kind!r}; expected one of {TARGET_KINDS}")


__all__ = [
    "DEFAULT_BIND",
    "TARGET_KINDS",
    "InspectionError",
    "RecordSummary",
    "RecordingOptions",
    "Target",
    "detect_target",
    "read_rrd_rows",
    "record",
    "record_dataset",
    "record_run",
    "record_session",
    "rrd_entity_paths",
    "serve_command",
    "serve_rrd",
    "spawn_viewer",
    "verify_rrd",
]
