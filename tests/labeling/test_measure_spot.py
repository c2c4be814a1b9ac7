"""capture.measure_crop's spot measurements that labelling's spot reasons read: the spot is searched inside
the lid opening, must outshine what is diffuse around the eye, and its pieces cut apart by a strand give
``spot_hidden``."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture import CROP_IRIS_RADII, measure_crop

N = 128
R = N / CROP_IRIS_RADII
# lids: the upper lid at y = 30, the lower at y = 98 in the middle of the crop, meeting at the corners
UPPER = np.array([[4, 64], [30, 34], [64, 30], [98, 34], [124, 64]], np.float64)
LOWER = np.array([[4, 64], [30, 94], [64, 98], [98, 94], [124, 64]], np.float64)


def _eye(
    spot: tuple[int, int, int, int] | None = (58, 52, 16, 10), iris_radius: float = R, sclera: float = 0.65
) -> np.ndarray:
    """Skin 0.7 outside the opening, ``sclera``, a textured iris 0.35 (of ``iris_radius``: R is the
    crop's limbus), pupil 0.08, spot (x, y, w, h) 1.0."""
    rng = np.random.default_rng(0)
    img = np.full((N, N), 0.7, np.float32)
    opening = np.zeros((N, N), np.uint8)
    cv2.fillPoly(opening, [np.vstack([UPPER, LOWER[::-1]]).round().astype(np.int32)], 1)
    img[opening == 1] = sclera
    iris = np.zeros((N, N), np.uint8)
    cv2.circle(iris, (64, 64), int(iris_radius), 1, -1)
    img[(iris == 1) & (opening == 1)] = 0.35
    cv2.circle(img, (64, 64), int(0.36 * R), 0.08, -1)
    img += rng.normal(0, 0.015, img.shape).astype(np.float32)
    if spot is not None:
        x, y, w, h = spot
        img[y : y + h, x : x + w] = 1.0
    return np.clip(img, 0, 1)


def _measure(img: np.ndarray):
    return measure_crop(img, (UPPER, LOWER))


def test_a_whole_spot_hides_nothing():
    m = _measure(_eye())
    assert m.spot_present and m.spot_area_px == pytest.approx(160, abs=8)
    assert m.spot_hidden == 0.0 and m.spot_under_lid == 0.0


def test_the_phone_inside_the_spot_or_a_notch_is_not_an_occluder():
    holed = _eye()
    holed[55:59, 63:68] = 0.1  # the phone's own reflection, a dark hole inside the window's
    notched = _eye()
    notched[57:62, 63:68] = 0.1  # ... or a notch at its lower edge: one piece still
    for img in (holed, notched):
        m = _measure(img)
        assert m.spot_present and m.spot_hidden == 0.0


@pytest.mark.parametrize("strand_px", [3, 6])
def test_a_strand_across_the_spot_hides_its_share(strand_px):
    img = _eye()
    cv2.line(img, (66, 20), (66, 110), 0.05, strand_px)  # a dark hair strand, vertical, over the spot
    m = _measure(img)
    assert m.spot_present
    # the strand covers about strand_px + 1 of the spot's 16 columns (anti-aliasing aside)
    assert m.spot_hidden == pytest.approx((strand_px + 1) / 16, abs=0.1)


def test_a_glint_on_the_lid_margin_is_not_the_spot():
    img = _eye(spot=None)
    # the tear film's glint: a bright thin line just inside the lower lid margin
    xs = np.arange(40, 90)
    ys = np.interp(xs, LOWER[:, 0], LOWER[:, 1]) - 1
    img[ys.round().astype(int), xs] = 1.0
    assert not _measure(img).spot_present


def test_a_patch_no_brighter_than_the_skin_is_not_the_spot():
    """A bright patch of iris fibres (0.68) outshines the iris but not the skin around the eye (0.7)."""
    img = _eye(spot=None)
    img[70:76, 40:48] = 0.68
    assert not _measure(img).spot_present
    img[70:76, 40:48] = 0.95  # a real reflection of a light does
    assert _measure(img).spot_present


def test_sclera_inside_a_wide_limbus_circle_is_no_piece_of_the_spot():
    """The limbus circle drawn 12 % wide leaves a crescent of sclera (0.78) inside the search disc: it is
    above the half-way threshold, but no piece of a spot near that edge (the light's image outshines it)."""
    img = _eye(spot=None, iris_radius=0.88 * R, sclera=0.78)
    img[58:66, 90:100] = 1.0  # the spot, near the iris's right edge after a glance
    m = _measure(img)
    assert m.spot_present
    assert m.spot_area_px == pytest.approx(80, abs=6)
    assert m.spot_hidden == 0.0
    assert m.spot_bbox[2] <= 101
