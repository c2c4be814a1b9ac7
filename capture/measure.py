"""Cheap per-crop measurements that labelling turns into validity (definitions in docs/ingest.md).

All work on the luma crop (float32 in [0, 1], display orientation, iris centred, limbus radius
``crop_px / CROP_IRIS_RADII``) and cost well under a millisecond. Scores are ratios, so they do not
depend on how bright the scene is.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from capture.records import CROP_IRIS_RADII

EDGE_SIGMA_PX = 0.3  # Gaussian pre-smoothing (native pixels) so sensor noise does not count as an edge
OVER_LEVEL = 0.98  # luma at or above: saturated
UNDER_LEVEL = 0.02  # luma at or below: crushed to black
SPOT_MIN_CONTRAST = 0.25  # (peak - iris level) / peak: how far the spot must stand above the iris around it
BIG_SPOT_PEAK_SHARE = 0.9  # pixels this close to the peak belong to the spot ...
BIG_SPOT_MIN_SHARE = 0.2  # ... and a spot holding this share of the opening is judged on its lower quartile
SPOT_DISC = 0.97  # the spot is searched within this share of the limbus radius (the sclera starts beyond)
SPOT_LEVEL_PCT = 75.0  # the iris level: this percentile of the luma in the opening within SPOT_DISC
SURROUND_PCT = 95.0  # the bright end of the diffuse surround: this percentile of the crop beyond 1.1 radii
SPOT_OVER_SURROUND = 0.0  # (peak - that) / peak: a light's reflection is at least as bright as that
EDGE_TOL_PX = 1.0  # a spot boundary pixel this close to the search disc's rim lies on the cornea's edge
LID_TOL_PX = 2.0  # ... or this close to (or beyond) the eyelid margin lies on the lid
BLUR_DISC = 1.25  # sharpness is judged within this share of the limbus radius (iris, limbus edge, spot)
EDGE_PCT = 99.8  # percentile of the directional derivative (and top of the luma range) taken as the edges'
LOW_PCT = 1.0  # bottom of the luma range (pupil) for the contrast that normalises the derivative
MIN_BLUR_PX = 20  # fewer pixels than this inside the lid opening: judge the whole disc
LID_MARGIN_RADII = 0.05  # the spot's peak is searched this far (limbus radii) inside the lid margin
GLINT_MARGIN_SHARE = 0.6  # a blob with more of its pixels than this on that margin is the tear film's glint
SPOT_PIECE_GAP = 1.0  # bright blobs this many spot sizes (box side) from the spot are pieces cut off it
SPOT_PIECE_PEAK = 0.5  # ... whose brightest pixel gets this share of the way from the half-way threshold to
# the peak (three quarters of the way from the iris level): sclera at 0.78 under a clipped spot does not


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
    spot_hidden: float | None = None
    edge_steepness: tuple[float, float, float, float] | None = None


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
        inside = mask & _opening((upper * scale, lower * scale), n).view(bool)
        if np.count_nonzero(inside) >= MIN_BLUR_PX:
            mask = inside
    vals = img[mask]
    lo, hi = _percentiles(vals, (LOW_PCT, EDGE_PCT))
    contrast = hi - lo
    if contrast < 1e-3:
        return np.zeros(4)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)[mask] / 8
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)[mask] / 8
    # |gx|, |gy|, |gx + gy| / sqrt 2, |gx - gy| / sqrt 2 in float64 (the diagonals summed in float32), filled
    # in place: the same values as stacking four temporaries, at half the cost
    grads = np.empty((4, gx.size), np.float64)
    grads[0], grads[1] = gx, gy
    np.add(gx, gy, out=grads[2], dtype=np.float32, casting="unsafe")
    np.subtract(gx, gy, out=grads[3], dtype=np.float32, casting="unsafe")
    grads[2:] *= np.sqrt(0.5)
    np.abs(grads, out=grads)
    return np.asarray(_percentiles(grads, (EDGE_PCT,))[0] / contrast * (n / CROP_IRIS_RADII), np.float64)


def percentiles_linear(values: np.ndarray, pcts: tuple[float, ...]) -> list[float]:
    """``np.percentile(values, pcts)`` (its default linear method) bit for bit, with one partition and
    none of its per-call overhead (~0.1 ms a call; the eye locator calls it twice per limbus-fit pass).
    Same formula as NumPy's: index (n - 1) * p / 100, then :func:`_interpolate`."""
    flat = values.reshape(-1)
    n = flat.size
    picks = []
    for p in pcts:
        virtual = (n - 1) * (p / 100)
        i = min(int(math.floor(virtual)), n - 1)
        picks.append((i, min(i + 1, n - 1), virtual - i))
    part = np.partition(flat, sorted({k for i, j, _ in picks for k in (i, j)}))
    return [_interpolate(part[i], part[j], t) for i, j, t in picks]


