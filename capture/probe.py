"""Probe a take's video without decoding it all, and check it against the protocol's take spec.

The frame rate comes from the packets' own timestamps (phones record variable frame rate; the container's
``average_rate`` is only an average and ``guessed_rate`` may say 60 on a VFR clip). Sizes are reported in
display orientation, after the rotation (and any mirror) in the stream's display matrix.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path

import av
import numpy as np

from capture.decode import display_orientation
from capture.records import DecodeError, ProbeError
from protocols import TakeSpec

log = logging.getLogger(__name__)

# Intervals that differ by more than this share of the median make a clip variable-rate (coarse time bases
# such as 1/1000 s round a 60 fps interval to 16 or 17 ms: 6 %, still constant rate).
VFR_TOLERANCE = 0.10


@dataclass(frozen=True)
class VideoProbe:
    """What a video file is: codec, pixels, timing and orientation. Sizes in display orientation."""

    path: str
    codec: str
    profile: str
    pix_fmt: str
    bit_depth: int
    width: int
    height: int
    stored_width: int
    stored_height: int
    rotation_deg: int  # counter-clockwise, as PyAV's frame.rotation: display = np.rot90(stored, k=rot // 90)
    mirrored: bool  # the display matrix also flips left to right, after the rotation (capture.decode)
    fps: float  # mean rate from the timestamps
    variable_frame_rate: bool
    min_interval_s: float
    max_interval_s: float
    duration_s: float  # frames x mean interval
    frame_count: int
    start_time_s: float
    color_space: str
    color_trc: str
    color_range: str
    # (index in display order, pts) of every keyframe: where a decoder can start (capture.decode's segments)
    keyframes: tuple[tuple[int, int], ...] = ()


def sha256_file(path: Path | str, chunk_bytes: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in 1 MiB chunks (memory stays flat for any size)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(chunk_bytes):
            h.update(chunk)
    return h.hexdigest()


def probe_video(path: Path | str) -> VideoProbe:
    """Read every packet's timestamp (no decoding) and the first frame; raise :class:`ProbeError`.

    Reasons: ``missing_file``, ``empty_file``, ``unreadable``, ``truncated``, ``no_video_stream``,
    ``undecodable``.
    """
    path = Path(path)
    if not path.is_file():
        raise ProbeError(f"{path}: video file is missing", reason="missing_file", path=str(path))
    if path.stat().st_size == 0:
        raise ProbeError(f"{path}: video file is empty (0 bytes)", reason="empty_file", path=str(path))
    try:
        container = av.open(str(path))
    except av.error.FFmpegError as exc:
        # An MP4/MOV that starts well but cannot be opened has lost its index (moov), which phones write
        # last: the recording was cut short or the copy is incomplete.
        if _looks_like_iso_media(path):
            raise ProbeError(
                f"{path}: truncated: it starts as an MP4/MOV but its index is missing or cut ({exc})",
                reason="truncated",
                path=str(path),
            ) from exc
        raise ProbeError(f"{path}: not a readable video: {exc}", reason="unreadable", path=str(path)) from exc
    with container:
        if not container.streams.video:
            raise ProbeError(f"{path}: has no video stream", reason="no_video_stream", path=str(path))
        stream = container.streams.video[0]
        expected = int(stream.frames or 0)
        tb = float(stream.time_base) if stream.time_base else 0.0
        pts: list[int] = []
        key_pts: list[int] = []
        try:
            for packet in container.demux(stream):
                if packet.size == 0 or packet.pts is None:
                    continue
                pts.append(packet.pts)
                if packet.is_keyframe:
                    key_pts.append(packet.pts)
        except av.error.FFmpegError as exc:
            raise ProbeError(
                f"{path}: reading packets failed after {len(pts)} frames: {exc}",
                reason="truncated",
                path=str(path),
            ) from exc
        if expected and len(pts) < expected:
            raise ProbeError(
                f"{path}: truncated: the index lists {expected} frames but only {len(pts)} are in the file",
                reason="truncated",
                path=str(path),
            )
        if not pts:
            raise ProbeError(f"{path}: the video stream has no frames", reason="truncated", path=str(path))
        first = _first_frame(container, stream, path)
        codec = stream.codec_context.name
        profile = str(stream.profile or "")
    try:
        orientation = display_orientation(first, path)
    except DecodeError as exc:
        raise ProbeError(str(exc), reason=exc.reason, path=str(path)) from exc
    rotation = orientation.rotation_deg
    ordered = np.sort(np.asarray(pts, dtype=np.int64))
    keyframes = tuple((int(np.searchsorted(ordered, k)), int(k)) for k in sorted(set(key_pts)))
    times = ordered.astype(np.float64) * tb
    intervals = np.diff(times)
    if intervals.size:
        median = float(np.median(intervals))
        lo, hi = float(intervals.min()), float(intervals.max())
        mean = float((times[-1] - times[0]) / intervals.size)
        vfr = bool((hi - lo) > max(VFR_TOLERANCE * median, 2.5 * tb))
        fps = 1.0 / mean if mean > 0 else 0.0
    else:  # a single frame: no rate to speak of
        median = lo = hi = mean = 0.0
        vfr, fps = False, 0.0
    fmt = first.format
    bit_depth = int(fmt.components[0].bits) if fmt.components else 8
    sw, sh = int(first.width), int(first.height)
    w, h = (sh, sw) if rotation % 180 else (sw, sh)
    return VideoProbe(
        path=str(path),
        codec=codec,
        profile=profile,
        pix_fmt=fmt.name,
        bit_depth=bit_depth,
        width=w,
        height=h,
        stored_width=sw,
        stored_height=sh,
        rotation_deg=rotation,
        mirrored=orientation.mirrored,
        fps=fps,
        variable_frame_rate=vfr,
        min_interval_s=lo,
        max_interval_s=hi,
        duration_s=float(mean * len(times)),
        frame_count=len(times),
        start_time_s=float(times[0]),
        color_space=_enum_name(first.colorspace),
        color_trc=_enum_name(first.color_trc),
        color_range=_enum_name(first.color_range),
        keyframes=keyframes,
    )


def _looks_like_iso_media(path: Path) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(12)
    return len(head) == 12 and head[4:8] in (b"ftyp", b"wide", b"mdat", b"moov", b"free")


def _first_frame(container: av.container.InputContainer, stream, path: Path) -> av.VideoFrame:
    container.seek(0, stream=stream)
    try:
        for frame in container.decode(stream):
            return frame
    except av.error.FFmpegError as exc:
        raise ProbeError(f"{path}: the first frame cannot be decoded: {exc}", reason="undecodable") from exc
    raise ProbeError(f"{path}: no frame could be decoded", reason="undecodable", path=str(path))


def _enum_name(value: object) -> str:
    return str(getattr(value, "name", value))


@dataclass(frozen=True)
class ProbeProblem:
    """A way a video breaks the take spec: ``reason`` is too_short, wrong_fps or wrong_size."""

    reason: str
    message: str


def check_probe(probe: VideoProbe, spec: TakeSpec) -> list[ProbeProblem]:
    """Every way the video breaks the protocol's take spec (empty when it conforms).

    Size is compared as an unordered pair so portrait takes pass; duration allows half a frame of slack.
    """
    problems: list[ProbeProblem] = []
    slack = 0.5 / probe.fps if probe.fps > 0 else 0.0
    if probe.duration_s + slack < spec.min_duration_s:
        problems.append(
            ProbeProblem(
                "too_short",
                f"{probe.path}: {probe.duration_s:.2f} s long; the protocol needs at least "
                f"{spec.min_duration_s:g} s",
            )
        )
    if abs(probe.fps - spec.fps) > spec.fps_tolerance:
        vfr = " (variable frame rate)" if probe.variable_frame_rate else ""
        problems.append(
            ProbeProblem(
                "wrong_fps",
                f"{probe.path}: {probe.fps:.3f} fps{vfr}; the protocol needs {spec.fps:g} "
                f"+- {spec.fps_tolerance:g} fps",
            )
        )
    if sorted((probe.width, probe.height)) != sorted((spec.width, spec.height)):
        problems.append(
            ProbeProblem(
                "wrong_size",
                f"{probe.path}: {probe.width}x{probe.height}; the protocol needs {spec.width}x{spec.height} "
                "(either orientation)",
            )
        )
    return problems


def require_conforming(probe: VideoProbe, spec: TakeSpec, *, strict: bool = True) -> list[ProbeProblem]:
    """Raise :class:`ProbeError` on the first problem when ``strict``; else return them as warnings."""
    problems = check_probe(probe, spec)
    if problems and strict:
        first = problems[0]
        more = "; ".join(p.message for p in problems[1:])
        raise ProbeError(
            first.message + (f"; also {more}" if more else ""), reason=first.reason, path=probe.path
        )
    for p in problems:
        log.warning("lenient: %s", p.message)
    return problems
