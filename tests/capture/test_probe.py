"""Probe: codec, bit depth, display size, rate from timestamps, VFR, rotation; protocol checks; bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from capture.probe import check_probe, probe_video, require_conforming, sha256_file
from capture.records import ProbeError
from protocols import TakeSpec
from tests.capture.ingest_media import encode_video, truncate


def _frames(n: int, w: int = 320, h: int = 180):
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    for i in range(n):
        yield np.roll(base, i, axis=1)


@pytest.fixture(scope="module")
def videos(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("probe")
    vfr_times = list(np.cumsum([0.0] + [1 / 30] * 9 + [1 / 15] * 5 + [1 / 30] * 5))
    return {
        "h264": encode_video(d / "h264.mp4", _frames(20), fps=30),
        "hevc10": encode_video(d / "hevc10.mp4", _frames(12), fps=30, codec="hevc10"),
        "portrait": encode_video(d / "portrait.mp4", _frames(10), fps=30, rotation_deg=90),
        "fps25": encode_video(d / "fps25.mp4", _frames(20), fps=25),
        "vfr": encode_video(d / "vfr.mp4", _frames(20), fps=30, times_s=vfr_times),
    }


def test_probe_h264(videos: dict[str, Path]) -> None:
    p = probe_video(videos["h264"])
    assert (p.codec, p.bit_depth, p.pix_fmt) == ("h264", 8, "yuv420p")
    assert (p.width, p.height, p.rotation_deg) == (320, 180, 0)
    assert p.frame_count == 20
    assert p.fps == pytest.approx(30, abs=0.01)
    assert not p.variable_frame_rate
    assert p.duration_s == pytest.approx(20 / 30, abs=1e-3)


def test_probe_hevc_main10(videos: dict[str, Path]) -> None:
    p = probe_video(videos["hevc10"])
    assert (p.codec, p.bit_depth, p.pix_fmt) == ("hevc", 10, "yuv420p10le")
    assert p.frame_count == 12
    assert "Main 10" in p.profile


def test_probe_portrait_reports_display_size(videos: dict[str, Path]) -> None:
    p = probe_video(videos["portrait"])
    assert p.rotation_deg == 90
    assert (p.width, p.height) == (180, 320)
    assert (p.stored_width, p.stored_height) == (320, 180)


def test_probe_variable_frame_rate(videos: dict[str, Path]) -> None:
    p = probe_video(videos["vfr"])
    assert p.variable_frame_rate
    assert p.min_interval_s == pytest.approx(1 / 30, abs=2e-3)
    assert p.max_interval_s == pytest.approx(1 / 15, abs=2e-3)
    span = 9 / 30 + 5 / 15 + 5 / 30
    assert p.fps == pytest.approx(19 / span, rel=1e-3)  # mean rate from timestamps, not the container's 30


def test_checks_against_take_spec(videos: dict[str, Path]) -> None:
    spec = TakeSpec(min_duration_s=0.5, fps=30, width=180, height=320, fps_tolerance=0.5)
    assert check_probe(probe_video(videos["h264"]), spec) == []  # landscape passes a portrait spec
    reasons = {p.reason for p in check_probe(probe_video(videos["fps25"]), spec)}
    assert reasons == {"wrong_fps"}
    long_spec = TakeSpec(min_duration_s=2, fps=30, width=640, height=360)
    reasons = {p.reason for p in check_probe(probe_video(videos["h264"]), long_spec)}
    assert reasons == {"too_short", "wrong_size"}


def test_strict_raises_lenient_warns(videos: dict[str, Path]) -> None:
    spec = TakeSpec(min_duration_s=0.5, fps=30, width=320, height=180)
    probe = probe_video(videos["fps25"])
    with pytest.raises(ProbeError, match="25.000 fps") as err:
        require_conforming(probe, spec, strict=True)
    assert err.value.reason == "wrong_fps"
    assert [p.reason for p in require_conforming(probe, spec, strict=False)] == ["wrong_fps"]


def _bad_file(kind: str, d: Path, good: Path) -> Path:
    path = d / f"{kind}.mp4"
    if kind == "empty_file":
        path.write_bytes(b"")
    elif kind == "unreadable":
        path.write_text("hello, not a video")
    elif kind == "truncated":
        path.write_bytes(good.read_bytes())
        truncate(path, 0.5)
    return path


@pytest.mark.parametrize("reason", ["missing_file", "empty_file", "unreadable", "truncated"])
def test_bad_files_name_file_and_reason(tmp_path: Path, videos: dict[str, Path], reason: str) -> None:
    path = _bad_file(reason, tmp_path, videos["h264"])
    with pytest.raises(ProbeError) as err:
        probe_video(path)
    assert err.value.reason == reason
    assert str(path) in str(err.value)


def test_sha256_matches_hashlib(tmp_path: Path) -> None:
    import hashlib

    data = bytes(range(256)) * 9000
    (tmp_path / "f").write_bytes(data)
    assert sha256_file(tmp_path / "f", chunk_bytes=4096) == hashlib.sha256(data).hexdigest()
