"""Crops cut from the decoded planes (colour, rotation, scale) and their measurements."""

from __future__ import annotations

import itertools
from pathlib import Path

import cv2
import numpy as np
import pytest

from capture.crops import crop_box_in_frame, crop_video, cut_crop, decode_crop, encode_crop
from capture.decode import iter_frames, plan_segments
from capture.measure import aperture_mask, measure_crop
from capture.probe import probe_video
from capture.records import CROP_IRIS_RADII
from tests.capture.ingest_media import encode_video, face_scene, moving_frames


def _scene(w: int = 320, h: int = 240) -> np.ndarray:
    rng = np.random.default_rng(3)
    img = cv2.resize(
        rng.integers(0, 255, (h // 8, w // 8, 3), dtype=np.uint8), (w, h), interpolation=cv2.INTER_CUBIC
    )
    cv2.circle(img, (150, 110), 20, (40, 90, 160), -1)
    cv2.rectangle(img, (145, 100), (153, 106), (255, 255, 255), -1)
    return img


def _reference_crop(rgb_display: np.ndarray, x: float, y: float, r: float, n: int) -> np.ndarray:
    step = CROP_IRIS_RADII * r / n
    c0 = (n - 1) / 2
    M = np.array([[step, 0, x - c0 * step], [0, step, y - c0 * step]])
    return cv2.warpAffine(rgb_display, M, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)


@pytest.mark.parametrize("codec", ["h264", "hevc10"])
def test_crop_matches_full_frame_conversion(tmp_path: Path, codec: str) -> None:
    path = encode_video(tmp_path / "v.mp4", [_scene()] * 3, fps=30, codec=codec)
    frame = next(iter_frames(path))
    crop = cut_crop(frame, 150.3, 110.7, 20.0, 96)
    assert crop is not None and crop.rgb.shape == (96, 96, 3) and crop.luma.shape == (96, 96)
    full = frame.frame.to_ndarray(format="rgb24")  # swscale with the frame's own matrix, whole frame
    ref = _reference_crop(full, 150.3, 110.7, 20.0, 96)
    diff = np.abs(crop.rgb.astype(int) - ref.astype(int))[4:-4, 4:-4]
    # the crop interpolates chroma on its own half-size grid before the matrix (the reference converts
    # the whole frame first), and 10 -> 8 bits dithers: on this deliberately colourful texture that is
    # a few levels; flat colour is exact (test_hlg_crop_keeps_the_bt2020_matrix)
    assert diff.mean() < 3.5, diff.mean()
    assert np.median(diff) <= 2
    assert crop.luma.min() >= 0.0 and crop.luma.max() <= 1.0
    assert crop.iris_radius_crop_px == pytest.approx(96 / CROP_IRIS_RADII)
    # the crop's centre pixel maps back to the iris centre
    assert np.allclose(crop.to_crop(np.array([[150.3, 110.7]])), [[47.5, 47.5]])


def test_hlg_crop_keeps_the_bt2020_matrix(tmp_path: Path) -> None:
    flat = np.full((240, 320, 3), (40, 90, 160), np.uint8)
    frame = next(iter_frames(encode_video(tmp_path / "v.mp4", [flat] * 3, fps=30, codec="hevc10")))
    assert frame.bit_depth == 10 and int(frame.frame.colorspace) == 9
    crop = cut_crop(frame, 160.0, 120.0, 20.0, 32)
    assert crop is not None
    full = frame.frame.to_ndarray(format="rgb24")
    assert np.abs(crop.rgb[16, 16].astype(int) - full[120, 160].astype(int)).max() <= 1
    # cv2's BT.601 assumption would be several levels off on this colour
    bt601 = frame.frame.reformat(format="rgb24", src_colorspace="ITU601").to_ndarray()[120, 160]
    assert np.abs(bt601.astype(int) - full[120, 160].astype(int)).max() >= 3


def test_rotated_and_mirrored_video_crops_equal_upright_ones(tmp_path: Path) -> None:
    scene = _scene()
    up = next(iter_frames(encode_video(tmp_path / "up.mp4", [scene] * 2, fps=30)))
    for (rot, k), mirrored in itertools.product(((0, 0), (90, -1), (-90, 1), (180, 2)), (False, True)):
        if not rot and not mirrored:
            continue
        # the phone stores the display's mirror image turned, and says so in the display matrix
        stored = np.ascontiguousarray(np.rot90(scene[:, ::-1] if mirrored else scene, k=k))
        name = f"r{rot}{'m' if mirrored else ''}.mp4"
        frame = next(
            iter_frames(
                encode_video(tmp_path / name, [stored] * 2, fps=30, rotation_deg=rot, mirrored=mirrored)
            )
        )
        assert frame.orientation.display_size == (320, 240)
        a = cut_crop(up, 150.0, 110.0, 20.0, 64)
        b = cut_crop(frame, 150.0, 110.0, 20.0, 64)
        assert a is not None and b is not None
        assert np.abs(a.luma - b.luma)[3:-3, 3:-3].mean() < 0.02, name
        assert np.abs(a.rgb.astype(int) - b.rgb.astype(int))[3:-3, 3:-3].mean() < 6, name


def test_crop_out_of_frame_is_none(tmp_path: Path) -> None:
    frame = next(iter_frames(encode_video(tmp_path / "v.mp4", [_scene()] * 2, fps=30)))
    assert cut_crop(frame, 10.0, 110.0, 20.0) is None  # the square would leave the frame on the left
    assert not crop_box_in_frame(10.0, 110.0, 20.0, (320, 240))
    assert crop_box_in_frame(160.0, 120.0, 20.0, (320, 240))


def test_crop_scale_is_constant_across_distances(tmp_path: Path) -> None:
    """The same eye at two distances gives the same crop: the crop is normalised by the iris radius."""
    near = np.full((480, 640, 3), 200, np.uint8)
    cv2.circle(near, (320, 240), 60, (60, 80, 100), -1)
    cv2.circle(near, (320, 240), 25, (10, 10, 10), -1)
    cv2.rectangle(near, (330, 215), (350, 230), (255, 255, 255), -1)
    far = cv2.resize(near, (320, 240), interpolation=cv2.INTER_AREA)
    f_near = next(iter_frames(encode_video(tmp_path / "n.mp4", [near] * 2, fps=30)))
    f_far = next(iter_frames(encode_video(tmp_path / "f.mp4", [far] * 2, fps=30)))
    a = cut_crop(f_near, 319.5, 239.5, 60.0, 96)
    b = cut_crop(f_far, 159.5, 119.5, 30.0, 96)
    assert a is not None and b is not None
    ma, mb = measure_crop(a.luma), measure_crop(b.luma)
    assert ma.spot_present and mb.spot_present
    assert ma.spot_area_px == pytest.approx(mb.spot_area_px, rel=0.15)
    assert np.corrcoef(a.luma.ravel(), b.luma.ravel())[0, 1] > 0.97


def test_jpeg_round_trip() -> None:
    rgb = cv2.cvtColor(_scene()[:128, :128], cv2.COLOR_BGR2RGB)
    back = decode_crop(encode_crop(rgb, 90))
    assert back.shape == rgb.shape and np.abs(back.astype(int) - rgb.astype(int)).mean() < 3


# ------------------------------------------------------------------ measurements

N = 128
R = N / CROP_IRIS_RADII
C = (N - 1) / 2


def _eye(spot: tuple[int, int, int, int] | None = (70, 50, 12, 8), level: float = 1.0) -> np.ndarray:
    """A synthetic luma crop: sclera, a textured iris of the limbus radius, a dark pupil, a spot (x, y, w, h)."""
    rng = np.random.default_rng(0)
    img = np.full((N, N), 0.7, np.float32)
    cv2.circle(img, (64, 64), int(R), 0.3, -1, lineType=cv2.LINE_AA)
    img += rng.normal(0, 0.02, img.shape).astype(np.float32)
    cv2.circle(img, (64, 64), int(R * 0.4), 0.08, -1, lineType=cv2.LINE_AA)
    if spot is not None:
        x, y, w, h = spot
        img[y : y + h, x : x + w] = 1.0
    return np.clip(img * level, 0, 1)


def test_spot_geometry() -> None:
    m = measure_crop(_eye())
    assert m.spot_present
    assert m.spot_area_px == pytest.approx(96, abs=4)
    assert m.spot_cx_px == pytest.approx(70 + 5.5, abs=0.5)
    assert m.spot_cy_px == pytest.approx(50 + 3.5, abs=0.5)
    assert m.spot_bbox == (70.0, 50.0, 82.0, 58.0)
    assert m.spot_edge_cut == 0.0
    assert measure_crop(_eye(spot=None)).spot_present is False


def test_measures_do_not_depend_on_brightness() -> None:
    a, b = measure_crop(_eye()), measure_crop(_eye(level=0.45))
    assert b.spot_present and b.spot_area_px == a.spot_area_px
    assert b.sharpness == pytest.approx(a.sharpness, rel=0.02)
    assert b.mean_luma == pytest.approx(0.45 * a.mean_luma, rel=0.02)


def test_sharpness_falls_with_blur_and_motion_blur_is_directional() -> None:
    img = _eye()
    s = [
        measure_crop(cv2.GaussianBlur(img, (0, 0), sigma) if sigma else img).sharpness
        for sigma in (0, 1, 2, 4)
    ]
    assert s == sorted(s, reverse=True) and s[0] - s[-1] > 0.3
    k = np.zeros((1, 15), np.float32)
    k[0, :] = 1 / 15
    moved = measure_crop(cv2.filter2D(img, -1, k))
    defocus = measure_crop(cv2.GaussianBlur(img, (0, 0), 2))
    assert moved.motion_blur > 0.4
    assert defocus.motion_blur < 0.25
    assert moved.motion_blur > 2 * defocus.motion_blur


def test_sharpness_ignores_lid_edges_outside_the_opening() -> None:
    """A hard lid margin across the top of a blurred eye must not make the crop read sharp."""
    upper = np.array([[10, 64], [30, 40], [64, 34], [98, 40], [118, 64]], np.float64)
    lower = np.array([[10, 64], [30, 92], [64, 98], [98, 92], [118, 64]], np.float64)
    blurred = cv2.GaussianBlur(_eye(), (0, 0), 4)
    with_lid = blurred.copy()
    with_lid[:30] = 0.05  # dark lashes with a razor-sharp edge, all above the upper lid
    sharp = measure_crop(_eye(), (upper, lower)).sharpness
    a, b = measure_crop(blurred, (upper, lower)).sharpness, measure_crop(with_lid, (upper, lower)).sharpness
    assert b == pytest.approx(a, rel=0.1) and b < 0.6 * sharp
    # without the lids the lashes' long horizontal edge counts, and reads as a directional blur
    assert measure_crop(with_lid).motion_blur > measure_crop(with_lid, (upper, lower)).motion_blur + 0.2


def test_sharpness_in_limbus_radii_per_edge_width() -> None:
    """A streak of L limbus radii leaves an edge steepness across it of about 1/L (within a factor 2)."""
    r = N / CROP_IRIS_RADII
    for length_radii in (0.5, 1.0):
        taps = int(round(length_radii * r))
        k = np.full((1, taps), 1 / taps, np.float32)
        m = measure_crop(cv2.filter2D(_eye(), -1, k, borderType=cv2.BORDER_REFLECT))
        assert 0.5 / length_radii < m.sharpness < 2 / length_radii


def test_exposure_fractions() -> None:
    img = _eye(spot=None)
    img[:32] = 1.0
    img[-16:] = 0.0
    m = measure_crop(img)
    assert m.exposure_over == pytest.approx(32 / N, abs=0.01)
    assert m.exposure_under == pytest.approx(16 / N, abs=0.01)


def test_spot_cut_by_the_cornea_edge_and_by_the_lid() -> None:
    edge = measure_crop(_eye(spot=(int(C + R * 0.8), 60, 20, 8)))  # runs out past the limbus
    assert edge.spot_present and edge.spot_edge_cut is not None and edge.spot_edge_cut > 0.2
    # lids: the upper lid crosses the crop at y = 52, so a spot at y 46..58 is half under it
    upper = np.array([[10, 64], [30, 52], [64, 52], [98, 52], [118, 64]], np.float64)
    lower = np.array([[10, 64], [30, 100], [64, 110], [98, 100], [118, 64]], np.float64)
    assert aperture_mask((upper, lower), N)[80, 64] and not aperture_mask((upper, lower), N)[40, 64]
    img = _eye(spot=(60, 46, 12, 12))
    img[:52] = 0.55  # skin above the lid margin hides the top of the spot
    cut = measure_crop(img, (upper, lower))
    free = measure_crop(_eye(spot=(60, 70, 12, 8)), (upper, lower))
    assert cut.spot_under_lid is not None and cut.spot_under_lid > 0.2
    assert free.spot_under_lid == 0.0


def test_real_eye_crop_spot(shared_data: Path) -> None:
    """The I-Social-DB eye: iris centre about (172, 140), radius about 62 px, window reflection near (195, 133)."""
    grey = cv2.imread(str(shared_data / "eyes" / "isocialdb_002_002_L.jpg"), cv2.IMREAD_GRAYSCALE)
    luma = grey.astype(np.float32) / 255
    crop = _reference_crop(luma, 172, 140, 62, N)
    m = measure_crop(crop)
    assert m.spot_present
    x, y = (195 - 172) * N / (CROP_IRIS_RADII * 62) + C, (133 - 140) * N / (CROP_IRIS_RADII * 62) + C
    assert m.spot_cx_px == pytest.approx(x, abs=4) and m.spot_cy_px == pytest.approx(y, abs=4)
    assert 40 < m.spot_area_px < 400
    assert m.sharpness > 0.4 and m.motion_blur < 0.2


def test_a_take_in_segments_gives_the_same_rows_up_to_the_cut_and_finds_the_eyes_after_it(
    tmp_path: Path, shared_data: Path
) -> None:
    """Three segments on three threads, each from a keyframe with its own decoder and tracker: the rows of
    the first are those of one decoder's run byte for byte (crops included); after the cuts the trackers
    start afresh, so the centres may differ, but every frame is there once, in order, with its own time,
    and both eyes are found and cut as often as in one run, within 1 % of the inter-ocular distance."""
    scene, _ = face_scene(shared_data, 1280, 720)
    video = encode_video(tmp_path / "face.mp4", moving_frames(scene, 48), fps=30, gop=16)
    probe = probe_video(video)
    segments = plan_segments(probe.frame_count, probe.keyframes, 3, min_frames=8)
    assert [s.start_index for s in segments] == [0, 16, 32]
    one = crop_video(video, "t", "s").table
    parts = crop_video(video, "t", "s", decode_threads=1, segments=segments)
    cut = parts.table
    assert parts.frames == 48 and parts.finder_stats.frames == 48
    assert cut["frame_index"].to_pylist() == one["frame_index"].to_pylist() == [i // 2 for i in range(96)]
    assert cut["time_s"].to_pylist() == one["time_s"].to_pylist()
    assert cut.slice(0, 32).equals(one.slice(0, 32))  # frames 0-15, two eyes each
    assert cut["eye_in_frame"].to_pylist() == one["eye_in_frame"].to_pylist() == [True] * 96
    # each segment starts with a full detection, as a take does
    tracked = cut["tracked"].to_pylist()
    assert not tracked[32] and not tracked[64]
    dx = np.subtract(cut["iris_x_px"].to_numpy(), one["iris_x_px"].to_numpy())
    dy = np.subtract(cut["iris_y_px"].to_numpy(), one["iris_y_px"].to_numpy())
    assert np.max(np.hypot(dx, dy) / one["inter_ocular_px"].to_numpy()) < 0.01
