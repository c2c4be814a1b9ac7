"""Cut eye crops from the decoded planes at full resolution, normalised by the iris radius.

A crop is square, centred on the iris, ``CROP_IRIS_RADII`` iris radii wide, resampled to ``crop_px`` so
every crop covers the same millimetres of eye whatever the distance. Only the crop's small box of the
planes is touched: it is colour-converted by swscale with the video's own matrix (BT.709 or BT.2020; an
untagged stream counts as BT.709 from 720 lines up, BT.601 below, as players do), then resampled by one
affine warp that also turns it into display orientation.

8-bit mapping of 10-bit video (HLG or PQ): code values are scaled linearly to 8 bits after the matrix
(swscale: 1023 -> 255, limited range expanded to full), with no tone mapping. The transfer curve stays
in the pixels, so an HLG crop looks like an SDR picture of the HLG signal (a little flat). The luma crop
used for measurements is the Y plane itself, mapped the same way to [0, 1].
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import av
import cv2
import numpy as np
import pyarrow as pa
import simplejpeg

from capture.decode import DecodedFrame, Segment, iter_frames, yuv420_to_rgb
from capture.eyes import EyeFinder, FinderStats, merged_stats, shared_locator
from capture.measure import CropMeasures, measure_crop
from capture.records import CROP_IRIS_RADII, CROP_SCHEMA, EYES, LIMBUS_RADIUS_MM, DecodeError

DEFAULT_CROP_PX = 128
DEFAULT_JPEG_QUALITY = 90
_MARGIN_PX = 3  # extra stored pixels around the box so the bilinear warp never reads outside it
NATIVE_MAX_PX = 160  # native-resolution patches larger than this are area-averaged down to it
DECODE_PREFETCH = 4  # frames decoded ahead of the eye locator on their own thread (capture.decode)


@dataclass(frozen=True)
class EyeCrop:
    """One eye crop: RGB uint8 (n, n, 3), luma float32 (n, n) in [0, 1], display orientation.

    ``crop_from_display`` is the 2x3 affine taking display pixel coordinates to crop pixel coordinates.
    ``native_luma`` is the same square at the video's own resolution (float32 in [0, 1], display
    orientation, at most NATIVE_MAX_PX across): sharpness is judged there, not on the resampled crop.
    """

    rgb: np.ndarray
    luma: np.ndarray
    crop_from_display: np.ndarray
    iris_radius_crop_px: float
    native_luma: np.ndarray | None = None

    @property
    def crop_px(self) -> int:
        return int(self.rgb.shape[0])

    def to_crop(self, pts_display: np.ndarray) -> np.ndarray:
        """(N, 2) display pixel coordinates -> crop pixel coordinates."""
        pts = np.asarray(pts_display, dtype=np.float64).reshape(-1, 2)
        return pts @ self.crop_from_display[:, :2].T + self.crop_from_display[:, 2]


def crop_px_per_mm(crop_px: int) -> float:
    """Crop pixels per millimetre of eye: the crop spans CROP_IRIS_RADII limbus radii of ~5.5 mm."""
    return crop_px / (CROP_IRIS_RADII * LIMBUS_RADIUS_MM)


def crop_box_in_frame(x_px: float, y_px: float, radius_px: float, display_size: tuple[int, int]) -> bool:
    """Whether the whole crop square around (x, y) lies inside the frame (display pixels)."""
    half = CROP_IRIS_RADII * radius_px / 2
    w, h = display_size
    return x_px - half >= -0.5 and y_px - half >= -0.5 and x_px + half <= w - 0.5 and y_px + half <= h - 0.5


def sws_colorspace(frame: DecodedFrame) -> str:
    return frame.sws_colorspace


def _color_range(frame: DecodedFrame) -> str:
    return frame.color_range


def cut_crop(
    frame: DecodedFrame, x_px: float, y_px: float, radius_px: float, crop_px: int = DEFAULT_CROP_PX
) -> EyeCrop | None:
    """The eye crop around the iris at display (x_px, y_px) of radius ``radius_px``; None if out of frame.

    The Y plane is warped to the crop and U, V to its half-size chroma grid (one affine map each that
    also turns stored into display orientation), then only the crop is colour-converted (swscale).
    """
    orient = frame.orientation
    if radius_px <= 0 or crop_px % 2 or not crop_box_in_frame(x_px, y_px, radius_px, orient.display_size):
        return None
    step = CROP_IRIS_RADII * radius_px / crop_px  # display pixels per crop pixel
    c0 = (crop_px - 1) / 2
    # crop (u, v) -> display: x = x_px + (u - c0) * step; display -> stored: the orientation's matrix
    (a, b, tx), (c, d, ty) = orient.stored_from_display_matrix().tolist()
    ox, oy = x_px - c0 * step, y_px - c0 * step
    m = (a * step, b * step, a * ox + b * oy + tx, c * step, d * step, c * ox + d * oy + ty)
    y, u, v = frame.planes
    H, W = y.shape
    half = 0.5 * crop_px * step + _MARGIN_PX
    sx, sy = orient.to_stored(x_px, y_px)
    x0, y0 = max(0, int(sx - half) & ~1), max(0, int(sy - half) & ~1)
    x1, y1 = min(W, int(sx + half) + 2), min(H, int(sy + half) + 2)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    if step > 2.0:  # shrinking more than 2x: area-average first so the bilinear warp does not alias
        return _cut_crop_small(frame, m, (x0, y0, x1, y1), crop_px, step, x_px, y_px)
    M = np.array([[m[0], m[1], m[2] - x0], [m[3], m[4], m[5] - y0]])
    yc = cv2.warpAffine(
        np.ascontiguousarray(y[y0:y1, x0:x1]),
        M,
        (crop_px, crop_px),
        flags=flags,
        borderMode=cv2.BORDER_REPLICATE,
    )
    # chroma sample (i, j) of 4:2:0 sits at luma (2i + 0.5, 2j + 0.5) (centred; phones' "left" siting is
    # a quarter pixel off, invisible in colour); crop chroma cell (p, q) covers crop pixels 2p..2p+1
    hx, hy = x0 >> 1, y0 >> 1
    Mc = np.array(
        [
            [m[0], m[1], 0.25 * (m[0] + m[1]) + 0.5 * m[2] - 0.25 - hx],
            [m[3], m[4], 0.25 * (m[3] + m[4]) + 0.5 * m[5] - 0.25 - hy],
        ]
    )  # chroma cell (p, q) is centred on crop pixel (2p + 0.5, 2q + 0.5): x_c = (x_s - 0.5) / 2
    n2 = crop_px // 2
    uv = [
        cv2.warpAffine(
            np.ascontiguousarray(p[hy : (y1 + 1) >> 1, hx : (x1 + 1) >> 1]),
            Mc,
            (n2, n2),
            flags=flags,
            borderMode=cv2.BORDER_REPLICATE,
        )
        for p in (u, v)
    ]
    rgb = _yuv_to_rgb(frame, yc, uv[0], uv[1])
    inv = 1.0 / step
    crop_from_display = np.array([[inv, 0.0, -ox * inv], [0.0, inv, -oy * inv]])
    native = _native_patch(frame, sx, sy, 0.5 * crop_px * step)
    return EyeCrop(rgb, _luma01(frame, yc), crop_from_display, crop_px / CROP_IRIS_RADII, native)


def _native_patch(frame: DecodedFrame, sx: float, sy: float, half: float) -> np.ndarray | None:
    """The crop's square at the video's own resolution, display orientation, float32 in [0, 1]."""
    y = frame.planes[0]
    h = int(half)
    x0, y0 = int(round(sx)) - h, int(round(sy)) - h
    if h < 4 or x0 < 0 or y0 < 0 or x0 + 2 * h + 1 > y.shape[1] or y0 + 2 * h + 1 > y.shape[0]:
        return None
    box = frame.orientation.to_display_image(y[y0 : y0 + 2 * h + 1, x0 : x0 + 2 * h + 1])
    if box.shape[0] > NATIVE_MAX_PX:
        box = cv2.resize(
            np.ascontiguousarray(box), (NATIVE_MAX_PX, NATIVE_MAX_PX), interpolation=cv2.INTER_AREA
        )
    return _luma01(frame, np.ascontiguousarray(box))


def _cut_crop_small(
    frame: DecodedFrame,
    m: tuple[float, ...],
    box: tuple[int, int, int, int],
    crop_px: int,
    step: float,
    x_px: float,
    y_px: float,
) -> EyeCrop:
    """The rare close-up eye (iris radius > ~100 px at 128 px crops): convert the box, area-average, warp."""
    x0, y0, x1, y1 = box
    x1, y1 = x0 + ((x1 - x0) & ~1), y0 + ((y1 - y0) & ~3)
    bw, bh = x1 - x0, y1 - y0
    rgb_box = _box_to_rgb(frame, x0, y0, bw, bh)
    luma_box = _luma01(frame, frame.planes[0][y0:y1, x0:x1])
    f = int(step // 2) * 2 if step >= 4 else 2
    rgb_box = cv2.resize(rgb_box, (bw // f, bh // f), interpolation=cv2.INTER_AREA)
    luma_box = cv2.resize(luma_box, (bw // f, bh // f), interpolation=cv2.INTER_AREA)
    # box pixel -> area-averaged pixel: (p - (f - 1) / 2) / f
    M = np.array([[m[0], m[1], m[2] - x0 - (f - 1) / 2], [m[3], m[4], m[5] - y0 - (f - 1) / 2]]) / f
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    rgb = cv2.warpAffine(rgb_box, M, (crop_px, crop_px), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    lum = cv2.warpAffine(luma_box, M, (crop_px, crop_px), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    c0, inv = (crop_px - 1) / 2, 1.0 / step
    crop_from_display = np.array([[inv, 0.0, c0 - x_px * inv], [0.0, inv, c0 - y_px * inv]])
    return EyeCrop(rgb, lum, crop_from_display, crop_px / CROP_IRIS_RADII)


def _round_up(v: int, m: int) -> int:
    return -(-v // m) * m


def _yuv_to_rgb(frame: DecodedFrame, y: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return yuv420_to_rgb(frame, y, u, v)


def _box_to_rgb(frame: DecodedFrame, x0: int, y0: int, bw: int, bh: int) -> np.ndarray:
    """Colour-convert one box of the planes with swscale and the stream's own matrix and range."""
    y, u, v = frame.planes
    sx, sy = frame.chroma_shift
    yb = y[y0 : y0 + bh, x0 : x0 + bw]
    ub = u[y0 >> sy : (y0 + bh) >> sy, x0 >> sx : (x0 + bw) >> sx]
    vb = v[y0 >> sy : (y0 + bh) >> sy, x0 >> sx : (x0 + bw) >> sx]
    fmt = "yuv420p10le" if frame.bit_depth == 10 else "yuv420p"
    arr = np.concatenate([yb.reshape(-1), ub.reshape(-1), vb.reshape(-1)]).reshape(bh * 3 // 2, bw)
    box = av.VideoFrame.from_ndarray(arr, format=fmt)
    out = box.reformat(
        format="rgb24",
        src_colorspace=sws_colorspace(frame),
        src_color_range=_color_range(frame),
        dst_color_range="JPEG",
    )
    return out.to_ndarray()


def _luma01(frame: DecodedFrame, y: np.ndarray) -> np.ndarray:
    """Y code values -> [0, 1] float32 (limited range: 16..235 or 64..940 map to 0..1)."""
    if _color_range(frame) == "JPEG":
        lo, hi = 0.0, float(frame.max_value)
    else:
        k = 1 << (frame.bit_depth - 8)
        lo, hi = 16.0 * k, 235.0 * k
    return np.clip((y.astype(np.float32) - lo) / (hi - lo), 0.0, 1.0)


def encode_crop(rgb: np.ndarray, quality: int = DEFAULT_JPEG_QUALITY) -> bytes:
    """Baseline JPEG of an RGB uint8 crop (simplejpeg: the fastest encoder here)."""
    return simplejpeg.encode_jpeg(np.ascontiguousarray(rgb), quality=quality, colorspace="RGB")


def decode_crop(jpeg: bytes) -> np.ndarray:
    """RGB uint8 (n, n, 3) from a stored crop."""
    return simplejpeg.decode_jpeg(jpeg, colorspace="RGB")


@dataclass(frozen=True)
class CropRows:
    """A take's CROP_SCHEMA table (two rows per frame, one per eye) and counts for the outcome."""

    table: pa.Table
    frames: int
    crops: int
    finder_stats: FinderStats


def crop_video(
    video: Path | str,
    take_id: str,
    session_id: str,
    *,
    every_n: int = 30,
    crop_px: int = DEFAULT_CROP_PX,
    jpeg_quality: int = DEFAULT_JPEG_QUALITY,
    model_path: str | None = None,
    decode_threads: int = 0,
    prefetch: int = DECODE_PREFETCH,
    segments: Sequence[Segment] = (),
    interpolate_blinks: bool = False,
    mirror: bool = False,
) -> CropRows:
    """Decode ``video`` once: find both eyes per frame, cut, encode and measure their crops.

    With two or more ``segments`` (:func:`capture.decode.plan_segments`), each is decoded and located on
    a thread of its own, with its own decoder, eye locator and tracker, started afresh at its keyframe as
    at a take's start; the rows come back in frame order. The frames before the first cut are located
    exactly as without segments. ``interpolate_blinks``: see :meth:`capture.eyes.EyeFinder.locate_all`;
    ``mirror``: the pixels are mirrored without the display matrix saying so (:func:`capture.decode.iter_frames`).
    Sets OpenCV to one thread for this process: its small per-crop operations only lose time to thread
    hand-offs while the decoders keep the cores busy.
    """
    cv2.setNumThreads(1)
    parts = list(segments) if len(segments) > 1 else [None]

    def run(slot: int, segment: Segment | None) -> _SegmentRows:
        finder = EyeFinder(shared_locator(model_path, slot), every_n=every_n)
        frames = iter_frames(video, threads=decode_threads, prefetch=prefetch, segment=segment, mirror=mirror)
        done = _crop_frames(frames, finder, crop_px, jpeg_quality, interpolate_blinks)
        if segment is not None and segment.stop_pts is not None and done.frames != segment.frames:
            raise DecodeError(
                f"{video}: truncated: frames {segment.start_index}-{segment.stop_index - 1} decoded "
                f"{done.frames} of {segment.frames} frames",
                reason="truncated",
                path=str(video),
            )
        return done

    if len(parts) == 1:
        results = [run(0, parts[0])]
    else:  # PyAV, MediaPipe, OpenCV and simplejpeg release the GIL: threads use the cores as processes would
        with ThreadPoolExecutor(max_workers=len(parts), thread_name_prefix="segment") as pool:
            futures = [pool.submit(run, slot, seg) for slot, seg in enumerate(parts)]
            results = [f.result() for f in futures]
    rows = [r for done in results for r in done.rows]
    n = len(rows)
    cols: dict[str, list] = {"take_id": [take_id] * n, "session_id": [session_id] * n}
    for name, values in zip(_ROW_COLUMNS, zip(*rows, strict=True) if rows else [()] * len(_ROW_COLUMNS)):
        cols[name] = list(values)
    cols["crop_jpeg"] = [j for done in results for j in done.jpegs]
    per_crop = [_measure_columns(m) for done in results for m in done.measures]
    for name in _MEASURE_COLUMNS:
        cols[name] = [m[name] for m in per_crop]
    cols = {name: cols[name] for name in CROP_SCHEMA.names}
    table = pa.Table.from_pydict(cols, schema=CROP_SCHEMA)
    return CropRows(
        table,
        sum(d.frames for d in results),
        sum(d.crops for d in results),
        merged_stats([d.finder_stats for d in results]),
    )


@dataclass
class _SegmentRows:
    """One decoder's rows (tuples in _ROW_COLUMNS order), JPEGs and measurements, and its counts."""

    rows: list[tuple]
    jpegs: list[bytes | None]
    measures: list[CropMeasures | None]
    frames: int
    crops: int
    finder_stats: FinderStats


def _crop_frames(
    decoded: Iterator[DecodedFrame], finder: EyeFinder, crop_px: int, jpeg_quality: int, interpolate: bool
) -> _SegmentRows:
    """Both eyes of every frame of ``decoded``: located (``interpolate``: EyeFinder.locate_all's), cut,
    encoded and measured."""
    px_per_mm = crop_px_per_mm(crop_px)
    frames = crops = 0
    # one tuple per row in _ROW_COLUMNS order (a dict per row cost ~0.3 ms a frame); JPEG and measurements
    # are filled in by row index when they come back
    rows: list[tuple] = []
    jpegs: list[bytes | None] = []
    measures: list[CropMeasures | None] = []
    # JPEG and measurements run on a helper thread (OpenCV and simplejpeg release the GIL), so they use
    # cycles the decoder leaves idle instead of holding up the next frame; one task a frame (a task per
    # crop cost ~70 us of hand-over each), at most _PENDING frames wait.
    finishing: list[tuple[list[int], Future[list[tuple[bytes, CropMeasures]]]]] = []
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="crop-finish") as pool:
        for frame, found in finder.locate_all(decoded, interpolate):
            iod = found.inter_ocular_px
            tracked = not found.detected
            cut_rows: list[int] = []
            cut_crops: list[tuple[EyeCrop, tuple[np.ndarray, np.ndarray]]] = []
            for eye in EYES:
                st = found.eyes.get(eye)
                crop = cut_crop(frame, st.x_px, st.y_px, st.radius_px, crop_px) if st is not None else None
                if crop is not None and st is not None:
                    cut_rows.append(len(rows))
                    cut_crops.append((crop, (crop.to_crop(st.upper_lid), crop.to_crop(st.lower_lid))))
                    crops += 1
                cut = crop is not None
                if st is None:
                    rows.append(
                        (frame.index, frame.time_s, eye, found.face_found, found.face_score, cut, tracked)
                        + (None,) * 3
                        + (iod, None, None, None, None, None)
                    )
                else:
                    rows.append(
                        (frame.index, frame.time_s, eye, found.face_found, found.face_score, cut, tracked)
                        + (st.x_px, st.y_px, st.radius_px, iod, st.openness, st.blink_score, st.fitted)
                        + ((crop_px, px_per_mm) if cut else (None, None))
                    )
                jpegs.append(None)
                measures.append(None)
            if cut_crops:
                finishing.append((cut_rows, pool.submit(_finish_crops, cut_crops, jpeg_quality)))
                if len(finishing) >= _PENDING and not finishing[-_PENDING][1].done():
                    finishing[-_PENDING][1].result()  # bound the crops held in memory
            frames += 1
        for indices, fut in finishing:
            for i, (jpeg, measured) in zip(indices, fut.result(), strict=True):
                jpegs[i], measures[i] = jpeg, measured
    return _SegmentRows(rows, jpegs, measures, frames, crops, finder.stats)


