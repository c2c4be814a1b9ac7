"""One take in Rerun: selfie frames, both eye crops with iris and spot drawn over them, validity over time.

Entities (under ``takes/<take_id>/``, on the timelines ``frame`` (video frame index) and ``time``):

* ``frame``: the selfie frame, re-encoded to a small JPEG (never raw 4K pixels), every Nth frame;
  ``frame/iris``: both detected irises as circles, scaled to the logged frame.
* ``eyes/<eye>/crop``: ingest's own JPEG crop, every frame; ``eyes/<eye>/iris`` (circle) and
  ``eyes/<eye>/spot`` (box and centre) drawn in crop pixels.
* ``validity/<eye>/valid`` (1 valid, 0 not) and ``validity/<eye>/<reason>`` (labelling's scores);
  ``measures/<eye>/<name>`` (ingest's measurements); ``reasons``: why each invalid frame is invalid.
* ``info``: a short markdown card (static).

Everything per frame goes out with ``send_columns`` in batches of ``RecordingOptions.batch_rows`` rows, so
neither this process nor the recording ever holds a video's worth of pixels.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import rerun as rr

from capture import display_orientation
from capture.records import CROP_IRIS_RADII, CaptureError
from inspection.recording import InspectionError, RecordingOptions

log = logging.getLogger(__name__)

TAKES = "takes"
EYE_COLOURS = {"left": (40, 200, 255), "right": (255, 80, 200)}
MEASURES = ("sharpness", "openness", "spot_area_px", "mean_luma")
CIRCLE_SEGMENTS = 40


def _palette(i: int) -> tuple[int, int, int]:
    """Distinct colours for the reason scores (matplotlib's tab10)."""
    tab10 = [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
    ]
    return tab10[i % len(tab10)]


def take_root(take_id: str, root: str = TAKES) -> str:
    """Entity path of a take (take ids carry '+', which entity paths must escape)."""
    return f"{root}/{rr.escape_entity_path_part(take_id)}"


@dataclass(frozen=True)
class EncodedFrame:
    """One selfie frame re-encoded for the viewer; ``scale`` maps full-resolution pixels to its pixels."""

    frame_index: int
    time_s: float
    jpeg: bytes
    width_px: int
    height_px: int
    scale: float


def encoded_frames(video: Path, options: RecordingOptions, mirror: bool = False) -> Iterator[EncodedFrame]:
    """Decode ``video`` with PyAV and yield every ``frame_step``-th frame as a resized JPEG.

    Frames are resized by swscale before they become arrays, so memory holds one small frame at a time;
    the display matrix's rotation and mirror are applied to the small frame (coordinates are in display
    orientation, capture.display_orientation); ``mirror``: the session declares its selfies mirrored
    (``phone.selfies_mirrored``), so the frames are flipped back as ingest flips them.
    """
    import av
    import simplejpeg

    try:
        container = av.open(str(video))
    except (av.error.FFmpegError, OSError) as exc:
        raise InspectionError(f"{video}: cannot open the video: {exc}") from exc
    with container:
        if not container.streams.video:
            raise InspectionError(f"{video}: has no video stream")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        try:
            for index, frame in enumerate(container.decode(stream)):
                if options.max_frames is not None and index >= options.max_frames:
                    break
                if index % options.frame_step:
                    continue
                orientation = display_orientation(frame, video, mirror)
                quarter = orientation.k % 2 == 1
                disp_w, disp_h = (frame.height, frame.width) if quarter else (frame.width, frame.height)
                out_w = min(options.frame_width_px, disp_w) // 2 * 2
                out_h = max(2, int(round(disp_h * out_w / disp_w)) // 2 * 2)
                small_w, small_h = (out_h, out_w) if quarter else (out_w, out_h)
                rgb: np.ndarray = frame.reformat(width=small_w, height=small_h, format="rgb24").to_ndarray()
                if orientation.k or orientation.mirrored:
                    rgb = np.ascontiguousarray(orientation.to_display_image(rgb))
                jpeg = simplejpeg.encode_jpeg(rgb, quality=options.jpeg_quality, colorspace="RGB")
                time_s = (
                    float(frame.time) if frame.time is not None else index / float(stream.guessed_rate or 30)
                )
                yield EncodedFrame(index, time_s, jpeg, out_w, out_h, out_w / disp_w)
        except av.error.FFmpegError as exc:
            raise InspectionError(f"{video}: decoding failed: {exc}") from exc
        except CaptureError as exc:
            raise InspectionError(str(exc)) from exc


def circle(cx: float, cy: float, r: float) -> np.ndarray:
    """A closed polyline approximating a circle, shape (CIRCLE_SEGMENTS + 1, 2)."""
    t = np.linspace(0, 2 * math.pi, CIRCLE_SEGMENTS + 1)
    return np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], axis=1).astype(np.float32)