def _interpolate(a: np.floating, b: np.floating, t: float) -> float:
    """NumPy's linear interpolation between sorted neighbours ``a`` <= ``b`` at fraction ``t``: their
    difference in the input's own precision, interpolated from the nearer end."""
    d = float(b - a)
    return float(b) - d * (1 - t) if t >= 0.5 else float(a) + d * t


def _percentiles(values: np.ndarray, pcts: tuple[float, ...]) -> list[np.ndarray]:
    """np.percentile's default (linear) percentiles along the last axis, exactly, at a fraction of its cost
    (which matters at 41 million crops): one partition at the nearer of the two order statistics the
    interpolation needs, the other being the extreme of the few values beyond it (a partition at two
    indices costs twice one; a few thousand values a row here)."""
    rows = values.reshape(-1, values.shape[-1])
    n = rows.shape[1]
    out = np.empty((len(pcts), rows.shape[0]), np.float64)
    for r, row in enumerate(rows):
        for j, p in enumerate(pcts):
            pos = p / 100 * (n - 1)
            i = int(pos)
            i1 = min(i + 1, n - 1)
            if i1 == i:
                a = b = np.partition(row, i)[i]
            elif n - i1 <= i:  # the top end: partition at i, i1 is the smallest value above it
                part = np.partition(row, i)
                a, b = part[i], part[i1:].min()
            else:  # the bottom end: partition at i1, i is the largest value below it
                part = np.partition(row, i1)
                a, b = part[:i1].max(), part[i1]
            out[j, r] = _interpolate(a, b, pos - i)
    return [o.reshape(values.shape[:-1]) if values.ndim > 1 else o[0] for o in out]


