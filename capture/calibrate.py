"""Camera intrinsics: read and write camera.yaml, and compute them from ChArUco photos (OpenCV 5).

camera.yaml (intrinsics of the camera that took the AprilTag photos, in its stored pixel orientation:
EXIF orientation is ignored when reading photos, here and in phone_pose)::

    width: 4032            # image size the intrinsics belong to
    height: 3024
    K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]   # OpenCV convention, pixel centres at integers
    distortion: [k1, k2, p1, p2, k3]
    rms_px: 0.31           # reprojection RMS of the calibration, when computed here
    views: 14

The board file (``charuco.yaml``) describes the printed ChArUco board::

    squares_x: 7           # chessboard squares across
    squares_y: 5
    square_length_m: 0.04
    marker_length_m: 0.03
    dictionary: DICT_5X5_100   # any cv2.aruco predefined dictionary name
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from capture.records import CalibrationError
from protocols import write_text_atomic

log = logging.getLogger(__name__)

PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".heic")
MIN_VIEWS = 4
MIN_CORNERS = 6


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics with distortion for images of ``width`` x ``height`` stored pixels."""

    width: int
    height: int
    K: np.ndarray
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    rms_px: float | None = None
    views: int | None = None
    source: str = ""

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        if not (K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == 1):
            raise CalibrationError(
                f"{self.source or 'intrinsics'}: K is not a camera matrix: {K.tolist()}",
                reason="bad_intrinsics",
            )
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "distortion", np.asarray(self.distortion, dtype=np.float64).reshape(-1))

    def to_dict(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "width": int(self.width),
            "height": int(self.height),
            "K": self.K.tolist(),
            "distortion": self.distortion.tolist(),
        }
        if self.rms_px is not None:
            doc["rms_px"] = float(self.rms_px)
        if self.views is not None:
            doc["views"] = int(self.views)
        return doc


def read_camera_yaml(path: Path | str) -> CameraIntrinsics:
    """Read camera.yaml; accepts K as 3x3 or 9 numbers, and OpenCV-style key names too."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise CalibrationError(
            f"{path}: camera file is missing", reason="missing_file", path=str(path)
        ) from exc
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise CalibrationError(
            f"{path}: not valid YAML: {exc}", reason="bad_intrinsics", path=str(path)
        ) from exc
    if not isinstance(raw, dict):
        raise CalibrationError(f"{path}: expected a mapping", reason="bad_intrinsics", path=str(path))

    def pick(*names: str) -> Any:
        for n in names:
            if n in raw:
                return raw[n]
        raise CalibrationError(
            f"{path}: field '{names[0]}' is missing", reason="bad_intrinsics", path=str(path)
        )

    try:
        K = np.asarray(pick("K", "camera_matrix"), dtype=np.float64).reshape(3, 3)
        dist = np.asarray(raw.get("distortion", raw.get("dist_coeffs", [0.0] * 5)), dtype=np.float64)
        return CameraIntrinsics(
            width=int(pick("width", "image_width")),
            height=int(pick("height", "image_height")),
            K=K,
            distortion=dist,
            rms_px=raw.get("rms_px"),
            views=raw.get("views"),
            source=str(path),
        )
    except (TypeError, ValueError) as exc:
        raise CalibrationError(
            f"{path}: malformed intrinsics: {exc}", reason="bad_intrinsics", path=str(path)
        ) from exc


def write_camera_yaml(path: Path | str, intr: CameraIntrinsics) -> None:
    write_text_atomic(Path(path), yaml.safe_dump(intr.to_dict(), sort_keys=False))


@dataclass(frozen=True)
class BoardSpec:
    squares_x: int
    squares_y: int
    square_length_m: float
    marker_length_m: float
    dictionary: str = "DICT_5X5_100"
    legacy_pattern: bool = False  # boards drawn by OpenCV < 4.6 (even row count) start differently

    def board(self) -> cv2.aruco.CharucoBoard:
        ids = getattr(cv2.aruco, self.dictionary, None)
        if ids is None:
            raise CalibrationError(f"unknown ArUco dictionary {self.dictionary!r}", reason="bad_board")
        d = cv2.aruco.getPredefinedDictionary(ids)
        board = cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_length_m, self.marker_length_m, d
        )
        board.setLegacyPattern(self.legacy_pattern)
        return board


def read_board_yaml(path: Path | str) -> BoardSpec:
    """Read a board file; ``square_length_m``/``marker_length_m`` may be spelled ``square_m``/``marker_m``."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
        spec = BoardSpec(
            squares_x=int(raw["squares_x"]),
            squares_y=int(raw["squares_y"]),
            square_length_m=float(raw.get("square_length_m", raw.get("square_m"))),
            marker_length_m=float(raw.get("marker_length_m", raw.get("marker_m"))),
            dictionary=str(raw.get("dictionary", "DICT_5X5_100")),
            legacy_pattern=bool(raw.get("legacy_pattern", False)),
        )
    except FileNotFoundError as exc:
        raise CalibrationError(
            f"{path}: board file is missing", reason="missing_file", path=str(path)
        ) from exc
    except (yaml.YAMLError, TypeError, KeyError, ValueError, AttributeError) as exc:
        raise CalibrationError(
            f"{path}: not a ChArUco board description (squares_x, squares_y, square_length_m, "
            f"marker_length_m, dictionary): {exc}",
            reason="bad_board",
            path=str(path),
        ) from exc
    if spec.marker_length_m >= spec.square_length_m or min(spec.squares_x, spec.squares_y) < 3:
        raise CalibrationError(f"{path}: implausible board {spec}", reason="bad_board", path=str(path))
    return spec


