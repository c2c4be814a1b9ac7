"""Cheap per-crop measurements that labelling turns into validity (definitions in docs/ingest.md).

All work on the luma crop (float32 in [0, 1], display orientation, iris centred, limbus radius
``crop_px / CROP_IRIS_RADII``) and cost well under a millisecond. Scores are ratios, so they do not
depend on how bright the scene is.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from capture.records import CROP_IRIS_RADII

REBLUR_TAPS = 9  # Crete-Roffet et al. 2007: re-blur with a 9-tap box filter
NOISE_SIGMA_PX = 1.0  # Gaussian pre-smoothing (native pixels) so noise does not count as sharp detail
OVER_LEVEL = 0.98  # luma at or above: saturated
UNDER_LEVEL = 0.02  # luma at or below: crushed to black
SPOT_MIN_CONTRAST = 0.35  # (peak - cornea mean) / peak: how far the spot must stand above its cornea
SPOT_DISC = 0.97  # the spot is searched within this share of the limbus radius (the sclera starts beyond)
SPOT_LEVEL_DISC = 0.75  # the cornea's own level: mean luma within this share of the limbus radius
SPOT_OVER_SCLERA = 0.05  # the spot's peak must outshine the mean sclera beside the iris by this much
EDGE_TOL_PX = 1.0  # a spot boundary pixel this close to the search disc's rim lies on the cornea's edge
LID_TOL_PX = 2.0  # ... or this close to (or beyond) the eyelid margin lies on the lid


@dataclass(frozen=True)
class CropMeasures:
    """Measurements of one crop; spot fields are None when there is no spot (lid share also when no lids)."""

    sharpness: float
    motion_blur: float
    exposure_over: float
    exposure_under: float
    mean_luma: float
    spot_present: bool
    spot_area_px: float | None = None
    spot_cx_px: float | None = None
    spot_cy_px: float | None = None
    spot_bbox: tuple[float, float, float, float] | None = None
    spot_under_lid: float | None = None
    spot_edge_cut: float | None = None


def _directional_kernels(taps: int) -> list[tuple[np.ndarray, tuple[int, int]]]:
    """(re-blur kernel, unit step) for 0, 90, 45 and 135 degrees."""
    h = np.full((1, taps), 1.0 / taps, np.float32)
    d = np.eye(taps, dtype=np.float32) / taps
    return [(h, (1, 0)), (h.T.copy(), (0, 1)), (d, (1, 1)), (np.fliplr(d).copy(), (-1, 1))]


_KERNELS = _directional_kernels(REBLUR_TAPS)


def _pair(img: np.ndarray, step: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Two aligned views of ``img`` one ``step`` apart (for neighbour differences)."""
    dx, dy = step
    h, w = img.shape
    a = img[max(dy, 0) : h + min(dy, 0), max(dx, 0) : w + min(dx, 0)]
    b = img[max(-dy, 0) : h + min(-dy, 0), max(-dx, 0) : w + min(-dx, 0)]
    return a, b


def directional_sharpness(luma: np.ndarray) -> np.ndarray:
    """Re-blur sharpness along 0, 90, 45, 135 degrees, each in [0, 1].

    For each direction: the share of the image's neighbour differences that a 9-tap box blur along that
    direction removes (Crete-Roffet, Dolmiere, Ladret and Nicolas, 2007). A sharp edge loses most of its
    difference when blurred (high), an already blurred one little (low). Contrast and brightness cancel.
    """
    out = np.zeros(4, np.float64)
    for i, (k, step) in enumerate(_KERNELS):
        blurred = cv2.filter2D(luma, cv2.CV_32F, k, borderType=cv2.BORDER_REFLECT)
        d_img = cv2.absdiff(*_pair(luma, step))
        d_blur = cv2.absdiff(*_pair(blurred, step))
        total = cv2.sumElems(d_img)[0]
        removed = cv2.max(cv2.subtract(d_img, d_blur), 0.0)  # type: ignore[call-overload]
        kept = cv2.sumElems(removed)[0]
        out[i] = kept / total if total > 1e-9 else 0.0
    return out


def motion_blur_score(sharp: np.ndarray) -> float:
    """Directional blur: how much sharper the crop is across one direction than along it, in [0, 1].

    Compares perpendicular pairs only (0 vs 90, 45 vs 135 degrees), so the diagonals' longer steps do not
    count as anisotropy; defocus blurs all directions alike and scores near 0.
    """
    best = 0.0
    for a, b in ((sharp[0], sharp[1]), (sharp[2], sharp[3])):
        top = max(a, b)
        if top > 1e-9:
            best = max(best, abs(a - b) / top)
    return float(best)


@functools.lru_cache(maxsize=8)
def _geometry(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, slice]:
    """Masks of an n-px crop: spot search disc, cornea level disc, sclera band (all uint8), the radial
    distance map, and the central square used for sharpness."""
    c = (n - 1) / 2
    r = n / CROP_IRIS_RADII
    yy, xx = np.mgrid[0:n, 0:n]
    rho = np.hypot(xx - c, yy - c).astype(np.float32)
    disc = (rho <= r * SPOT_DISC).astype(np.uint8)
    level = (rho <= r * SPOT_LEVEL_DISC).astype(np.uint8)
    sclera = ((rho >= 1.08 * r) & (np.abs(yy - c) <= 0.4 * r)).astype(np.uint8)
    lo = max(0, int(round(c - r)))
    return disc, level, sclera, rho, slice(lo, n - lo)