def _indexes(frames: Sequence[int], times: Sequence[float]) -> list[rr.TimeColumn]:
    return [
        rr.TimeColumn("frame", sequence=np.asarray(frames, dtype=np.int64)),
        rr.TimeColumn("time", duration=np.asarray(times, dtype=np.float64)),
    ]


def _batches(n: int, size: int) -> Iterator[slice]:
    for start in range(0, n, size):
        yield slice(start, min(n, start + size))


def _column(table: pa.Table, name: str) -> list[Any]:
    return table.column(name).to_pylist() if name in table.column_names else [None] * table.num_rows


def log_frames(
    rec: rr.RecordingStream,
    take_id: str,
    video: Path,
    options: RecordingOptions,
    crops: pa.Table | None = None,
    *,
    root: str = TAKES,
    mirror: bool = False,
) -> int:
    """Log the selfie frames of one take (and the irises over them); returns how many frames were logged.
    ``mirror``: see :func:`encoded_frames`."""
    base = take_root(take_id, root)
    irises: dict[int, list[tuple[str, float, float, float]]] = {}
    if crops is not None and crops.num_rows:
        for fi, eye, x, y, r in zip(
            _column(crops, "frame_index"),
            _column(crops, "eye"),
            _column(crops, "iris_x_px"),
            _column(crops, "iris_y_px"),
            _column(crops, "iris_radius_px"),
        ):
            if None not in (x, y, r):
                irises.setdefault(int(fi), []).append((str(eye), float(x), float(y), float(r)))
    count = 0
    pending: list[EncodedFrame] = []

    def flush() -> None:
        if not pending:
            return
        idx = _indexes([f.frame_index for f in pending], [f.time_s for f in pending])
        rec.send_columns(
            f"{base}/frame",
            indexes=idx,
            columns=rr.EncodedImage.columns(
                blob=[f.jpeg for f in pending], media_type=["image/jpeg"] * len(pending)
            ),
        )
        strips, colours, lengths = [], [], []
        with_iris = [f for f in pending if f.frame_index in irises]
        for f in with_iris:
            eyes = irises[f.frame_index]
            lengths.append(len(eyes))
            for eye, x, y, r in eyes:
                strips.append(circle(x * f.scale, y * f.scale, r * f.scale))
                colours.append(EYE_COLOURS.get(eye, (255, 255, 255)))
        if with_iris:
            rec.send_columns(
                f"{base}/frame/iris",
                indexes=_indexes([f.frame_index for f in with_iris], [f.time_s for f in with_iris]),
                columns=rr.LineStrips2D.columns(strips=strips, colors=colours).partition(lengths),
            )
        pending.clear()

    frames: Iterator[EncodedFrame] = encoded_frames(video, options, mirror)
    bar: Any = None
    if options.progress:
        from tqdm import tqdm

        bar = tqdm(desc=f"{take_id} frames", unit="frame", leave=False)
    try:
        for frame in frames:
            pending.append(frame)
            count += 1
            if bar is not None:
                bar.update(1)
            if len(pending) >= options.batch_rows:
                flush()
        flush()
    finally:
        if bar is not None:
            bar.close()
    return count