def calibrate_charuco(photos: Sequence[Path | str], board_spec: BoardSpec) -> CameraIntrinsics:
    """Intrinsics from ChArUco photos (CharucoDetector.detectBoard, matchImagePoints, calibrateCamera).

    Photos are read ignoring EXIF orientation; all must have the same size. Raises CalibrationError when
    fewer than MIN_VIEWS photos show the board well enough.
    """
    if not photos:
        raise CalibrationError("no calibration photos given", reason="no_photos")
    board = board_spec.board()
    detector = cv2.aruco.CharucoDetector(board)
    obj_all, img_all = [], []
    size: tuple[int, int] | None = None
    for p in photos:
        grey = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
        if grey is None:
            raise CalibrationError(f"{p}: not a readable image", reason="unreadable", path=str(p))
        this = (grey.shape[1], grey.shape[0])
        if size is None:
            size = this
        elif this != size:
            raise CalibrationError(
                f"{p}: {this[0]}x{this[1]} differs from the first photo's {size[0]}x{size[1]}",
                reason="mixed_sizes",
                path=str(p),
            )
        corners, ids, _, _ = detector.detectBoard(grey)
        if ids is None or len(ids) < MIN_CORNERS:
            log.info(
                "%s: board not found well enough (%d corners), skipped", p, 0 if ids is None else len(ids)
            )
            continue
        obj, img = board.matchImagePoints(corners, ids)  # type: ignore[call-overload]
        if obj is None or len(obj) < MIN_CORNERS:
            continue
        obj_all.append(obj.astype(np.float32))
        img_all.append(img.astype(np.float32))
    if len(obj_all) < MIN_VIEWS or size is None:
        raise CalibrationError(
            f"only {len(obj_all)} of {len(photos)} photos show the ChArUco board with at least {MIN_CORNERS} "
            f"corners; need {MIN_VIEWS}",
            reason="too_few_views",
        )
    # k3 is left at 0: phone cameras are corrected in the ISP, and a free k3 overfits where the board never
    # was (the photo's corners), moving a tag there by pixels (measured: 8 mm of phone position at 1.5 m).
    # One OpenCV thread: the multithreaded solver changes the last digits run to run, and take rows must be
    # byte-identical across runs. The caller's setting is restored.
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        rms, K, dist, _, _ = cv2.calibrateCamera(obj_all, img_all, size, None, None, flags=cv2.CALIB_FIX_K3)
    finally:
        cv2.setNumThreads(threads)
    return CameraIntrinsics(size[0], size[1], K, dist.reshape(-1), rms_px=float(rms), views=len(obj_all))


def calibration_photos(folder: Path) -> list[Path]:
    """The image files of a calibration folder, sorted."""
    return sorted(
        p for p in Path(folder).iterdir() if p.suffix.lower() in PHOTO_SUFFIXES and not p.name.startswith(".")
    )


def photos_digest(photos: Sequence[Path], board_file: Path) -> str:
    """sha256 over the photos' and the board file's contents: the key of a cached calibration."""
    h = hashlib.sha256()
    for p in [*photos, board_file]:
        h.update(p.name.encode())
        h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


def session_intrinsics(calibration: Path, cache_dir: Path | None = None) -> CameraIntrinsics:
    """Intrinsics for a session: ``calibration`` is camera.yaml, or a folder with camera.yaml, or a folder
    of ChArUco photos with charuco.yaml (calibrated once, cached in ``cache_dir`` by content digest)."""
    calibration = Path(calibration)
    if calibration.is_file():
        return read_camera_yaml(calibration)
    if not calibration.is_dir():
        raise CalibrationError(
            f"{calibration}: no camera.yaml and no calibration folder",
            reason="missing_file",
            path=str(calibration),
        )
    if (calibration / "camera.yaml").is_file():
        return read_camera_yaml(calibration / "camera.yaml")
    board_file = calibration / "charuco.yaml"
    photos = calibration_photos(calibration)
    if not board_file.is_file():
        raise CalibrationError(
            f"{calibration}: neither camera.yaml nor charuco.yaml (the board of the {len(photos)} photos)",
            reason="missing_file",
            path=str(calibration),
        )
    digest = photos_digest(photos, board_file)
    cached = cache_dir / f"camera-{digest[:16]}.yaml" if cache_dir else None
    if cached is not None and cached.is_file():
        return read_camera_yaml(cached)
    intr = calibrate_charuco(photos, read_board_yaml(board_file))
    log.info("%s: calibrated from %d views, RMS %.3f px", calibration, intr.views, intr.rms_px)
    if cached is not None:
        write_camera_yaml(cached, intr)
    return intr
