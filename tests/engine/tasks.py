"""A tiny pure per-unit function for the engine tests, importable by Ray workers (tests.engine.tasks).

It behaves like ingest_take in the ways the engine must handle: it writes its one output atomically,
cleans the temporaries a killed attempt left, and can be told to die mid-write (SIGKILL) once or
always, or to raise. Every attempt leaves a file under attempts/, so a test counts the attempts.
"""

from __future__ import annotations

import json
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path

from protocols import atomic_path, write_text_atomic


@dataclass(frozen=True)
class Unit:
    out_dir: str
    key: str
    value: int
    kill: str = ""  # "once": SIGKILL mid-write on the first attempt; "always": on every attempt
    raise_error: bool = False
    sleep_s: float = 0.0


@dataclass(frozen=True)
class UnitOutcome:
    key: str
    status: str  # ok | failed
    pid: int
    message: str = ""


def output_path(u: Unit) -> Path:
    return Path(u.out_dir) / f"{u.key}.json"


def attempts(out_dir: str | Path, key: str) -> int:
    folder = Path(out_dir) / "attempts"
    return len(list(folder.glob(f"{key}.*"))) if folder.is_dir() else 0


def square_unit(u: Unit) -> UnitOutcome:
    """Write {key, value, square} to OUT/<key>.json atomically."""
    out = Path(u.out_dir)
    (out / "attempts").mkdir(parents=True, exist_ok=True)
    (out / "attempts" / f"{u.key}.{os.getpid()}.{time.time_ns()}").write_bytes(b"")
    for tmp in out.glob(f".{u.key}.json.*.tmp"):  # a killed attempt's half-written file
        tmp.unlink(missing_ok=True)
    if u.sleep_s:
        time.sleep(u.sleep_s)
    if u.raise_error:
        raise ValueError(f"unit {u.key}: value {u.value} is bad input")
    doc = json.dumps({"key": u.key, "value": u.value, "square": u.value**2}, sort_keys=True)
    with atomic_path(output_path(u)) as tmp:
        tmp.write_text(doc[: len(doc) // 2])
        marker = out / f"{u.key}.killed"
        if u.kill == "always" or (u.kill == "once" and not marker.exists()):
            marker.write_bytes(b"")
            os.kill(os.getpid(), signal.SIGKILL)
        tmp.write_text(doc)
    return UnitOutcome(u.key, "ok", os.getpid())


def record_failure(u: Unit, message: str) -> UnitOutcome:
    """What the driver records for a unit that raised or whose workers were all lost."""
    write_text_atomic(Path(u.out_dir) / f"{u.key}.failed", message)
    return UnitOutcome(u.key, "failed", os.getpid(), message)


def ingest_killed_once(job):  # type: ignore[no-untyped-def]
    """``capture.ingest_take``, except that the first attempt in a work dir dies mid-take: SIGKILL after
    the video is decoded and cropped, before the shard is written (the marker file claims the kill).
    """
    import capture.ingest as ingest

    marker = Path(job.work_dir) / "killed-once"
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return ingest.ingest_take(job)
    os.write(fd, job.take_id.encode())
    os.close(fd)
    real = ingest.crop_video

    def crop_then_die(*args, **kwargs):  # type: ignore[no-untyped-def]
        real(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGKILL)

    ingest.crop_video = crop_then_die  # this worker dies with the patch; no other worker sees it
    return ingest.ingest_take(job)
