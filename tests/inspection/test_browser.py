"""The default layout in the real web viewer: headless Chromium screenshots the served recording."""

from __future__ import annotations

import os
import shutil
import urllib.parse
from pathlib import Path

import cv2
import numpy as np
import pytest

from inspection import RecordingOptions, record_session, serve_rrd
from tests.inspection.cdp import chromium_binary, screenshot
from tests.inspection.conftest import Fixture
from tests.inspection.test_cli import free_port

WIDTH, HEIGHT = 1600, 1000


def layout_check(png: Path) -> dict[str, bool]:
    """What the screenshot shows, by colour in the areas of the default layout (1600x1000 window)."""
    img = cv2.imread(str(png))[:, :, ::-1].astype(np.int32)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    h, w = r.shape

    def area(x0: float, x1: float, y0: float, y1: float) -> tuple[slice, slice]:
        return slice(int(y0 * h), int(y1 * h)), slice(int(x0 * w), int(x1 * w))

    room, frame, crops, plot = (
        area(0, 0.4, 0.04, 0.73),
        area(0.4, 0.85, 0.05, 0.5),
        area(0.85, 1, 0.05, 0.5),
        area(0.4, 1, 0.5, 0.79),
    )
    greenish = (g > r + 50) & (g > b + 50)  # regions coloured by valid share
    cyan = (b > 180) & (g > 140) & (r < 110)  # the left iris, on frame and crop
    magenta = (r > 180) & (b > 140) & (g < 130)  # the right iris
    saturated = (np.max(img, -1) - np.min(img, -1)) > 80
    grey_levels = len(np.unique(img[frame][..., 0][np.abs(r[frame] - b[frame]) < 6]))
    return {
        "loaded": float(img.std()) > 30,
        "room": int(greenish[room].sum()) > 500,
        "frame": grey_levels > 60,
        "crops": int(cyan[crops].sum()) > 200 and int(magenta[crops].sum()) > 200,
        "irises on frame": int(cyan[frame].sum()) > 50 and int(magenta[frame].sum()) > 50,
        "validity timeline": int(saturated[plot].sum()) > 300,
    }


@pytest.mark.browser
@pytest.mark.slow
def test_web_viewer_shows_room_frame_crops_and_validity(tiny: Fixture, tmp_path: Path) -> None:
    if chromium_binary() is None:
        pytest.skip("chromium is not installed (apt-get install chromium, or `make browser`)")
    out = tmp_path / "session.rrd"
    record_session(
        out, session_dir=tiny.session_dir, work_dir=tiny.work_dir, options=RecordingOptions(frame_step=1)
    )
    web, grpc = free_port(), free_port()
    proc = serve_rrd(out, web_port=web, grpc_port=grpc)
    png = tmp_path / "viewer.png"
    try:
        url = f"http://127.0.0.1:{web}/?url=" + urllib.parse.quote(
            f"rerun+http://127.0.0.1:{grpc}/proxy", safe=""
        )
        # Software WebGL takes ~40 s to bring the viewer up on two shared cores: look every 10 s after 30 s.
        screenshot(
            url, png, wait_s=30, width=WIDTH, height=HEIGHT, ready=lambda p: all(layout_check(p).values())
        )
        seen = layout_check(png)
    finally:
        proc.terminate()
        proc.wait(timeout=20)
        keep = os.environ.get("CISKIT_SCREENSHOT_DIR")
        if keep and png.exists():
            Path(keep).mkdir(parents=True, exist_ok=True)
            shutil.copy(png, Path(keep) / "inspect-viewer.png")
    assert all(seen.values()), f"{png}: {seen}"
