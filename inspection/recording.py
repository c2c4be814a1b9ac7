"""Rerun recordings: where they are written, how they are read back, checked, served and opened.

Every recording ciskit writes goes through :func:`recording_file`: the .rrd is streamed to a hidden
temporary file beside its final name and renamed into place only once it is complete, so a crashed
``ciskit inspect`` never leaves a half-written recording that looks finished.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from protocols import atomic_path

log = logging.getLogger(__name__)

APP_ID = "ciskit"
DEFAULT_BIND = "127.0.0.1"


class InspectionError(ValueError):
    """Something to inspect is missing or malformed; the message names the file and the problem."""


@dataclass(frozen=True)
class RecordingOptions:
    """How much of a take goes into a recording. The defaults keep a 15 s 4K/60 take near 1 MB/s of video.

    ``frame_step``: log every Nth selfie frame (crops and scores are logged for every frame);
    ``frame_width_px``: selfie frames are resized to this width (never logged at 4K);
    ``jpeg_quality``: JPEG quality of the re-encoded frames; ``batch_rows``: rows per ``send_columns`` batch;
    ``max_frames``: stop a take after this many video frames (None: the whole take); ``log_frames``: False
    leaves the selfie frames out; ``progress``: a tqdm bar per take's frames.
    """

    frame_step: int = 3
    frame_width_px: int = 960
    jpeg_quality: int = 70
    batch_rows: int = 120
    max_frames: int | None = None
    log_frames: bool = True
    progress: bool = False

    def __post_init__(self) -> None:
        if self.frame_step < 1:
            raise InspectionError(f"frame_step must be at least 1, found {self.frame_step}")
        if not 32 <= self.frame_width_px <= 4096:
            raise InspectionError(f"frame_width_px must be within 32..4096, found {self.frame_width_px}")
        if not 1 <= self.jpeg_quality <= 100:
            raise InspectionError(f"jpeg_quality must be within 1..100, found {self.jpeg_quality}")
        if self.batch_rows < 1:
            raise InspectionError(f"batch_rows must be at least 1, found {self.batch_rows}")


def new_recording(name: str, recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream of the ciskit application, not connected to any sink yet."""
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id or name)
    rec.send_recording_name(name)
    return rec


@contextlib.contextmanager
def recording_file(
    out: Path, name: str, blueprint: rrb.Blueprint | None = None
) -> Iterator[rr.RecordingStream]:
    """Yield a recording that streams to ``out`` (an .rrd), renamed into place only when complete."""
    out = Path(out)
    if out.suffix != ".rrd":
        raise InspectionError(f"{out}: a Rerun recording file must end in .rrd")
    with atomic_path(out) as tmp:
        rec = new_recording(name)
        rec.save(tmp, default_blueprint=blueprint)
        try:
            yield rec
            rec.flush()
        finally:
            rec.disconnect()
    log.info("wrote %s (%.1f MB)", out, out.stat().st_size / 1e6)


def rerun_binary() -> Path:
    """The ``rerun`` command-line tool that ships inside the rerun-sdk wheel."""
    with contextlib.suppress(ImportError):
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.is_file():
            return exe
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file():
        return beside
    found = shutil.which("rerun")
    if found:
        return Path(found)
    raise InspectionError("the rerun command-line tool was not found (is rerun-sdk installed?)")


def _quiet_env() -> dict[str, str]:
    # The viewer and CLI phone home unless told not to; inspection data is biometric, keep it local.
    env = dict(os.environ)
    env["RERUN_ANALYTICS"] = "0"
    return env


def verify_rrd(path: Path) -> None:
    """Run ``rerun rrd verify`` on ``path``; raise :class:`InspectionError` with its output if it fails."""
    proc = subprocess.run(
        [str(rerun_binary()), "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        env=_quiet_env(),
        timeout=300,
    )
    if proc.returncode != 0:
        raise InspectionError(
            f"{path}: rerun rrd verify failed: {proc.stderr.strip() or proc.stdout.strip()}"
        )


def serve_command(
    rrd: Path, *, bind: str = DEFAULT_BIND, web_port: int = 9090, grpc_port: int = 9876
) -> list[str]:
    """The command that serves ``rrd`` to the web viewer on ``bind`` (127.0.0.1 unless asked otherwise)."""
    return [
        str(rerun_binary()),
        "--serve-web",
        "--bind",
        bind,
        "--web-viewer-port",
        str(web_port),
        "--port",
        str(grpc_port),
        str(rrd),
    ]


def serve_rrd(
    rrd: Path, *, bind: str = DEFAULT_BIND, web_port: int = 9090, grpc_port: int = 9876
) -> subprocess.Popen[bytes]:
    """Start serving ``rrd`` to the web viewer; the caller owns (and must end) the returned process."""
    cmd = serve_command(rrd, bind=bind, web_port=web_port, grpc_port=grpc_port)
    log.info("serving %s: %s", rrd, " ".join(cmd))
    return subprocess.Popen(cmd, env=_quiet_env())


def spawn_viewer(rrd: Path) -> subprocess.Popen[bytes]:
    """Open ``rrd`` in the native viewer, detached from this process."""
    return subprocess.Popen([str(rerun_binary()), str(rrd)], env=_quiet_env(), start_new_session=True)


def read_rrd_rows(path: Path, entity_path: str) -> list[dict[str, Any]]:
    """Every logged row of one entity, read back with Rerun's own reader, sorted by their first index.

    A row is ``{component_or_index_name: value}``; static rows have no index. Columns of one entity may
    come in several chunks (one per archetype or batch), each row carries only its own chunk's columns.
    """
    from rerun.chunk import RrdReader

    want = entity_path if entity_path.startswith("/") else "/" + entity_path
    rows: list[dict[str, Any]] = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != want:
            continue
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n != "rerun.controls.RowId"]
        for row in batch.select(names).to_pylist():
            rows.append(row)
    rows.sort(key=lambda r: tuple(v for k, v in r.items() if k in ("frame", "sample", "take", "time")))
    return rows


def rrd_entity_paths(path: Path) -> list[str]:
    """The entity paths of the first recording in ``path``."""
    from rerun.chunk import RrdReader

    return [str(p) for p in RrdReader(path).store().schema().entity_paths()]
