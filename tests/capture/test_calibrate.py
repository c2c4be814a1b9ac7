"""Camera calibration from rendered ChArUco photos with known intrinsics; camera.yaml round trip; CLI."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from capture.calibrate import (
    BoardSpec,
    CameraIntrinsics,
    calibrate_charuco,
    read_board_yaml,
    read_camera_yaml,
    session_intrinsics,
    write_camera_yaml,
)
from capture.records import CalibrationError
from ciskit.cli import main
from tests.capture.ingest_media import rotation_xyz

BOARD = BoardSpec(squares_x=7, squares_y=5, square_length_m=0.04, marker_length_m=0.03)
K_TRUE = np.array([[1000.0, 0, 639.5], [0, 1000.0, 479.5], [0, 0, 1]])
SIZE = (1280, 960)


def _board_photo(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    sq_px = 80
    tex = BOARD.board().generateImage((BOARD.squares_x * sq_px, BOARD.squares_y * sq_px), marginSize=0)
    m = BOARD.square_length_m / sq_px
    A = np.array([[m, 0, 0.5 * m], [0, m, 0.5 * m], [0, 0, 1]])
    H = K_TRUE @ np.column_stack([R[:, 0], R[:, 1], t]) @ A
    k = 2
    S = np.array([[k, 0, (k - 1) / 2], [0, k, (k - 1) / 2], [0, 0, 1]])
    fine = cv2.warpPerspective(
        tex, S @ H, (SIZE[0] * k, SIZE[1] * k), flags=cv2.INTER_LINEAR, borderValue=150
    )
    return cv2.resize(fine, SIZE, interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def photos(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    d = tmp_path_factory.mktemp("charuco")
    views = [
        (-25, 10, 5),
        (20, -15, -10),
        (5, 30, 20),
        (-10, -30, 0),
        (30, 25, -15),
        (0, 0, 45),
        (-35, 0, 10),
        (15, 10, -30),
    ]
    out = []
    centre = np.array([BOARD.squares_x, BOARD.squares_y, 0]) * BOARD.square_length_m / 2
    for i, angles in enumerate(views):
        R = rotation_xyz(*angles)
        t = np.array([0.0, 0.0, 0.45]) - R @ centre
        path = d / f"board_{i:02d}.png"
        cv2.imwrite(str(path), _board_photo(R, t))
        out.append(path)
    (d / "charuco.yaml").write_text(
        yaml.safe_dump(
            {"squares_x": 7, "squares_y": 5, "square_m": 0.04, "marker_m": 0.03, "dictionary": "DICT_5X5_100"}
        )
    )
    return out


def test_calibration_recovers_the_intrinsics(photos: list[Path]) -> None:
    intr = calibrate_charuco(photos, BOARD)
    assert intr.views == len(photos)
    assert (intr.width, intr.height) == SIZE
    assert intr.rms_px is not None and intr.rms_px < 0.3
    assert intr.K[0, 0] == pytest.approx(1000.0, rel=0.005)
    assert intr.K[1, 1] == pytest.approx(1000.0, rel=0.005)
    assert intr.K[0, 2] == pytest.approx(639.5, abs=3)
    assert intr.K[1, 2] == pytest.approx(479.5, abs=3)


def test_too_few_views_and_bad_board(tmp_path: Path, photos: list[Path]) -> None:
    with pytest.raises(CalibrationError, match="need 4") as err:
        calibrate_charuco(photos[:2], BOARD)
    assert err.value.reason == "too_few_views"
    (tmp_path / "b.yaml").write_text("squares_x: 7\n")
    with pytest.raises(CalibrationError, match="not a ChArUco board"):
        read_board_yaml(tmp_path / "b.yaml")


def test_session_intrinsics_are_computed_once_and_cached(tmp_path: Path, photos: list[Path]) -> None:
    folder = photos[0].parent
    cache = tmp_path / "cache"
    first = session_intrinsics(folder, cache)
    cached = list(cache.glob("camera-*.yaml"))
    assert len(cached) == 1
    again = session_intrinsics(folder, cache)
    assert np.allclose(first.K, again.K) and again.source == str(cached[0])


def test_camera_yaml_round_trip_and_variants(tmp_path: Path) -> None:
    intr = CameraIntrinsics(640, 480, K_TRUE, np.array([0.1, -0.01, 0, 0, 0]), rms_px=0.2, views=9)
    write_camera_yaml(tmp_path / "c.yaml", intr)
    back = read_camera_yaml(tmp_path / "c.yaml")
    assert np.allclose(back.K, intr.K) and np.allclose(back.distortion, intr.distortion)
    assert (back.width, back.height, back.rms_px, back.views) == (640, 480, 0.2, 9)
    (tmp_path / "flat.yaml").write_text(
        yaml.safe_dump({"image_width": 4, "image_height": 3, "camera_matrix": K_TRUE.reshape(-1).tolist()})
    )
    assert np.allclose(read_camera_yaml(tmp_path / "flat.yaml").K, K_TRUE)
    (tmp_path / "bad.yaml").write_text(
        yaml.safe_dump({"width": 4, "height": 3, "K": [[0, 0, 0], [0, 0, 0], [0, 0, 0]]})
    )
    with pytest.raises(CalibrationError, match="not a camera matrix"):
        read_camera_yaml(tmp_path / "bad.yaml")


def test_cli_calibrate_reports_rms(
    tmp_path: Path, photos: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "camera.yaml"
    rc = main(
        [
            "calibrate",
            str(photos[0].parent),
            "--board",
            str(photos[0].parent / "charuco.yaml"),
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "RMS" in text and "8 of 8 photos" in text
    assert read_camera_yaml(out).K[0, 0] == pytest.approx(1000, rel=0.005)
    rc = main(["calibrate", str(tmp_path / "none.jpg"), "--board", str(out), "--out", str(out)])
    assert rc == 2
