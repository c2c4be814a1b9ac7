"""A real eye photo through capture's per-crop measurement and labelling's validity.

isocialdb_002_002_L.jpg is a real visible-light eye crop with a sharp rectangular window reflection on the
cornea. Its iris (limbus) circle, fitted by hand on the photo, is centred at (172, 142) px with a radius of
61 px; the crop is cut the way ingest cuts one (square, CROP_IRIS_RADII radii wide, centred on the iris).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from capture import CROP_IRIS_RADII, measure_crop
from labeling import score_crops, thresholds_from_protocol
from protocols import load_protocol

IRIS_X_PX, IRIS_Y_PX, IRIS_R_PX = 172.0, 142.0, 61.0
CROP_PX = 128
# Where the window reflection is on the photo (its bright rectangle, by eye): right of the pupil.
WINDOW_X_PX, WINDOW_Y_PX = 195.0, 135.0
# The lid margins, traced by hand from corner to corner (ingest gets them from the face landmarks).
UPPER_LID_PX = [(10, 185), (50, 150), (100, 118), (150, 108), (200, 110), (250, 122), (300, 145), (345, 165)]
LOWER_LID_PX = [(10, 185), (50, 190), (125, 190), (175, 194), (225, 188), (275, 172), (325, 160), (345, 165)]


def _cut(gray: np.ndarray) -> np.ndarray:
    """Luma crop (CROP_PX, CROP_PX) float32 in [0, 1], centred on the iris, CROP_IRIS_RADII radii wide."""
    s = CROP_PX / (CROP_IRIS_RADII * IRIS_R_PX)
    m = np.float32([[s, 0, (CROP_PX - 1) / 2 - s * IRIS_X_PX], [0, s, (CROP_PX - 1) / 2 - s * IRIS_Y_PX]])
    crop = cv2.warpAffine(gray, m, (CROP_PX, CROP_PX), flags=cv2.INTER_AREA, borderMode=cv2.BORDER_REPLICATE)
    return crop.astype(np.float32) / 255.0


def _to_crop(x: float, y: float) -> tuple[float, float]:
    s = CROP_PX / (CROP_IRIS_RADII * IRIS_R_PX)
    return ((CROP_PX - 1) / 2 + s * (x - IRIS_X_PX), (CROP_PX - 1) / 2 + s * (y - IRIS_Y_PX))


def _measure(gray: np.ndarray):
    """capture's measurement of the crop, with the lids in crop pixels as ingest passes them."""
    lids = tuple(np.array([_to_crop(x, y) for x, y in pts]) for pts in (UPPER_LID_PX, LOWER_LID_PX))
    return measure_crop(_cut(gray), lids)


def _validity(measures) -> list[str]:
    """Reasons for one crop: capture's measurements, with the locator's part (face, eye open) given."""
    row = {k: [v] for k, v in vars(measures).items() if k != "spot_bbox"}
    row |= {"face_found": [True], "face_score": [1.0], "eye_in_frame": [True], "openness": [1.0]}
    thresholds = thresholds_from_protocol(load_protocol("paper"))
    return score_crops(row, thresholds).reasons_of(0)


@pytest.fixture
def eye(shared_data):
    img = cv2.imread(str(shared_data / "eyes" / "isocialdb_002_002_L.jpg"), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (300, 350)
    return img


def test_window_reflection_found_inside_the_iris(eye):
    m = _measure(eye)
    assert m.spot_present
    wx, wy = _to_crop(WINDOW_X_PX, WINDOW_Y_PX)
    assert math.hypot(m.spot_cx_px - wx, m.spot_cy_px - wy) < 6, "the spot found is not the window"
    limbus_crop_px = CROP_PX / CROP_IRIS_RADII
    centre = (CROP_PX - 1) / 2
    assert math.hypot(m.spot_cx_px - centre, m.spot_cy_px - centre) < 0.6 * limbus_crop_px
    assert _validity(m) == []


@pytest.mark.parametrize(
    "blur",
    [
        pytest.param(lambda g: cv2.blur(g, (21, 1)), id="motion-horizontal"),
        pytest.param(lambda g: cv2.filter2D(g, -1, np.eye(15, dtype=np.float32) / 15), id="motion-diagonal"),
        pytest.param(lambda g: cv2.GaussianBlur(g, (0, 0), 4), id="defocus"),
    ],
)
def test_blurred_copy_is_flagged_motion_blur(eye, blur):
    assert _validity(_measure(blur(eye))) == ["motion_blur"]


def _covered(eye: np.ndarray) -> np.ndarray:
    """The photo with the window reflection painted over with the iris around it (an opaque cover)."""
    mask = np.zeros_like(eye)
    cv2.circle(mask, (int(WINDOW_X_PX), int(WINDOW_Y_PX)), 14, 255, -1)
    return cv2.inpaint(eye, mask, 5, cv2.INPAINT_TELEA)


def test_copy_with_the_spot_covered_is_not_valid(eye):
    reasons = _validity(_measure(_covered(eye)))
    assert reasons and set(reasons) <= {"spot_missing", "spot_occluded"}


def test_copy_with_the_spot_covered_is_flagged_spot_missing(eye):
    """With the window painted over, nothing on the cornea outshines the lids and skin around the eye: the
    tear film's glint on the lower lid margin and the bright iris fibres are not taken for the spot."""
    m = _measure(_covered(eye))
    assert not m.spot_present
    assert _validity(m) == ["spot_missing"]
