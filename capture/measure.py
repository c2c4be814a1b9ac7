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

EDGE_SIGMA_PX = 0.3  # Gaussian pre-smoothing (native pixels) so sensor noise does not count as an edge
OVER_LEVEL = 0.98  # luma at or above: saturated
UNDER_LEVEL = 0.02  # luma at or below: crushed to black
SPOT_MIN_CONTRAST = 0.35  # (peak - cornea mean) / peak: how far the spot must stand above its cornea
SPOT_DISC = 0.97  # the spot is searched within this share of the limbus radius (the sclera starts beyond)
SPOT_LEVEL_DISC = 0.75  # the cornea's own level: mean luma within this share of the limbus radius
SPOT_OVER_SCLERA = 0.05  # the spot's peak must outshine the mean sclera beside the iris by this much
EDGE_TOL_PX = 1.0  # a spot boundary pixel this close to the search disc's rim lies on the cornea's edge
LID_TOL_PX = 2.0  # ... or this close to (or beyond) the eyelid margin lies on the lid
BLUR_DISC = 1.25  # sharpness is judged within this share of the limbus radius (iris, limbus edge, spot)
EDGE_PCT = 99.8  # percentile of the directional derivative (and top of the luma range) taken as the edges'
LOW_PCT = 1.0  # bottom of the luma range (pupil) for the contrast that normalises the derivative
MIN_BLUR_PX = 20  # fewer pixels than this inside the lid opening: judge the whole disc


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


@functools.lru_cache(maxsize=64)
def _blur_disc(n: int) -> np.ndarray:
    """bool (n, n): the disc of BLUR_DISC limbus radii around an n-px crop's centre."""
    c = (n - 1) / 2
    yy, xx = np.mgrid[0:n, 0:n]
    return np.asarray(np.hypot(xx - c, yy - c) <= BLUR_DISC * n / CROP_IRIS_RADII)


def edge_steepness(
    luma: np.ndarray, lids_crop_px: tuple[np.ndarray, np.ndarray] | None = None, scale: float = 1.0
) -> np.ndarray:
    """Steepness of the sharpest edges along 0, 90, 45 and 135 degrees, in limbus radii per edge width.

    Within the iris disc (BLUR_DISC limbus radii) and, when the lids are given (crop pixels; ``scale``
    takes them to ``luma``'s pixels), inside the lid opening, so the lids' own long edges
    do not count: the EDGE_PCT percentile of the directional derivative over the luma range there
    (EDGE_PCT minus LOW_PCT percentiles), times the limbus radius in pixels. A blur of length L limbus
    radii brings the steepness across it down to about 1/L; a sharp limbus or spot edge stays at several.
    Brightness and contrast cancel, the eye's size does too.
    """
    n = luma.shape[0]
    img = cv2.GaussianBlur(np.ascontiguousarray(luma), (0, 0), EDGE_SIGMA_PX)
    mask = _blur_disc(n)
    if lids_crop_px is not None:
        upper, lower = lids_crop_px
        opening = aperture_mask((upper * scale, lower * scale), n)
        inside = mask & opening
        if np.count_nonzero(inside) >= MIN_BLUR_PX:
            mask = inside
    vals = img[mask]
    lo, hi = _percentiles(vals, (LOW_PCT, EDGE_PCT))
    contrast = hi - lo
    if contrast < 1e-3:
        return np.zeros(4)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)[mask] / 8
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)[mask] / 8
    grads = np.abs(np.stack([gx, gy, (gx + gy) * np.sqrt(0.5), (gx - gy) * np.sqrt(0.5)]))
    return np.asarray(_percentiles(grads, (EDGE_PCT,))[0] / contrast * (n / CROP_IRIS_RADII), np.float64)


def _percentiles(values: np.ndarray, pcts: tuple[float, ...]) -> list[np.ndarray]:
    """np.percentile's default (linear) percentiles along the last axis, exactly, at a fraction of its cost
    (which matters at 41 million crops): a high percentile needs only the top few values, so those are
    partitioned alone when a cheap threshold (half way from the mean to the max) keeps enough of them; a low
    one the same way from the bottom."""
    rows = values.reshape(-1, values.shape[-1])
    n = rows.shape[1]
    out = np.empty((len(pcts), rows.shape[0]), np.float64)
    for r, row in enumerate(rows):
        for j, p in enumerate(pcts):
            pos = p / 100 * (n - 1)
            i = int(pos)
            i1 = min(i + 1, n - 1)
            need = n - i  # values at or above sorted index i
            pool, off = row, 0
            if need * 8 < n:
                cut = row[row >= 0.5 * (float(row.mean()) + float(row.max()))]
                if cut.size >= need:
                    pool, off = cut, n - cut.size
            elif (i1 + 1) * 8 < n:  # a low percentile: the bottom few values, the same way
                cut = row[row <= 0.5 * (float(row.mean()) + float(row.min()))]
                if cut.size > i1:
                    pool = cut
            part = np.partition(pool, sorted({i - off, i1 - off}))
            a, b = float(part[i - off]), float(part[i1 - off])
            out[j, r] = a + (pos - i) * (b - a)
    return [o.reshape(values.shape[:-1]) if values.ndim > 1 else o[0] for o in out]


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
    disc, level_disc, sclera, rho, _ = _geometry(n)
    if native is not None and native.shape[0] >= 12:
        steep = edge_steepness(native, lids_crop_px, native.shape[0] / n)
    else:
        steep = edge_steepness(luma, lids_crop_px, 1.0)
    sharpness = float(steep.min())
    top = float(steep.max())
    base = CropMeasures(
        sharpness=sharpness,
        motion_blur=1.0 - sharpness / top if top > 1e-9 else 0.0,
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
