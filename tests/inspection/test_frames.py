"""The selfie frames a recording shows are upright and unmirrored, as ingest sees them."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import simplejpeg

from inspection.recording import RecordingOptions
from inspection.take import encoded_frames
from tests.capture.ingest_media import encode_video


def _scene() -> np.ndarray:
    """A 320x240 picture that no rotation or mirror maps onto itself: a bright block near one corner."""
    img = np.full((240, 320, 3), 40, np.uint8)
    img[20:80, 30:110] = 230
    img[150:200, 250:290] = 120
    return img


@pytest.mark.parametrize(
    ("rotation", "mirrored"), [(r, m) for r, m in itertools.product((0, 90), (False, True)) if r or m]
)
def test_frames_follow_the_display_matrix_and_the_sessions_mirror(
    tmp_path: Path, rotation: int, mirrored: bool
) -> None:
    scene = _scene()
    k = -(rotation // 90)
    stored = np.ascontiguousarray(np.rot90(scene[:, ::-1] if mirrored else scene, k=k))
    video = encode_video(tmp_path / "v.mp4", [stored] * 2, fps=30, rotation_deg=rotation, mirrored=mirrored)
    opts = RecordingOptions(frame_width_px=320)
    first = next(iter(encoded_frames(video, opts)))
    shown = simplejpeg.decode_jpeg(first.jpeg).astype(int)
    assert shown.shape == scene.shape
    assert np.abs(shown - scene).mean() < 6
    # a phone that saved the mirror image without saying so: the session's declaration flips it back
    plain = encode_video(tmp_path / "plain.mp4", [np.ascontiguousarray(scene[:, ::-1])] * 2, fps=30)
    declared = next(iter(encoded_frames(plain, opts, mirror=True)))
    assert np.abs(simplejpeg.decode_jpeg(declared.jpeg).astype(int) - scene).mean() < 6
