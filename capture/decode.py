"""Streaming decode with PyAV: frame objects and zero-copy plane views, never full-frame RGB.

Each :class:`DecodedFrame` holds numpy views of the decoder's own planes (``line_size`` as stride, uint16
for 10-bit), valid while the frame is referenced (each holds its own reference to the decoder's buffer),
plus its exact presentation time. Pixels stay in the stored orientation; :class:`Orientation` maps
coordinates to and from display orientation so only crops and points are rotated, never 4K frames.
Memory is bounded by the decoder's few frames in flight plus the ``prefetch`` queue.

A video can also be decoded in :class:`Segment` s, each from one of its keyframes, by decoders that run at
the same time (:func:`plan_segments`): the frames, their indices and times are the same as one decoder's.
"""

from __future__ import annotations

import logging
import queue
import struct
import threading
from collections.abc import Generator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import av
import numpy as np
from av.sidedata.sidedata import Type as _SideDataType
from av.video.reformatter import ColorRange, Colorspace, VideoReformatter

from capture.records import DecodeError

log = logging.getLogger(__name__)

_DISPLAYMATRIX = _SideDataType.DISPLAYMATRIX

# Planar YUV layouts cut directly from the planes; anything else is converted to yuv420p per frame (slow,
# logged once).
_PLANAR = {
    "yuv420p": (1, 1),
    "yuvj420p": (1, 1),
    "yuv420p10le": (1, 1),
    "yuv422p": (1, 0),
    "yuvj422p": (1, 0),
    "yuv422p10le": (1, 0),
    "yuv444p": (0, 0),
    "yuvj444p": (0, 0),
    "yuv444p10le": (0, 0),
}


@dataclass(frozen=True)
class Segment:
    """Frames ``start_index`` up to ``stop_index`` (display order, not including it) of a video, decoded
    from the keyframe at ``start_index`` (pts ``start_pts``) up to the frame with pts ``stop_pts`` (None:
    to the end). Indices and pts come from :func:`capture.probe.probe_video`'s packet scan."""

    start_index: int
    start_pts: int
    stop_index: int
    stop_pts: int | None = None

    @property
    def frames(self) -> int:
        return self.stop_index - self.start_index


def plan_segments(
    frame_count: int, keyframes: tuple[tuple[int, int], ...], parts: int, min_frames: int
) -> tuple[Segment, ...]:
    """Up to ``parts`` segments of a video of ``frame_count`` frames, cut at the keyframes nearest the equal
    shares (``keyframes``: (display index, pts) pairs, as :class:`capture.probe.VideoProbe` has them), none
    shorter than ``min_frames``; one segment, the whole video, where no cut fits (a single keyframe, a
    short take). A pure function of its arguments, so a take is always cut the same way."""
    if parts < 2 or not keyframes or keyframes[0][0] != 0:  # no keyframe first: no cut is safe
        return (Segment(0, keyframes[0][1] if keyframes else 0, frame_count),)
    starts = [keyframes[0]]
    for i in range(1, parts):
        want = i * frame_count / parts
        fits = [
            k for k in keyframes if k[0] - starts[-1][0] >= min_frames and frame_count - k[0] >= min_frames
        ]
        if fits:
            starts.append(min(fits, key=lambda k: (abs(k[0] - want), k[0])))
    stops: list[tuple[int, int | None]] = [*starts[1:], (frame_count, None)]
    return tuple(Segment(k[0], k[1], i, p) for k, (i, p) in zip(starts, stops, strict=True))


