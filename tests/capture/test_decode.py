"""Decode: plane views equal the decoder's pixels, exact timestamps, rotation mapping, 10-bit planes."""

from __future__ import annotations

import threading
from pathlib import Path

import av
import numpy as np
import pytest

from capture.decode import Orientation, Segment, iter_frames, plan_segments, yuv420_to_rgb
from capture.probe import probe_video
from capture.records import DecodeError, ProbeError
from tests.capture.ingest_media import encode_video


def _frames(n: int, w: int = 320, h: int = 180):
    rng = np.random.default_rng(1)
    base = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    for i in range(n):
        yield np.roll(base, 3 * i, axis=0)


@pytest.mark.parametrize("mirrored", [False, True])
@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_orientation_maps_points_like_rot90_then_fliplr(k: int, mirrored: bool) -> None:
    rng = np.random.default_rng(k)
    stored = rng.integers(0, 1000, (7, 11))
    o = Orientation(90 * k if k < 3 else -90, stored_width=11, stored_height=7, mirrored=mirrored)
    disp = o.to_display_image(stored)
    want = np.rot90(stored, k)
    assert np.array_equal(disp, want[:, ::-1] if mirrored else want)
    assert disp.shape[::-1] == o.display_size
    A = o.stored_from_display_matrix()
    for yd in range(disp.shape[0]):
        for xd in range(disp.shape[1]):
            xs, ys = o.to_stored(xd, yd)
            assert disp[yd, xd] == stored[int(ys), int(xs)]
            assert o.to_display(xs, ys) == (xd, yd)
            assert np.allclose(A @ [xd, yd, 1], [xs, ys])


@pytest.mark.parametrize("mirrored", [False, True])
@pytest.mark.parametrize("rotation", [0, 90, 180, -90])
def test_display_matrix_rotation_and_mirror_are_both_read(
    tmp_path: Path, rotation: int, mirrored: bool
) -> None:
    """PyAV's frame.rotation reads a mirror alone as -180 degrees (upside down) and drops it from the others;
    the decoder reads the matrix itself, as ffmpeg's autorotate does (display = fliplr(rot90(stored)))."""
    path = encode_video(tmp_path / "m.mp4", _frames(2), fps=30, rotation_deg=rotation, mirrored=mirrored)
    f = next(iter_frames(path))
    assert (f.orientation.rotation_deg % 360, f.orientation.mirrored) == (rotation % 360, mirrored)
    p = probe_video(path)
    assert (p.rotation_deg % 360, p.mirrored) == (rotation % 360, mirrored)
    assert (p.width, p.height) == ((180, 320) if rotation in (90, -90) else (320, 180))


def test_a_display_matrix_that_is_no_quarter_turn_is_refused(tmp_path: Path) -> None:
    path = encode_video(tmp_path / "tilted.mp4", _frames(2, 64, 48), fps=30, rotation_deg=30)
    with pytest.raises(DecodeError, match="tilted.mp4.*not a quarter turn") as exc:
        next(iter_frames(path))
    assert exc.value.reason == "unsupported_orientation"
    with pytest.raises(ProbeError, match="tilted.mp4.*not a quarter turn"):
        probe_video(path)