def log_crops(
    rec: rr.RecordingStream,
    take_id: str,
    crops: pa.Table,
    options: RecordingOptions,
    *,
    root: str = TAKES,
    iris_radii_per_crop: float = CROP_IRIS_RADII,
) -> dict[str, int]:
    """Log both eyes' crops (ingest's JPEGs as they are), irises, spots and measures; returns crops per eye."""
    base = take_root(take_id, root)
    counts: dict[str, int] = {}
    for eye in sorted(set(_column(crops, "eye"))):
        sub = crops.filter(pc.equal(crops.column("eye"), eye))
        sub = sub.sort_by("frame_index")
        frames = [int(v) for v in _column(sub, "frame_index")]
        times = [float(v) for v in _column(sub, "time_s")]
        jpegs = _column(sub, "crop_jpeg")
        crop_px = _column(sub, "crop_px")
        present = [i for i, j in enumerate(jpegs) if j]
        counts[str(eye)] = len(present)
        eye_path = f"{base}/eyes/{eye}"
        colour = EYE_COLOURS.get(str(eye), (255, 255, 255))
        for part in _batches(len(present), options.batch_rows):
            rows = present[part]
            rec.send_columns(
                f"{eye_path}/crop",
                indexes=_indexes([frames[i] for i in rows], [times[i] for i in rows]),
                columns=rr.EncodedImage.columns(
                    blob=[jpegs[i] for i in rows], media_type=["image/jpeg"] * len(rows)
                ),
            )
            # The crop is centred on the iris and spans `iris_radii_per_crop` radii (capture.records).
            sizes = [float(crop_px[i] or 0) for i in rows]
            rec.send_columns(
                f"{eye_path}/iris",
                indexes=_indexes([frames[i] for i in rows], [times[i] for i in rows]),
                columns=rr.LineStrips2D.columns(
                    strips=[circle(s / 2, s / 2, s / iris_radii_per_crop) for s in sizes],
                    colors=[colour] * len(rows),
                ),
            )
        _log_spots(rec, eye_path, sub, frames, times, options)
        for name in MEASURES:
            values = _column(sub, name)
            keep = [i for i, v in enumerate(values) if v is not None and math.isfinite(v)]
            if keep:
                rec.send_columns(
                    f"{base}/measures/{eye}/{name}",
                    indexes=_indexes([frames[i] for i in keep], [times[i] for i in keep]),
                    columns=rr.Scalars.columns(scalars=np.asarray([values[i] for i in keep], np.float64)),
                )
    return counts


def _log_spots(
    rec: rr.RecordingStream,
    eye_path: str,
    sub: pa.Table,
    frames: list[int],
    times: list[float],
    options: RecordingOptions,
) -> None:
    present = _column(sub, "spot_present")
    bbox = _column(sub, "spot_bbox")
    cx, cy = _column(sub, "spot_cx_px"), _column(sub, "spot_cy_px")
    rows = [i for i, p in enumerate(present) if p and bbox[i] is not None]
    for part in _batches(len(rows), options.batch_rows):
        chunk = rows[part]
        boxes = np.asarray([bbox[i] for i in chunk], dtype=np.float32).reshape(-1, 4)
        rec.send_columns(
            f"{eye_path}/spot",
            indexes=_indexes([frames[i] for i in chunk], [times[i] for i in chunk]),
            columns=[
                *rr.Boxes2D.columns(
                    centers=(boxes[:, :2] + boxes[:, 2:]) / 2,
                    half_sizes=(boxes[:, 2:] - boxes[:, :2]) / 2,
                    colors=[(255, 230, 0)] * len(chunk),
                ),
                *rr.Points2D.columns(
                    positions=[(cx[i] or 0.0, cy[i] or 0.0) for i in chunk],
                    radii=[1.5] * len(chunk),
                    colors=[(255, 230, 0)] * len(chunk),
                ),
            ],
        )