_PENDING = 32  # frames (two crops each)
_ROW_COLUMNS = (
    "frame_index",
    "time_s",
    "eye",
    "face_found",
    "face_score",
    "eye_in_frame",
    "tracked",
    "iris_x_px",
    "iris_y_px",
    "iris_radius_px",
    "inter_ocular_px",
    "openness",
    "blink_score",
    "iris_fitted",
    "crop_px",
    "crop_px_per_mm",
)


def _finish_crops(
    crops: list[tuple[EyeCrop, tuple[np.ndarray, np.ndarray]]], quality: int
) -> list[tuple[bytes, CropMeasures]]:
    """JPEG and measurements of one frame's crops, each with its lids in crop pixels."""
    return [
        (encode_crop(crop.rgb, quality), measure_crop(crop.luma, lids, native=crop.native_luma))
        for crop, lids in crops
    ]


def _measure_columns(m: CropMeasures | None) -> dict[str, object]:
    if m is None:
        return {k: None for k in _MEASURE_COLUMNS}
    return {
        "sharpness": m.sharpness,
        "motion_blur": m.motion_blur,
        "exposure_over": m.exposure_over,
        "exposure_under": m.exposure_under,
        "mean_luma": m.mean_luma,
        "spot_present": m.spot_present,
        "spot_area_px": m.spot_area_px if m.spot_present else 0.0,
        "spot_cx_px": m.spot_cx_px,
        "spot_cy_px": m.spot_cy_px,
        "spot_bbox": list(m.spot_bbox) if m.spot_bbox else None,
        "spot_under_lid": m.spot_under_lid,
        "spot_edge_cut": m.spot_edge_cut,
        "spot_hidden": m.spot_hidden,
        "edge_steepness": list(m.edge_steepness) if m.edge_steepness else None,
    }


_MEASURE_COLUMNS = (
    "sharpness",
    "motion_blur",
    "exposure_over",
    "exposure_under",
    "mean_luma",
    "spot_present",
    "spot_area_px",
    "spot_cx_px",
    "spot_cy_px",
    "spot_bbox",
    "spot_under_lid",
    "spot_edge_cut",
    "spot_hidden",
    "edge_steepness",
)
