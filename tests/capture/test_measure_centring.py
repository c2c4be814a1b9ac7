"""The crop's own check that it is centred on an iris (capture.measure.iris_contrast), on a real eye.

isocialdb_002_002_L.jpg's iris (limbus) circle, fitted by hand, is centred at (172, 142) px with a radius of
61 px (tests/labeling/test_real_eye.py); crops are cut the way ingest cuts one, at that centre and at
centres the eye locator could wrongly give.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from capture import CROP_IRIS_RADII, measure_crop
from capture.measure import iris_contrast

IRIS_X_PX, IRIS_Y_PX, IRIS_R_PX = 172.0, 142.0, 61.0
CROP_PX = 128
THRESHOLD = 0.08  # the shipped protocols' iris_contrast_min


@pytest.fixture
def eye(shared_data: Path) -> np.ndarray:
    img = cv2.imread(str(shared_data / "eyes" / "isocialdb_002_002_L.jpg"), cv2.IMREAD_GRAYSCALE)
    assert img is not None
    return img.astype(np.float32) / 255


def _cut(gray: np.ndarray, x: float, y: float) -> np.ndarray:
    s = CROP_PX / (CROP_IRIS_RADII * IRIS_R_PX)
    m = np.float32([[s, 0, (CROP_PX - 1) / 2 - s * x], [0, s, (CROP_PX - 1) / 2 - s * y]])
    return cv2.warpAffine(gray, m, (CROP_PX, CROP_PX), flags=cv2.INTER_AREA, borderMode=cv2.BORDER_REPLICATE)


def test_a_crop_centred_on_the_iris_reads_high(eye: np.ndarray) -> None:
    centred = iris_contrast(_cut(eye, IRIS_X_PX, IRIS_Y_PX))
    assert centred > 0.3
    # a quarter radius off still reads as an iris: the check is for misses, not for precision
    for dx, dy in ((0.25, 0), (-0.25, 0), (0, 0.25), (0, -0.25)):
        assert iris_contrast(_cut(eye, IRIS_X_PX + dx * IRIS_R_PX, IRIS_Y_PX + dy * IRIS_R_PX)) > 0.15
    assert measure_crop(_cut(eye, IRIS_X_PX, IRIS_Y_PX)).iris_contrast == pytest.approx(centred)


def test_a_crop_centred_a_radius_off_reads_low(eye: np.ndarray) -> None:
    """Centred a radius off in 8 directions (sclera, lids, lid corners): every one reads well under the
    centred crop, and most under the threshold. Straight down, on this photo's dark lower-lid skin, it
    still reads 0.2, and to the left 0.08: the check catches most misses, not all."""
    centred = iris_contrast(_cut(eye, IRIS_X_PX, IRIS_Y_PX))
    off = [
        iris_contrast(_cut(eye, IRIS_X_PX + IRIS_R_PX * np.cos(a), IRIS_Y_PX + IRIS_R_PX * np.sin(a)))
        for a in np.radians(np.arange(0, 360, 45))
    ]
    assert max(off) < 0.6 * centred
    assert sum(v < THRESHOLD for v in off) >= 5


def test_the_reflection_does_not_make_the_iris_look_bright(eye: np.ndarray) -> None:
    """A big corneal reflection over most of the iris disc: painted out, the disc still reads dark."""
    crop = _cut(eye, IRIS_X_PX, IRIS_Y_PX)
    bright = crop.copy()
    c = (CROP_PX - 1) / 2
    r = CROP_PX / CROP_IRIS_RADII
    cv2.rectangle(bright, (int(c - 0.5 * r), int(c - 0.4 * r)), (int(c + 0.5 * r), int(c + 0.4 * r)), 1.0, -1)
    assert iris_contrast(bright) > 0.2