def log_validity(
    rec: rr.RecordingStream,
    take_id: str,
    labels: pa.Table,
    options: RecordingOptions,
    *,
    root: str = TAKES,
) -> dict[str, float]:
    """Log labelling's valid flag and reason scores as series, and reasons as text; returns valid share per eye."""
    base = take_root(take_id, root)
    score_names = [n for n in labels.column_names if n.startswith("score_")]
    shares: dict[str, float] = {}
    reason_rows: list[tuple[int, float, str]] = []
    for eye in sorted(set(_column(labels, "eye"))):
        sub = labels.filter(pc.equal(labels.column("eye"), eye)).sort_by("frame_index")
        frames = [int(v) for v in _column(sub, "frame_index")]
        times = [float(v) if v is not None else 0.0 for v in _column(sub, "time_s")]
        valid = np.asarray(_column(sub, "valid"), dtype=bool)
        shares[str(eye)] = float(valid.mean()) if valid.size else float("nan")
        series = {"valid": valid.astype(np.float64)}
        for name in score_names:
            series[name.removeprefix("score_")] = np.asarray(
                [v if v is not None else np.nan for v in _column(sub, name)], dtype=np.float64
            )
        for k, name in enumerate(series):
            colour = EYE_COLOURS.get(str(eye), (255, 255, 255)) if name == "valid" else _palette(k - 1)
            rec.log(
                f"{base}/validity/{eye}/{name}",
                rr.SeriesLines(
                    colors=[colour], names=[f"{eye} {name}"], widths=[2.0 if name == "valid" else 1.0]
                ),
                static=True,
            )
        for part in _batches(len(frames), options.batch_rows):
            idx = _indexes(frames[part], times[part])
            for name, values in series.items():
                rec.send_columns(
                    f"{base}/validity/{eye}/{name}",
                    indexes=idx,
                    columns=rr.Scalars.columns(scalars=values[part]),
                )
        reasons = _column(sub, "reasons")
        for i, r in enumerate(reasons):
            if not valid[i]:
                reason_rows.append((frames[i], times[i], f"{eye}: {', '.join(r or []) or 'invalid'}"))
    reason_rows.sort()
    for part in _batches(len(reason_rows), options.batch_rows):
        chunk = reason_rows[part]
        rec.send_columns(
            f"{base}/reasons",
            indexes=_indexes([c[0] for c in chunk], [c[1] for c in chunk]),
            columns=rr.TextLog.columns(text=[c[2] for c in chunk], level=["WARN"] * len(chunk)),
        )
    return shares


def take_card(take_id: str, take_row: dict[str, Any] | None, shares: dict[str, float], frames: int) -> str:
    """Markdown summary of a take for the viewer."""
    lines = [f"## {take_id}"]
    if take_row:
        lines += [
            f"- subject **{take_row.get('subject')}**, {float(take_row.get('height_m') or 0):.2f} m; "
            f"field {take_row.get('field')}, R({take_row.get('region_row')}, {take_row.get('region_col')}), "
            f"position {take_row.get('position')}",
            f"- head pose yaw {take_row.get('yaw_deg')}°, pitch {take_row.get('pitch_deg')}°",
            f"- video {take_row.get('codec')} {take_row.get('width')}x{take_row.get('height')} "
            f"at {take_row.get('fps')} fps, {take_row.get('frame_count')} frames",
            f"- phone pose: {'ok' if take_row.get('phone_pose_ok') else 'unknown'}"
            + (f" ({take_row.get('phone_pose_reason')})" if take_row.get("phone_pose_reason") else ""),
            f"- ingest status: {take_row.get('status')}"
            + (f" ({take_row.get('error')})" if take_row.get("error") else ""),
        ]
    for eye, share in sorted(shares.items()):
        lines.append(f"- valid share, {eye} eye: {share:.1%}")
    lines.append(f"- selfie frames in this recording: {frames}")
    return "\n".join(lines)
