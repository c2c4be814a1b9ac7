"""The simulator's encoder: real H.264 / HEVC Main10 clips that PyAV reads back as asked."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest

from capture.simulate.video import PlanarFrame, VideoSpec, VideoSpecError, VideoWriter, rgb_to_yuv420

COLOURS = np.array(
    [[200, 50, 50], [40, 160, 60], [30, 60, 200], [128, 128, 128], [250, 240, 230], [20, 20, 20]], np.uint8
)


def _bars(w: int, h: int) -> np.ndarray:
    """Six vertical colour bars plus a white block in the top-left corner (to see orientation)."""
    img = np.zeros((h, w, 3), np.uint8)
    for i, c in enumerate(COLOURS):
        img[:, i * w // 6 : (i + 1) * w // 6] = c
    img[: h // 8, : w // 8] = 255
    return img


def _write(path: Path, spec: VideoSpec, img: np.ndarray, seed: int = 0) -> np.ndarray:
    times = spec.frame_times_s(np.random.default_rng(seed))
    with VideoWriter(path, spec) as w:
        for t in times:
            w.write(img, float(t))
    return times


@pytest.mark.parametrize(("codec", "pix_fmt", "bits"), [("h264", "yuv420p", 8), ("hevc", "yuv420p10le", 10)])
def test_clip_decodes_with_the_asked_codec_size_rate_and_count(tmp_path: Path, codec, pix_fmt, bits):
    spec = VideoSpec(codec=codec, width=320, height=180, fps=25, duration_s=0.48)
    path = tmp_path / "clip.mp4"
    _write(path, spec, _bars(320, 180))
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        assert s.codec_context.name == codec
        assert (s.width, s.height) == (320, 180)
        frames = list(c.decode(s))
        assert frames[0].format.name == pix_fmt
        assert len(frames) == spec.n_frames == 12
        assert s.average_rate == Fraction(25)
        times = [f.time for f in frames]
        assert np.allclose(np.diff(times), 1 / 25, atol=1e-6)
        if codec == "hevc":
            cc = s.codec_context
            # Tagged like an iPhone HLG clip: BT.2020 primaries and matrix, ARIB STD-B67 transfer.
            assert (cc.color_primaries, cc.color_trc, cc.colorspace) == (9, 18, 9)
            assert s.codec_tag == "hvc1"
            assert frames[0].to_ndarray().dtype == np.uint16
            assert frames[0].to_ndarray().max() > 255  # really 10-bit samples
    assert spec.bit_depth == bits


@pytest.mark.parametrize("rotation", [90, -90, 180])
@pytest.mark.parametrize("codec", ["h264", "hevc"])
def test_rotation_metadata_round_trips_and_the_display_image_is_upright(tmp_path: Path, rotation, codec):
    spec = VideoSpec(codec=codec, width=192, height=96, fps=30, duration_s=0.1, rotation_deg=rotation)
    w, h = spec.display_size
    assert (w, h) == ((96, 192) if rotation in (90, -90) else (192, 96))
    img = np.zeros((h, w, 3), np.uint8)
    img[: h // 4, : w // 4] = 255  # white block top-left as displayed
    path = tmp_path / "rot.mp4"
    _write(path, spec, img)
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        assert (s.width, s.height) == (192, 96)  # stored like a phone sensor writes it
        f = next(c.decode(s))
        assert f.rotation % 360 == rotation % 360
        shown = np.rot90(f.to_ndarray(format="rgb24"), k=f.rotation // 90)
    assert shown.shape == (h, w, 3)
    assert shown[: h // 4 - 2, : w // 4 - 2].mean() > 240
    assert shown[h // 2 :, w // 2 :].mean() < 15


def test_variable_frame_rate_timestamps_are_exact_and_uneven(tmp_path: Path):
    spec = VideoSpec(width=160, height=96, fps=30, duration_s=1.0, vfr=True)
    path = tmp_path / "vfr.mp4"
    times = _write(path, spec, _bars(160, 96), seed=3)
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        assert s.time_base == Fraction(1, 90000)
        got = np.array([f.time for f in c.decode(s)])
    assert np.allclose(got, times, atol=1e-9)
    steps = np.diff(got)
    assert np.all(steps > 0)
    assert steps.std() > 0.05 / 30  # clearly not constant
    assert abs(steps.mean() - 1 / 30) < 0.2 / 30


def test_colours_survive_encoding(tmp_path: Path):
    spec = VideoSpec(width=192, height=64, fps=30, duration_s=0.1)
    path = tmp_path / "bars.mp4"
    img = _bars(192, 64)
    _write(path, spec, img)
    with av.open(str(path)) as c:
        got = next(c.decode(video=0)).to_ndarray(format="rgb24")  # PyAV converts with the clip's BT.709
    for i, col in enumerate(COLOURS):
        assert np.abs(got[40, i * 32 + 16].astype(int) - col).max() <= 4


def test_hevc_samples_are_the_hlg_signal_of_the_picture(tmp_path: Path):
    spec = VideoSpec(codec="hevc", width=192, height=64, fps=30, duration_s=0.1)
    path = tmp_path / "hlg.mp4"
    img = np.full((64, 192, 3), 128, np.uint8)
    img[:, 96:] = 250
    _write(path, spec, img)
    with av.open(str(path)) as c:
        y = next(c.decode(video=0)).to_ndarray()[:64]  # the Y plane, 10-bit limited range
    want_y, _, _ = rgb_to_yuv420(img, 10)
    assert abs(int(np.median(y[:, :96])) - int(want_y[0, 0])) <= 4
    assert abs(int(np.median(y[:, 96:])) - int(want_y[0, -1])) <= 4
    # HLG lifts mid-grey well above its 8-bit share of the range (gamma 2.4 light through the HLG curve).
    assert (want_y[0, 0] - 64) / 876 > 0.6


def test_bad_specs_and_frames_are_refused_by_name(tmp_path: Path):
    with pytest.raises(VideoSpecError, match="even"):
        VideoSpec(width=321, height=180)
    with pytest.raises(VideoSpecError, match="codec"):
        VideoSpec(codec="vp9")
    with pytest.raises(VideoSpecError, match="rotation"):
        VideoSpec(rotation_deg=45)
    spec = VideoSpec(width=64, height=32, duration_s=0.1)
    with VideoWriter(tmp_path / "x.mp4", spec) as w, pytest.raises(VideoSpecError, match="expected"):
        w.write(np.zeros((64, 32, 3), np.uint8), 0.0)
    frame = PlanarFrame(64, 32, 8)
    with pytest.raises(VideoSpecError, match="even"):
        frame.paste_rgb(np.zeros((4, 4, 3), np.uint8), 3, 2)