def measure_crop(
    luma: np.ndarray,
    lids_crop_px: tuple[np.ndarray, np.ndarray] | None = None,
    native: np.ndarray | None = None,
) -> CropMeasures:
    """Measure a luma crop (n, n) float32; ``lids_crop_px`` = (upper, lower) lid polylines in crop pixels.

    Sharpness and motion blur use the central square one limbus diameter wide (iris, spot and lid
    margins) of ``native``, the same square at the video's own resolution, when given (a crop upsampled
    from a small eye is smooth whatever the blur); else of the crop. Exposure and mean luma use the whole
    crop; the spot is searched within the limbus circle.
    """
    n = luma.shape[0]
    disc, level_disc, sclera, rho, centre = _geometry(n)
    if native is not None and native.shape[0] >= 12:
        _, _, _, _, ncentre = _geometry(native.shape[0])
        patch = native[ncentre, ncentre]
    else:
        patch = luma[centre, centre]
    # sensor noise is the sharpest thing in a blurred frame: take it out before judging edges
    sharp = directional_sharpness(cv2.GaussianBlur(np.ascontiguousarray(patch), (0, 0), NOISE_SIGMA_PX))
    base = CropMeasures(
        sharpness=float(sharp.min()),
        motion_blur=motion_blur_score(sharp),
        exposure_over=float(np.count_nonzero(luma >= OVER_LEVEL)) / luma.size,
        exposure_under=float(np.count_nonzero(luma <= UNDER_LEVEL)) / luma.size,
        mean_luma=float(cv2.mean(luma)[0]),
        spot_present=False,
    )
    level = cv2.mean(luma, mask=level_disc)[0]
    _, peak, _, peak_xy = cv2.minMaxLoc(luma, mask=disc)
    if peak <= 0 or (peak - level) / peak < SPOT_MIN_CONTRAST:
        return base
    if peak < cv2.mean(luma, mask=sclera)[0] + SPOT_OVER_SCLERA:
        return base  # nothing on the cornea outshines the white of the eye: no reflection of a light
    thr = level + 0.5 * (peak - level)  # half way from the cornea's own level to the spot's peak
    mask = cv2.bitwise_and((luma >= thr).view(np.uint8), disc)
    x, y, w, h = cv2.boundingRect(mask)
    roi = (slice(max(y - 1, 0), y + h + 1), slice(max(x - 1, 0), x + w + 1))
    oy, ox = roi[0].start, roi[1].start
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask[roi], connectivity=8)
    best = labels[peak_xy[1] - oy, peak_xy[0] - ox]  # the blob that holds the brightest pixel
    if best == 0:
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    blob = (labels == best).view(np.uint8) if labels.dtype == np.uint8 else (labels == best).astype(np.uint8)
    ys, xs = np.nonzero(blob)
    weight = luma[roi][ys, xs] - thr + 1e-3
    cx = float(np.dot(xs, weight) / weight.sum()) + ox
    cy = float(np.dot(ys, weight) / weight.sum()) + oy
    bbox = (float(xs.min() + ox), float(ys.min() + oy), float(xs.max() + ox + 1), float(ys.max() + oy + 1))
    edge = (blob - cv2.erode(blob, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)).astype(bool)
    edge_rho = rho[roi][edge]
    rim = SPOT_DISC * n / CROP_IRIS_RADII - EDGE_TOL_PX  # the search disc ends just inside the limbus
    edge_cut = float(np.mean(edge_rho >= rim)) if edge_rho.size else 0.0
    under_lid = None
    if lids_crop_px is not None:
        under_lid = _share_on_lid(edge, roi, lids_crop_px, n)
    return CropMeasures(
        sharpness=base.sharpness,
        motion_blur=base.motion_blur,
        exposure_over=base.exposure_over,
        exposure_under=base.exposure_under,
        mean_luma=base.mean_luma,
        spot_present=True,
        spot_area_px=float(len(xs)),
        spot_cx_px=cx,
        spot_cy_px=cy,
        spot_bbox=bbox,
        spot_under_lid=under_lid,
        spot_edge_cut=edge_cut,
    )


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def aperture_mask(lids_crop_px: tuple[np.ndarray, np.ndarray], n: int) -> np.ndarray:
    """The visible eye opening between the lid polylines (corner to corner), as a bool (n, n) mask."""
    upper, lower = lids_crop_px
    poly = np.vstack([upper, lower[::-1]])
    mask = np.zeros((n, n), np.uint8)
    cv2.fillPoly(mask, [np.round(poly * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def _share_on_lid(
    edge: np.ndarray, roi: tuple[slice, slice], lids_crop_px: tuple[np.ndarray, np.ndarray], n: int
) -> float:
    """Share of the spot's boundary pixels on the eyelid margin (within LID_TOL_PX of it) or beyond it."""
    pad = int(np.ceil(LID_TOL_PX)) + 1
    ys, xs = roi
    big = (slice(max(ys.start - pad, 0), ys.stop + pad), slice(max(xs.start - pad, 0), xs.stop + pad))
    inside = aperture_mask(lids_crop_px, n)[big].astype(np.uint8)
    dist = cv2.distanceTransform(inside, cv2.DIST_L2, 3)  # distance to the nearest pixel outside the opening
    inner = dist[
        ys.start - big[0].start : ys.stop - big[0].start, xs.start - big[1].start : xs.stop - big[1].start
    ]
    on_lid = inner[: edge.shape[0], : edge.shape[1]][edge] <= LID_TOL_PX
    return float(np.mean(on_lid)) if on_lid.size else 0.0