@dataclass(frozen=True)
class Orientation:
    """Stored <-> display pixel coordinates for a rotation that is a multiple of 90 degrees, then a mirror.

    ``rotation_deg`` is counter-clockwise as PyAV's ``frame.rotation``; ``mirrored``: the display matrix
    also flips the picture left to right, after the rotation. The display image is
    ``np.rot90(stored, k=rotation_deg // 90)``, then ``np.fliplr`` if mirrored: what ffmpeg's autorotate
    and players show (checked against ffmpeg 5.1 on the four mirrored orientations and two plain ones). Pixel centres are at integer
    coordinates.
    """

    rotation_deg: int
    stored_width: int
    stored_height: int
    mirrored: bool = False

    @property
    def k(self) -> int:
        return (self.rotation_deg // 90) % 4

    @property
    def display_size(self) -> tuple[int, int]:
        """(width, height) in display orientation."""
        if self.k % 2:
            return self.stored_height, self.stored_width
        return self.stored_width, self.stored_height

    def to_display(self, x: float, y: float) -> tuple[float, float]:
        k = self.k
        if k == 0 and not self.mirrored:  # the common case first: a few calls per frame
            return x, y
        w, h = self.stored_width - 1, self.stored_height - 1
        xd, yd = [(x, y), (y, w - x), (w - x, h - y), (h - y, x)][k]
        return (self.display_size[0] - 1 - xd, yd) if self.mirrored else (xd, yd)

    def to_stored(self, x: float, y: float) -> tuple[float, float]:
        k = self.k
        if k == 0 and not self.mirrored:
            return x, y
        if self.mirrored:
            x = self.display_size[0] - 1 - x
        w, h = self.stored_width - 1, self.stored_height - 1
        return [(x, y), (w - y, x), (w - x, h - y), (y, h - x)][k]

    def stored_from_display_matrix(self) -> np.ndarray:
        """2x3 affine A with stored = A @ (x_d, y_d, 1)."""
        w, h = self.stored_width - 1, self.stored_height - 1
        a = np.array(
            [
                [[1, 0, 0], [0, 1, 0]],
                [[0, -1, w], [1, 0, 0]],
                [[-1, 0, w], [0, -1, h]],
                [[0, 1, 0], [-1, 0, h]],
            ][self.k],
            dtype=np.float64,
        )
        if self.mirrored:  # x_d comes from the unmirrored display's W - 1 - x_d
            a[:, 2] += a[:, 0] * (self.display_size[0] - 1)
            a[:, 0] = -a[:, 0]
        return a

    def to_display_image(self, stored: np.ndarray) -> np.ndarray:
        """A stored-orientation image (or crop) in display orientation (a view; no pixels copied)."""
        img = np.rot90(stored, k=self.k) if self.k else stored
        return img[:, ::-1] if self.mirrored else img


# The 2x2 part of FFmpeg's display matrix (16.16 fixed point, row-major a b / c d) of each orientation, as
# signs: PyAV's set_display_rotation(degrees, hflip=...) writes these and its frame.rotation reads the
# angle back, but ignores the flip (a mirror alone reads as -180 degrees: upside down).
_DISPLAY_MATRIX_SIGNS = {
    (1, 0, 0, 1): (0, False),
    (0, -1, 1, 0): (90, False),
    (-1, 0, 0, -1): (180, False),
    (0, 1, -1, 0): (-90, False),
    (-1, 0, 0, 1): (0, True),
    (0, -1, -1, 0): (90, True),
    (1, 0, 0, -1): (180, True),
    (0, 1, 1, 0): (-90, True),
}


def display_orientation(frame: av.VideoFrame, path: Path | str = "", mirror: bool = False) -> Orientation:
    """The rotation and mirror of ``frame``'s display matrix (none: stored is display); ``mirror``: the
    pixels are also a mirror image the matrix does not mention (``iter_frames``), flipped back on top.

    Raises DecodeError for a matrix that is not a quarter turn with or without a mirror, at one scale on
    both axes (crops and eye positions are mapped by whole pixels; such a file is not what a phone
    writes)."""
    matrix = frame.side_data.get(_DISPLAYMATRIX) if frame.side_data else None
    if matrix is None:
        return Orientation(0, frame.width, frame.height, mirror)
    a, b, _, c, d, _, _, _, _ = struct.unpack("=9i", bytes(memoryview(matrix)))
    key = tuple(int(np.sign(v)) for v in (a, b, c, d))
    found = _DISPLAY_MATRIX_SIGNS.get(key)  # type: ignore[arg-type]
    if found is None or abs(abs(a) + abs(b) - abs(c) - abs(d)) > 1 << 8:
        raise DecodeError(
            f"{path}: the display matrix {[a, b, c, d]} is not a quarter turn with or without a mirror "
            f"(it rotates by {frame.rotation} degrees)",
            reason="unsupported_orientation",
            path=str(path),
        )
    rotation, mirrored = found
    return Orientation(rotation, frame.width, frame.height, mirrored != mirror)


_SWS_COLORSPACE = {1: "ITU709", 4: "FCC", 5: "ITU601", 6: "ITU601", 7: "SMPTE240M", 9: "BT2020", 10: "BT2020"}


@dataclass
class DecodedFrame:
    """One decoded frame: plane views in stored orientation and its presentation time.

    ``planes`` are (Y, U, V) views into the decoder's buffers (kept alive by ``frame``; hold few frames:
    each is a whole decoded picture).
    ``chroma_shift`` is (log2 horizontal, log2 vertical) chroma subsampling; ``max_value`` is 255 or 1023.
    """

    index: int
    time_s: float
    pts: int | None
    planes: tuple[np.ndarray, np.ndarray, np.ndarray]
    chroma_shift: tuple[int, int]
    bit_depth: int
    orientation: Orientation
    frame: av.VideoFrame

    @property
    def max_value(self) -> int:
        return (1 << self.bit_depth) - 1

    @property
    def luma(self) -> np.ndarray:
        return self.planes[0]

    @property
    def sws_colorspace(self) -> str:
        """swscale's name for the stream's matrix; untagged: BT.709 from 720 lines up, BT.601 below."""
        tagged = _SWS_COLORSPACE.get(int(self.frame.colorspace or 2))
        if tagged:
            return tagged
        return "ITU709" if min(self.frame.width, self.frame.height) >= 720 else "ITU601"

    @property
    def color_range(self) -> str:
        """swscale's name for the stream's range: "JPEG" (full) or "MPEG" (limited)."""
        if self.frame.format.name.startswith("yuvj") or int(self.frame.color_range or 0) == 2:
            return "JPEG"
        return "MPEG"


def yuv420_to_rgb(frame: DecodedFrame, y: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """RGB uint8 of a small 4:2:0 image cut or scaled from ``frame``'s planes, with swscale and the
    stream's own matrix and range (the same conversion a player applies to the whole frame)."""
    h, w = y.shape
    fmt = "yuv420p10le" if frame.bit_depth == 10 else "yuv420p"
    small, views, reformatter = _small_frame(w, h, fmt)
    for view, plane in zip(views, (y, u, v), strict=True):
        np.copyto(view, plane)
    out = reformatter.reformat(
        small,
        format="rgb24",
        src_colorspace=Colorspace[frame.sws_colorspace],
        src_color_range=ColorRange[frame.color_range],
        dst_color_range=ColorRange.JPEG,
        threads=1,  # an image this small gains nothing from threads; under a busy decoder they cost ms
    )
    return out.to_ndarray()


_SMALL_FRAMES = threading.local()


def _small_frame(
    w: int, h: int, fmt: str
) -> tuple[av.VideoFrame, tuple[np.ndarray, np.ndarray, np.ndarray], VideoReformatter]:
    """This thread's frame of one size and format to convert from, its writable plane views, and a
    reformatter that keeps its swscale context: a new frame and context per crop cost 3x the conversion
    (36 against 12 us a 128 px crop; 2 crops a frame at 41 million frames). Same pixels out."""
    cache: dict | None = getattr(_SMALL_FRAMES, "cache", None)
    if cache is None:
        cache = _SMALL_FRAMES.cache = {}
    hit = cache.get((w, h, fmt))
    if hit is None:
        if len(cache) >= 8:  # a caller converting many sizes: no unbounded growth
            cache.clear()
        small = av.VideoFrame(w, h, fmt)
        dtype = np.uint16 if fmt.endswith("10le") else np.uint8
        views = (plane_view(small, 0, dtype), plane_view(small, 1, dtype), plane_view(small, 2, dtype))
        hit = cache[(w, h, fmt)] = (small, views, VideoReformatter())
    return hit


def plane_view(frame: av.VideoFrame, index: int, dtype: type[np.generic]) -> np.ndarray:
    """A zero-copy (height, width) view of one plane, honouring its ``line_size`` padding."""
    plane = frame.planes[index]
    item = np.dtype(dtype).itemsize
    buf = np.frombuffer(plane, dtype=dtype)  # type: ignore[call-overload]
    return buf.reshape(plane.height, plane.line_size // item)[:, : plane.width]


def iter_frames(
    path: Path | str,
    *,
    threads: int = 0,
    thread_type: str = "AUTO",
    prefetch: int = 0,
    segment: Segment | None = None,
    mirror: bool = False,
) -> Generator[DecodedFrame, None, None]:
    """Decode ``path`` frame by frame; raise :class:`DecodeError` (reason ``decode_error``) when it breaks.

    ``threads`` 0 lets FFmpeg choose; ``thread_type`` AUTO uses frame and slice threads (the fast path).
    ``prefetch`` > 0 decodes on a thread of its own, up to that many frames ahead of the consumer: FFmpeg's
    frame threads only run as far ahead as they have packets, so a consumer that spends a while on one
    frame (a face detection) otherwise leaves them idle. Frames then stay valid while referenced (each
    holds its own reference to the decoder's buffer); memory grows by ``prefetch`` frames.
    ``segment`` decodes that segment alone (seeking to its keyframe), its frames indexed as in the whole.
    ``mirror``: the pixels are a mirror image the display matrix does not mention (a phone set to save
    selfies as previewed, ``session.yaml``'s ``phone.selfies_mirrored``): display orientation flips them
    back, on top of whatever the matrix says.
    """
    frames = _decode_frames(Path(path), threads, thread_type, segment, mirror)
    if prefetch > 0:
        frames = _prefetched(frames, prefetch)
    return frames


class _Raised:
    """An exception of the decode thread, handed to the consumer in order."""

    def __init__(self, exc: BaseException):
        self.exc = exc


_END = object()


def _prefetched(frames: Iterator[DecodedFrame], depth: int) -> Generator[DecodedFrame, None, None]:
    """``frames`` pulled on a daemon thread into a queue of ``depth``; errors surface in order. Closing
    the consumer stops the thread (it finishes the frame it is decoding, then closes the container)."""
    slots: queue.Queue[object] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: object) -> bool:
        while not stop.is_set():
            try:
                slots.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for frame in frames:
                if not put(frame):
                    break
        except BaseException as exc:  # noqa: BLE001 - re-raised in the consumer's thread
            put(_Raised(exc))
        finally:
            close = getattr(frames, "close", None)
            if close is not None:
                close()  # the container closes on this thread, the one that decoded from it
            put(_END)

    worker = threading.Thread(target=produce, name="decode-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            item = slots.get()
            if item is _END:
                return
            if isinstance(item, _Raised):
                raise item.exc
            yield cast(DecodedFrame, item)
    finally:
        stop.set()
        worker.join()


def _decode_frames(
    path: Path, threads: int, thread_type: str, segment: Segment | None = None, mirror: bool = False
) -> Generator[DecodedFrame, None, None]:
    try:
        container = av.open(str(path))
    except av.error.FFmpegError as exc:
        raise DecodeError(f"{path}: cannot open: {exc}", reason="unreadable", path=str(path)) from exc
    with container:
        stream = container.streams.video[0]
        stream.thread_type = thread_type
        if threads:
            stream.codec_context.thread_count = threads
        tb = float(stream.time_base) if stream.time_base else None
        fps = float(stream.average_rate or stream.guessed_rate or 30)
        index = segment.start_index if segment is not None else 0
        warned = False
        try:
            if segment is not None and segment.start_index > 0:
                container.seek(segment.start_pts, stream=stream, backward=True, any_frame=False)
            for frame in container.decode(stream):
                if segment is not None:
                    if frame.pts is None:
                        raise DecodeError(
                            f"{path}: a frame without a timestamp in a segment decode",
                            reason="decode_error",
                            path=str(path),
                        )
                    if frame.pts < segment.start_pts:  # an open GOP's leading frames: the segment before's
                        continue
                    if segment.stop_pts is not None and frame.pts >= segment.stop_pts:
                        break
                orientation = display_orientation(frame, path, mirror)  # before a reformat drops side data
                name = frame.format.name
                if name not in _PLANAR:
                    if not warned:
                        log.warning(
                            "%s: pixel format %s is converted to yuv420p per frame (slow)", path, name
                        )
                        warned = True
                    frame = frame.reformat(format="yuv420p")
                    name = "yuv420p"
                ten = name.endswith("10le")
                dtype = np.uint16 if ten else np.uint8
                planes = (
                    plane_view(frame, 0, dtype),
                    plane_view(frame, 1, dtype),
                    plane_view(frame, 2, dtype),
                )
                if frame.pts is not None and tb is not None:
                    t = float(frame.pts * tb)
                else:
                    t = index / fps
                yield DecodedFrame(
                    index=index,
                    time_s=t,
                    pts=frame.pts,
                    planes=planes,
                    chroma_shift=_PLANAR[name],
                    bit_depth=10 if ten else 8,
                    orientation=orientation,
                    frame=frame,
                )
                index += 1
        except av.error.FFmpegError as exc:
            raise DecodeError(
                f"{path}: decoding failed after {index} frames: {exc}", reason="decode_error", path=str(path)
            ) from exc
