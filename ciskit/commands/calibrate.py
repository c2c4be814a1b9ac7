"""``ciskit calibrate PHOTOS... --board charuco.yaml --out camera.yaml``: camera intrinsics from ChArUco photos."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="camera intrinsics from ChArUco photos (for the AprilTag phone pose)",
        description="Detect the ChArUco board in each photo, calibrate the camera and write camera.yaml; "
        "prints the RMS reprojection error.",
    )
    p.add_argument(
        "photos", nargs="+", type=Path, metavar="PHOTO", help="photos of the board, or a folder of them"
    )
    p.add_argument("--board", type=Path, required=True, help="the board description (charuco.yaml)")
    p.add_argument("--out", type=Path, required=True, help="camera.yaml to write")
    p.set_defaults(handler=_calibrate)


def _calibrate(args: argparse.Namespace) -> int:
    from capture.calibrate import calibrate_charuco, calibration_photos, read_board_yaml, write_camera_yaml

    photos: list[Path] = []
    for p in args.photos:
        if p.is_dir():
            photos += calibration_photos(p)
        elif p.is_file():
            photos.append(p)
        else:
            raise FileNotFoundError(f"{p}: no such photo or folder")
    intr = calibrate_charuco(photos, read_board_yaml(args.board))
    write_camera_yaml(args.out, intr)
    K = intr.K
    print(
        f"calibrated from {intr.views} of {len(photos)} photos ({intr.width}x{intr.height}): "
        f"RMS {intr.rms_px:.3f} px; fx {K[0, 0]:.1f} fy {K[1, 1]:.1f} cx {K[0, 2]:.1f} cy {K[1, 2]:.1f}"
    )
    print(f"wrote {args.out}")
    return 0