@functools.lru_cache(maxsize=8)
def _geometry(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The spot search disc of an n-px crop (uint8) and its radial distance map."""
    c = (n - 1) / 2
    r = n / CROP_IRIS_RADII
    yy, xx = np.mgrid[0:n, 0:n]
    rho = np.hypot(xx - c, yy - c).astype(np.float32)
    disc = (rho <= r * SPOT_DISC).astype(np.uint8)
    return disc, rho


def measure_crop(
    luma: np.ndarray,
    lids_crop_px: tuple[np.ndarray, np.ndarray] | None = None,
    native: np.ndarray | None = None,
) -> CropMeasures:
    """Measure a luma crop (n, n) float32; ``lids_crop_px`` = (upper, lower) lid polylines in crop pixels.

    Sharpness and motion blur use the central square one limbus diameter wide (iris, spot and lid
    margins) of ``native``, the same square at the video's own resolution, when given (a crop upsampled
    from a small eye is smooth whatever the blur); else of the crop. Exposure and mean luma use the whole
    crop. The spot is searched within the limbus circle and, when the lids are given, inside the lid
    opening and off its margin (:func:`_find_spot`).
    """
    n = luma.shape[0]
    if native is not None and native.shape[0] >= 12:
        steep = edge_steepness(native, lids_crop_px, native.shape[0] / n)
    else:
        steep = edge_steepness(luma, lids_crop_px, 1.0)
    sharpness = float(steep.min())
    top = float(steep.max())
    spot = _find_spot(luma, lids_crop_px)
    # one constructor call: dataclasses.replace cost 17 us a crop
    return CropMeasures(
        sharpness=sharpness,
        motion_blur=1.0 - sharpness / top if top > 1e-9 else 0.0,
        exposure_over=float(np.count_nonzero(luma >= OVER_LEVEL)) / luma.size,
        exposure_under=float(np.count_nonzero(luma <= UNDER_LEVEL)) / luma.size,
        mean_luma=float(cv2.mean(luma)[0]),
        spot_present=spot is not None,
        edge_steepness=(float(steep[0]), float(steep[1]), float(steep[2]), float(steep[3])),
        **(spot or {}),
    )


def _find_spot(luma: np.ndarray, lids_crop_px: tuple[np.ndarray, np.ndarray] | None) -> dict | None:
    """The window's reflection: where, how big, and how much of it the lid, the cornea's edge and thin dark
    occluders hide; None when there is none.

    Its peak is searched within SPOT_DISC limbus radii and inside the lid opening at least
    LID_MARGIN_RADII off its margin (the tear film there shines too). It must stand SPOT_MIN_CONTRAST
    above the iris around it (the SPOT_LEVEL_PCT percentile of the opening within the disc, which the
    pupil and dark occluders do not lower) and SPOT_OVER_SURROUND above the bright end of everything
    diffuse around the eye (sclera, lids, skin): a light's mirror image outshines them, a bright patch of
    iris does not. The spot is the blob above half way from the iris level to the peak around the
    brightest pixel, grown over the whole opening, with the bright pieces close by that a lash or a hair
    strand cut off it (nearly as bright as the spot: SPOT_PIECE_PEAK; ``spot_hidden`` = the share of their
    filled convex hull they do not cover); a blob that lies mostly on the lid margin is that glint, not
    the spot.
    """
    n = luma.shape[0]
    disc, rho = _geometry(n)
    r = n / CROP_IRIS_RADII
    if lids_crop_px is not None:
        opening = _opening(lids_crop_px, n)
        margin = max(1, int(round(LID_MARGIN_RADII * r)))
        inner = cv2.erode(opening, _disc_kernel(margin), borderType=cv2.BORDER_CONSTANT, borderValue=0)
        search = cv2.bitwise_and(disc, inner)
        grow = cv2.bitwise_and(disc, opening)
        level_mask = grow if cv2.countNonZero(grow) >= MIN_BLUR_PX else disc
    else:
        search = grow = level_mask = disc
        inner = None
    if cv2.countNonZero(search) == 0:
        return None
    # the bright part of the iris (its upper quartile): a dark occluder or the pupil does not lower it
    # ranks on every other pixel and row: the same statistic at a quarter of the cost
    sub = luma[::2, ::2]
    opening_vals = sub[level_mask[::2, ::2].view(bool)]
    level = _rank(opening_vals, SPOT_LEVEL_PCT)
    _, peak, _, peak_xy = cv2.minMaxLoc(luma, mask=search)
    # a spot that covers more than a quarter of the opening (close to a big window) is its own upper
    # quartile: judge it against the iris's lower quartile when a big share of the opening is as bright as
    # the peak (a bright patch of iris texture is neither that large nor, below, above the sclera)
    if (
        peak > 0
        and (peak - level) / peak < SPOT_MIN_CONTRAST
        and np.count_nonzero(opening_vals >= BIG_SPOT_PEAK_SHARE * peak)
        >= BIG_SPOT_MIN_SHARE * opening_vals.size
    ):
        level = _rank(opening_vals, 100.0 - SPOT_LEVEL_PCT)
    if peak <= 0 or (peak - level) / peak < SPOT_MIN_CONTRAST:
        return None
    # a light's reflection outshines everything diffuse around the eye (sclera, lids, skin): the bright end
    # of the crop outside the iris
    surround = _rank(sub[_outside_sub(n)], SURROUND_PCT)
    if (peak - surround) / peak < SPOT_OVER_SURROUND:
        return None
    thr = level + 0.5 * (peak - level)  # half way from the iris's level to the spot's peak
    mask = cv2.bitwise_and((luma >= thr).view(np.uint8), grow)
    x, y, w, h = cv2.boundingRect(mask)
    roi = (slice(max(y - 1, 0), y + h + 1), slice(max(x - 1, 0), x + w + 1))
    oy, ox = roi[0].start, roi[1].start
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask[roi], connectivity=8)
    best = int(labels[peak_xy[1] - oy, peak_xy[0] - ox])  # the blob that holds the brightest pixel
    if best == 0:
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    # pieces of the same spot that a lash or strand cut off: blobs within SPOT_PIECE_GAP of its box
    bx, by, bw, bh = stats[best, :4]
    gap = max(2.0, SPOT_PIECE_GAP * max(bw, bh))
    x0s, y0s = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    x1s, y1s = x0s + stats[:, cv2.CC_STAT_WIDTH], y0s + stats[:, cv2.CC_STAT_HEIGHT]
    near = (x0s <= bx + bw + gap) & (x1s >= bx - gap) & (y0s <= by + bh + gap) & (y1s >= by - gap)
    near[0] = False
    near &= stats[:, cv2.CC_STAT_AREA] >= 2
    if np.count_nonzero(near) > 1:
        # a piece cut off the spot is the light's image too, nearly as bright as the spot; the sclera inside
        # a limbus circle drawn a few % wide reaches the half-way threshold but not that (1080p seed 113:
        # it joined a spot near the limbus after a glance and doubled its area, docs/labeling.md)
        piece_floor = thr + SPOT_PIECE_PEAK * (peak - thr)
        for k in np.flatnonzero(near):
            if k != best and float(luma[roi][labels == k].max()) < piece_floor:
                near[k] = False
    near[best] = True
    blob = near[labels].view(np.uint8)
    ys, xs = np.nonzero(blob)
    if inner is not None:  # the glint of the tear film on the lid margin is no spot
        on_margin = 1.0 - float(np.count_nonzero(inner[roi][ys, xs])) / len(xs)
        if on_margin > GLINT_MARGIN_SHARE:
            return None
    weight = luma[roi][ys, xs] - thr + 1e-3
    cx = float(np.dot(xs, weight) / weight.sum()) + ox
    cy = float(np.dot(ys, weight) / weight.sum()) + oy
    bbox = (float(xs.min() + ox), float(ys.min() + oy), float(xs.max() + ox + 1), float(ys.max() + oy + 1))
    filled = _fill_holes(blob)  # the phone's own reflection is a hole inside the spot, not an occluder
    hidden = 0.0  # one piece: its notches are the phone's own reflection or the lid's curve, not a strand
    if int(near.sum()) > 1:  # pieces cut apart: what lies between them within their hull is hidden
        hull = np.zeros_like(blob)
        cv2.fillConvexPoly(hull, cv2.convexHull(np.stack([xs, ys], axis=1).astype(np.int32)), 1)
        hull_area = cv2.countNonZero(hull | filled)
        hidden = max(0.0, 1.0 - cv2.countNonZero(filled) / hull_area) if hull_area else 0.0
    edge = (filled - cv2.erode(filled, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)).astype(bool)
    edge_rho = rho[roi][edge]
    rim = SPOT_DISC * r - EDGE_TOL_PX  # the search disc ends just inside the limbus
    # shares as counts over sizes: np.mean's value exactly (a float64 sum of 0s and 1s), without its ~10 us
    edge_cut = np.count_nonzero(edge_rho >= rim) / edge_rho.size if edge_rho.size else 0.0
    under_lid = None
    if lids_crop_px is not None:
        under_lid = _share_on_lid(edge, roi, opening)
    return {
        "spot_area_px": float(len(xs)),
        "spot_cx_px": cx,
        "spot_cy_px": cy,
        "spot_bbox": bbox,
        "spot_under_lid": under_lid,
        "spot_edge_cut": edge_cut,
        "spot_hidden": hidden,
    }


def _fill_holes(blob: np.ndarray) -> np.ndarray:
    """uint8 mask with its enclosed holes filled (whatever the border cannot reach from outside)."""
    h, w = blob.shape
    pad = np.zeros((h + 2, w + 2), np.uint8)
    pad[1:-1, 1:-1] = blob
    outside = pad.copy()
    cv2.floodFill(outside, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 1)
    return np.asarray(blob | (1 - outside[1:-1, 1:-1]), np.uint8)


def _rank(values: np.ndarray, pct: float) -> float:
    """The value at ``pct`` percent of the sorted values (nearest rank; one partition, no sort)."""
    if values.size == 0:
        return 0.0
    k = min(values.size - 1, int(round(pct / 100 * (values.size - 1))))
    return float(np.partition(values, k)[k])


@functools.lru_cache(maxsize=8)
def _outside_sub(n: int) -> np.ndarray:
    """bool: every other pixel and row of the crop beyond 1.1 limbus radii (sclera, lids, skin)."""
    c = (n - 1) / 2
    yy, xx = np.mgrid[0:n:2, 0:n:2]
    return np.asarray(np.hypot(xx - c, yy - c) >= 1.1 * n / CROP_IRIS_RADII)


@functools.lru_cache(maxsize=8)
def _disc_kernel(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def aperture_mask(lids_crop_px: tuple[np.ndarray, np.ndarray], n: int) -> np.ndarray:
    """The visible eye opening between the lid polylines (corner to corner), as a bool (n, n) mask."""
    return _opening(lids_crop_px, n).view(bool)


def _opening(lids_crop_px: tuple[np.ndarray, np.ndarray], n: int) -> np.ndarray:
    """:func:`aperture_mask` as uint8 0/1."""
    upper, lower = lids_crop_px
    poly = np.vstack([upper, lower[::-1]])
    mask = np.zeros((n, n), np.uint8)
    cv2.fillPoly(mask, [np.round(poly * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    return mask


def _share_on_lid(edge: np.ndarray, roi: tuple[slice, slice], opening: np.ndarray) -> float:
    """Share of the spot's boundary pixels on the eyelid margin (within LID_TOL_PX of it) or beyond it;
    ``opening`` is the lid opening (uint8 0/1, crop pixels)."""
    pad = int(np.ceil(LID_TOL_PX)) + 1
    ys, xs = roi
    big = (slice(max(ys.start - pad, 0), ys.stop + pad), slice(max(xs.start - pad, 0), xs.stop + pad))
    inside = opening[big]
    dist = cv2.distanceTransform(inside, cv2.DIST_L2, 3)  # distance to the nearest pixel outside the opening
    inner = dist[
        ys.start - big[0].start : ys.stop - big[0].start, xs.start - big[1].start : xs.stop - big[1].start
    ]
    on_lid = inner[: edge.shape[0], : edge.shape[1]][edge] <= LID_TOL_PX
    return np.count_nonzero(on_lid) / on_lid.size if on_lid.size else 0.0