def test_planes_are_the_decoded_pixels_and_times_exact(tmp_path: Path) -> None:
    times = [0.0, 0.04, 0.07, 0.12, 0.2, 0.21, 0.3]
    path = encode_video(tmp_path / "v.mp4", _frames(len(times)), fps=30, times_s=times)
    got = []
    for f in iter_frames(path):
        yuv = f.frame.to_ndarray(format="yuv420p")
        h, w = f.luma.shape
        assert np.array_equal(f.planes[0], yuv[:h])
        assert f.planes[1].shape == (h // 2, w // 2)
        assert f.luma.dtype == np.uint8 and f.bit_depth == 8
        got.append(f.time_s)
    assert got == pytest.approx(times, abs=1e-9)


def test_hevc_main10_planes_are_uint16(tmp_path: Path) -> None:
    path = encode_video(tmp_path / "v10.mp4", _frames(4), fps=30, codec="hevc10")
    frames = list(f.luma.copy() for f in iter_frames(path))
    assert len(frames) == 4
    assert frames[0].dtype == np.uint16
    assert 300 < frames[0].max() <= 1023  # genuinely 10-bit values, not 8-bit in a wide type


def test_rotation_is_reported_not_applied(tmp_path: Path) -> None:
    path = encode_video(tmp_path / "p.mp4", _frames(3), fps=30, rotation_deg=-90)
    f = next(iter_frames(path))
    assert f.luma.shape == (180, 320)  # stored pixels
    assert f.orientation.rotation_deg == -90
    assert f.orientation.display_size == (180, 320)


def test_prefetched_frames_equal_direct_ones_while_held(tmp_path: Path) -> None:
    """Frames decoded ahead on the prefetch thread are the same frames, still valid while referenced
    (every frame is held to the end here, far past the prefetch depth)."""
    times = [0.0, 0.04, 0.07, 0.12, 0.2, 0.21, 0.3, 0.33, 0.4]
    path = encode_video(tmp_path / "v.mp4", _frames(len(times)), fps=30, times_s=times)
    direct = [(f.index, f.time_s, f.luma.copy(), f.planes[2].copy()) for f in iter_frames(path)]
    held = list(iter_frames(path, prefetch=2))
    assert [(f.index, f.time_s) for f in held] == [(i, t) for i, t, _, _ in direct]
    for f, (_, _, y, v) in zip(held, direct, strict=True):
        assert np.array_equal(f.luma, y) and np.array_equal(f.planes[2], v)


def test_prefetch_raises_decode_errors_in_the_consumer(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video at all" * 100)
    with pytest.raises(DecodeError) as err:
        next(iter_frames(bad, prefetch=3))
    assert err.value.reason == "unreadable" and str(bad) in str(err.value)


def test_closing_a_prefetched_iterator_stops_its_thread(tmp_path: Path) -> None:
    path = encode_video(tmp_path / "v.mp4", _frames(12), fps=30)
    frames = iter_frames(path, prefetch=2)
    assert next(frames).index == 0
    assert any(t.name == "decode-prefetch" for t in threading.enumerate())
    frames.close()
    assert not any(t.name == "decode-prefetch" for t in threading.enumerate())


@pytest.mark.parametrize("codec", ["h264", "hevc10"])
def test_small_conversions_reuse_one_frame_and_equal_a_fresh_one(tmp_path: Path, codec: str) -> None:
    """yuv420_to_rgb converts from one reused frame per size (and keeps its swscale context): each result
    must equal a conversion from a frame of its own, and stay so after later calls of other sizes."""
    path = encode_video(tmp_path / f"v-{codec}.mp4", _frames(2), fps=30, codec=codec)
    frame = next(iter_frames(path))
    fmt = "yuv420p10le" if frame.bit_depth == 10 else "yuv420p"
    y, u, v = frame.planes
    got, want = [], []
    for x0, side in [
        (0, 64),
        (40, 32),
        (100, 64),
        (8, 32),
        (60, 64),
    ]:  # sizes interleaved: one cache entry each
        ys, cs = (
            y[20 : 20 + side, x0 : x0 + side],
            (slice(10, 10 + side // 2), slice(x0 // 2, x0 // 2 + side // 2)),
        )
        planes = (ys, u[cs], v[cs])
        got.append(yuv420_to_rgb(frame, *planes))
        arr = np.concatenate([p.reshape(-1) for p in planes]).reshape(side * 3 // 2, side)
        fresh = av.VideoFrame.from_ndarray(arr, format=fmt).reformat(
            format="rgb24",
            src_colorspace=frame.sws_colorspace,
            src_color_range=frame.color_range,
            dst_color_range="JPEG",
        )
        want.append(fresh.to_ndarray())
    assert len({g.tobytes() for g in got}) == len(got)  # different pixels in, different pixels out
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g, w)


@pytest.mark.parametrize(("codec", "vfr"), [("h264", False), ("hevc10", False), ("h264", True)])
def test_segments_decode_the_frames_one_decoder_does(tmp_path: Path, codec: str, vfr: bool) -> None:
    """A keyframe every 12 frames with B-frames between (HEVC: open GOPs, whose leading frames are stored
    after their keyframe; and a variable frame rate, as phones record): the segments' frames, indices,
    times and pixels, one after the other, are the whole video's."""
    rng = np.random.default_rng(5)
    times = list(np.cumsum(rng.integers(12, 30, 40)) / 600 - 12 / 600) if vfr else None
    path = encode_video(tmp_path / "v.mp4", _frames(40), fps=30, codec=codec, gop=12, times_s=times)
    probe = probe_video(path)
    assert [k[0] for k in probe.keyframes] == [0, 12, 24, 36]
    segments = plan_segments(probe.frame_count, probe.keyframes, 3, min_frames=4)
    assert [(s.start_index, s.stop_index) for s in segments] == [(0, 12), (12, 24), (24, 40)]

    def seen(frames):
        return [(f.index, f.time_s, f.luma.tobytes(), f.planes[1].tobytes()) for f in frames]

    whole = seen(iter_frames(path))
    parts = [seen(iter_frames(path, segment=s, prefetch=2)) for s in segments]
    assert [len(p) for p in parts] == [s.frames for s in segments]
    assert [f for p in parts for f in p] == whole
    if times is not None:
        assert probe.variable_frame_rate and [f[1] for f in whole] == pytest.approx(times, abs=1e-9)


def test_segments_are_cut_at_the_keyframes_nearest_equal_shares() -> None:
    every_60 = tuple((i, 1500 * i) for i in range(0, 900, 60))
    halves = plan_segments(900, every_60, 2, min_frames=60)
    assert halves == (Segment(0, 0, 420, 630000), Segment(420, 630000, 900, None))
    thirds = plan_segments(900, every_60, 3, min_frames=60)
    assert [s.start_index for s in thirds] == [0, 300, 600] and sum(s.frames for s in thirds) == 900
    # a keyframe every 250 frames (x264's default): the cut nearest the middle, however uneven
    assert [s.frames for s in plan_segments(900, ((0, 0), (250, 1), (500, 2), (750, 3)), 2, 60)] == [500, 400]
    # no second keyframe, one too near either end, a first frame that is no keyframe, one part asked for
    for frames, keys, parts in (
        (180, ((0, 0),), 2),
        (360, ((0, 0), (330, 9)), 2),
        (360, ((0, 0), (30, 9)), 2),
        (360, ((5, 0), (180, 9)), 2),
        (900, every_60, 1),
    ):
        (only,) = plan_segments(frames, keys, parts, min_frames=60)
        assert (only.start_index, only.stop_index, only.stop_pts) == (0, frames, None)
