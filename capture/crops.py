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

import math
from dataclasses import dataclass
from pathlib import Path

import av
import cv2
import numpy as np
import pyarrow as pa
import simplejpeg

from capture.decode import DecodedFrame, iter_frames
from capture.eyes import EyeFinder, FinderStats, shared_locator
from capture.measure import CropMeasures, measure_crop
from capture.records import CROP_IRIS_RADII, CROP_SCHEMA, EYES, LIMBUS_RADIUS_MM

DEFAULT_CROP_PX = 128
DEFAULT_JPEG_QUALITY = 90
_MARGIN_PX = 3  # extra stored pixels around the box so the bilinear warp never reads outside it

_SWS_COLORSPACE = {1: "ITU709", 4: "FCC", 5: "ITU601", 6: "ITU601", 7: "SMPTE240M", 9: "BT2020", 10: "BT2020"}


@dataclass(frozen=True)
class EyeCrop:
    """One eye crop: RGB uint8 (n, n, 3), luma float32 (n, n) in [0, 1], display orientation.

    ``crop_from_display`` is the 2x3 affine taking display pixel coordinates to crop pixel coordinates.
    """

    rgb: np.ndarray
    luma: np.ndarray
    crop_from_display: np.ndarray
    iris_radius_crop_px: float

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
    tagged = _SWS_COLORSPACE.get(int(frame.frame.colorspace or 2))
    if tagged:
        return tagged
    return "ITU709" if min(frame.frame.width, frame.frame.height) >= 720 else "ITU601"


def _color_range(frame: DecodedFrame) -> str:
    if frame.frame.format.name.startswith("yuvj") or int(frame.frame.color_range or 0) == 2:
        return "JPEG"
    return "MPEG"


def cut_crop(
    frame: DecodedFrame, x_px: float, y_px: float, radius_px: float, crop_px: int = DEFAULT_CROP_PX
) -> EyeCrop | None:
    """The eye crop around the iris at display (x_px, y_px) of radius ``radius_px``; None if out of frame."""
    orient = frame.orientation
    if radius_px <= 0 or not crop_box_in_frame(x_px, y_px, radius_px, orient.display_size):
        return None
    side = CROP_IRIS_RADII * radius_px
    step = side / crop_px  # display pixels per crop pixel
    # crop pixel (u, v) centre -> display (x, y): x = x_px + (u - (n - 1) / 2) * step
    c0 = (crop_px - 1) / 2
    display_from_crop = np.array([[step, 0, x_px - c0 * step], [0, step, y_px - c0 * step], [0, 0, 1.0]])
    stored_from_display = np.vstack([orient.stored_from_display_matrix(), [0, 0, 1]])
    stored_from_crop = stored_from_display @ display_from_crop
    corners = np.array(
        [
            [-0.5, -0.5, 1],
            [crop_px - 0.5, -0.5, 1],
            [-0.5, crop_px - 0.5, 1],
            [crop_px - 0.5, crop_px - 0.5, 1],
        ]
    )
    xy = corners @ stored_from_crop[:2].T
    luma = frame.planes[0]
    H, W = luma.shape
    # even-aligned box (4:2:0 chroma), height a multiple of 4 so PyAV's yuv420p array layout is exact
    x0 = max(0, (math.floor(xy[:, 0].min()) - _MARGIN_PX) // 2 * 2)
    y0 = max(0, (math.floor(xy[:, 1].min()) - _MARGIN_PX) // 2 * 2)
    x1 = min(W // 2 * 2, x0 + _round_up(math.ceil(xy[:, 0].max()) + _MARGIN_PX + 1 - x0, 2))
    y1 = min(H // 4 * 4, y0 + _round_up(math.ceil(xy[:, 1].max()) + _MARGIN_PX + 1 - y0, 4))
    if (y1 - y0) % 4:
        y0 = max(0, y1 - _round_up(y1 - y0, 4))
    bw, bh = x1 - x0, y1 - y0
    if bw < 2 or bh < 4 or bh % 4:
        return None
    box_rgb = _box_to_rgb(frame, x0, y0, bw, bh)
    box_from_crop = stored_from_crop.copy()
    box_from_crop[0, 2] -= x0
    box_from_crop[1, 2] -= y0
    M = box_from_crop[:2]
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    src_rgb, src_luma, M = box_rgb, _luma01(frame, luma[y0:y1, x0:x1]), M
    if step > 2.0:  # shrinking more than 2x: area-average first so the bilinear warp does not alias
        f = int(step // 2) * 2 if step >= 4 else 2
        src_rgb = cv2.resize(src_rgb, (bw // f, bh // f), interpolation=cv2.INTER_AREA)
        src_luma = cv2.resize(src_luma, (bw // f, bh // f), interpolation=cv2.INTER_AREA)
        S = np.array([[1 / f, 0, (1 / f - 1) / 2], [0, 1 / f, (1 / f - 1) / 2], [0, 0, 1]])
        M = (S @ np.vstack([M, [0, 0, 1]]))[:2]
    rgb = cv2.warpAffine(src_rgb, M, (crop_px, crop_px), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    lum = cv2.warpAffine(src_luma, M, (crop_px, crop_px), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    crop_from_display = np.linalg.inv(display_from_crop)[:2]
    return EyeCrop(rgb, lum, crop_from_display, crop_px / CROP_IRIS_RADII)


def _round_up(v: int, m: int) -> int:
    return -(-v // m) * m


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
) -> CropRows:
    """Decode ``video`` once: find both eyes per frame, cut, encode and measure their crops."""
    finder = EyeFinder(shared_locator(model_path), every_n=every_n)
    cols: dict[str, list] = {name: [] for name in CROP_SCHEMA.names}
    px_per_mm = crop_px_per_mm(crop_px)
    frames = crops = 0
    for frame in iter_frames(video, threads=decode_threads):
        found = finder.locate(frame)
        iod = found.inter_ocular_px
        for eye in EYES:
            st = found.eyes.get(eye)
            crop = cut_crop(frame, st.x_px, st.y_px, st.radius_px, crop_px) if st is not None else None
            m: CropMeasures | None = None
            jpeg = None
            if crop is not None:
                jpeg = encode_crop(crop.rgb, jpeg_quality)
                lids = (crop.to_crop(st.upper_lid), crop.to_crop(st.lower_lid))  # type: ignore[union-attr]
                m = measure_crop(crop.luma, lids)
                crops += 1
            row = {
                "take_id": take_id,
                "session_id": session_id,
                "frame_index": frame.index,
                "time_s": frame.time_s,
                "eye": eye,
                "face_found": found.face_found,
                "face_score": found.face_score,
                "eye_in_frame": crop is not None,
                "tracked": not found.detected,
                "iris_x_px": st.x_px if st else None,
                "iris_y_px": st.y_px if st else None,
                "iris_radius_px": st.radius_px if st else None,
                "inter_ocular_px": iod,
                "openness": st.openness if st else None,
                "blink_score": st.blink_score if st else None,
                "crop_jpeg": jpeg,
                "crop_px": crop_px if crop is not None else None,
                "crop_px_per_mm": px_per_mm if crop is not None else None,
                **_measure_columns(m),
            }
            for k, v in row.items():
                cols[k].append(v)
        frames += 1
    table = pa.Table.from_pydict(cols, schema=CROP_SCHEMA)
    return CropRows(table, frames, crops, finder.stats)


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
)
