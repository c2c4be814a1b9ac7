"""ChArUco calibration photos of the rear camera, and the ``charuco.yaml`` that describes the board.

The board is OpenCV 5's :class:`cv2.aruco.CharucoBoard` (default, non-legacy pattern) printed on paper
with a white margin, photographed from about a dozen tilted views by the same distortion-free pinhole
model that takes the AprilTag photos, so ``cv2.calibrateCamera`` on these photos recovers its intrinsics.
Board frame (OpenCV's): origin at the board's top-left chessboard corner, x right, y down, z into the board.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from capture.simulate.tagphoto import (
    PinholeCamera,
    add_sensor_effects,
    encode_jpeg,
    plane_homography,
    warp_texture_into,
)
from protocols import write_bytes_atomic, write_text_atomic

BOARD_FILE = "charuco.yaml"


@dataclass(frozen=True)
class CharucoSpec:
    """A printable ChArUco board (fits A4 landscape with a margin)."""

    dictionary: str = "DICT_5X5_100"
    squares_x: int = 11
    squares_y: int = 8
    square_m: float = 0.024
    marker_m: float = 0.018
    margin_m: float = 0.012

    def board(self) -> cv2.aruco.CharucoBoard:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary
        )

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def to_yaml(self) -> str:
        doc = {
            "board": "charuco",
            "dictionary": self.dictionary,
            "squares_x": self.squares_x,
            "squares_y": self.squares_y,
            "square_m": self.square_m,
            "marker_m": self.marker_m,
            "legacy_pattern": False,
            "note": "cv2.aruco.CharucoBoard((squares_x, squares_y), square_m, marker_m, dictionary)",
        }
        return yaml.safe_dump(doc, sort_keys=False)


@dataclass(frozen=True)
class CalibrationView:
    """One photo's truth: X_cam = R_cam_board X_board + t_cam_board_m."""

    R_cam_board: np.ndarray
    t_cam_board_m: np.ndarray


def calibration_views(
    spec: CharucoSpec, camera: PinholeCamera, n_views: int, rng: np.random.Generator
) -> list[CalibrationView]:
    """Board poses a person would use: tilted 10-40 degrees in varied directions, filling much of the frame."""
    bw, bh = spec.size_m
    centre = np.array([bw / 2, bh / 2, 0.0])
    views: list[CalibrationView] = []
    # Distance at which the board spans about 60 % of the image's shorter side.
    fill = 0.6 * min(camera.width, camera.height) / camera.fx
    base_dist = max(bw, bh) / fill
    for i in range(n_views):
        tilt = np.radians(rng.uniform(10, 40))
        azim = 2 * np.pi * (i / n_views) + rng.uniform(-0.3, 0.3)
        # Viewing direction (camera z) in the board frame: into the board, tilted away from its normal.
        z = np.array([np.sin(tilt) * np.cos(azim), np.sin(tilt) * np.sin(azim), np.cos(tilt)])
        roll = np.radians(rng.uniform(-20, 20))
        x0 = np.array([np.cos(roll), np.sin(roll), 0.0])
        x = x0 - (x0 @ z) * z
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R_board_cam = np.column_stack([x, y, z])
        aim = centre + np.array([rng.uniform(-0.1, 0.1) * bw, rng.uniform(-0.1, 0.1) * bh, 0.0])
        dist = base_dist * rng.uniform(0.85, 1.25)
        C = aim - dist * z
        R_cam_board = R_board_cam.T
        views.append(CalibrationView(R_cam_board, -R_cam_board @ C))
    return views


def render_charuco_photo(
    spec: CharucoSpec,
    camera: PinholeCamera,
    view: CalibrationView,
    rng: np.random.Generator,
    *,
    blur_sigma_px: float = 1.0,
    noise_sigma: float = 2.5,
) -> np.ndarray:
    """One grey photo (H, W) uint8 of the paper board lying on a darker desk."""
    img = np.empty((camera.height, camera.width), np.uint8)
    img[...] = 70
    bw, bh = spec.size_m
    m = spec.margin_m
    # Texels about half a photo pixel at the board's nearest point keep edges sharp after area-averaging.
    depth = view.t_cam_board_m[2]
    texel_m = max(5e-5, 0.5 * depth / camera.fx)
    squares_px = int(np.ceil(spec.square_m / texel_m))
    texel_m = spec.square_m / squares_px
    margin_px = int(round(m / texel_m))
    board_img = spec.board().generateImage(
        (spec.squares_x * squares_px + 2 * margin_px, spec.squares_y * squares_px + 2 * margin_px),
        marginSize=margin_px,
        borderBits=1,
    )
    paper = (board_img.astype(np.float32) * (215 / 255.0) + 20).astype(np.uint8)  # matte paper, ink not black
    H = plane_homography(camera, view.R_cam_board, view.t_cam_board_m, (-margin_px * texel_m,) * 2, texel_m)
    warp_texture_into(img, paper, H, border_value=235, supersample=2)
    out = add_sensor_effects(img, rng, blur_sigma_px, noise_sigma)
    return out


def write_calibration(
    folder: Path,
    camera: PinholeCamera,
    rng: np.random.Generator,
    n_views: int = 14,
    spec: CharucoSpec | None = None,
    quality: int = 92,
) -> list[Path]:
    """Write ``charuco_NN.jpg`` photos and ``charuco.yaml`` into ``folder`` (atomically); returns the photos."""
    spec = spec or CharucoSpec()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, view in enumerate(calibration_views(spec, camera, n_views, rng)):
        path = folder / f"charuco_{i:02d}.jpg"
        write_bytes_atomic(path, encode_jpeg(render_charuco_photo(spec, camera, view, rng), quality))
        paths.append(path)
    write_text_atomic(folder / BOARD_FILE, spec.to_yaml())
    return paths
