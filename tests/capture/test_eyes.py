"""Eye locator and tracker on real photos and real encoded videos with known motion."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

import capture.eyes as eyes_module
from capture.decode import iter_frames
from capture.eyes import (
    LIMBUS_MIN_VERTICAL,
    TRACK_MIN_OPENNESS,
    EyeFinder,
    EyeState,
    FaceLocator,
    fit_limbus,
    fit_limbus_once,
    pairwise_sum,
)
from capture.measure import _percentiles, percentiles_linear
from capture.records import LocatorError
from tests.capture.ingest_media import encode_video, face_scene, load_face, moving_frames, shift_of


@pytest.fixture(scope="module")
def locator():
    with FaceLocator() as loc:
        yield loc


@pytest.mark.parametrize(
    "name", ["fr_obama-1080p.jpg", "fr_biden.jpg", "fr_two_people.jpg", "skimage_astronaut.png"]
)
def test_both_eyes_found_in_face_photos(shared_data: Path, locator: FaceLocator, name: str) -> None:
    rgb = load_face(shared_data, name)
    found = locator.detect(rgb)
    assert found.face_found and found.face_score is not None and found.face_score > 0.5
    left, right = found.eyes["left"], found.eyes["right"]
    # unmirrored photos: the subject's left eye is on the image's right, both at about the same height
    assert left.x_px > right.x_px
    iod = found.inter_ocular_px
    assert iod is not None and abs(left.y_px - right.y_px) < 0.35 * iod
    for eye in (left, right):
        assert 0.06 * iod < eye.radius_px < 0.16 * iod  # an iris is ~11.7 mm, the eyes ~63 mm apart
        assert 0.1 < eye.openness < 1.5
        assert eye.upper_lid.shape == (9, 2) and eye.lower_lid.shape == (9, 2)
        # the iris centre lies between the lid corners
        assert (
            min(eye.upper_lid[0, 0], eye.upper_lid[-1, 0])
            < eye.x_px
            < max(eye.upper_lid[0, 0], eye.upper_lid[-1, 0])
        )


def test_no_face_in_a_blank_picture(locator: FaceLocator) -> None:
    found = locator.detect(np.full((360, 640, 3), 128, np.uint8))
    assert not found.face_found and found.eyes == {}


def test_missing_model_is_a_named_error(tmp_path: Path) -> None:
    with pytest.raises(LocatorError, match="not found"):
        FaceLocator(tmp_path / "nope.task")
    (tmp_path / "bad.task").write_bytes(b"not a zip")
    with pytest.raises(LocatorError, match="not a FaceLandmarker"):
        FaceLocator(tmp_path / "bad.task")


def _moving_face_video(tmp_path_factory: pytest.TempPathFactory, fps: float) -> Path:
    """A real face at 720p moving by the known ``shift_of``, 24 frames at ``fps``."""
    from tests.conftest import SHARED_DATA

    if not SHARED_DATA.is_dir():
        pytest.skip("real test data missing")
    base, _ = face_scene(SHARED_DATA, 1280, 720)
    return encode_video(tmp_path_factory.mktemp("eyes") / "moving.mp4", moving_frames(base, 24), fps=fps)


@pytest.fixture(scope="module")
def moving_video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _moving_face_video(tmp_path_factory, fps=30)


@pytest.fixture(scope="module")
def moving_video_60fps(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same at 60 fps (the protocol's rate, at which blink frames may be interpolated)."""
    return _moving_face_video(tmp_path_factory, fps=60)


def _run(path: Path, locator: FaceLocator, every_n: int) -> tuple[np.ndarray, np.ndarray, EyeFinder]:
    finder = EyeFinder(locator, every_n=every_n)
    xy, detected = [], []
    for frame in iter_frames(path):
        found = finder.locate(frame)
        assert found.face_found
        xy.append(
            [found.eyes[e].x_px for e in ("left", "right")] + [found.eyes[e].y_px for e in ("left", "right")]
        )
        detected.append(found.detected)
    return np.array(xy), np.array(detected), finder


def test_tracking_follows_known_motion_as_well_as_detecting(moving_video: Path, locator: FaceLocator) -> None:
    tracked, det_flags, finder = _run(moving_video, locator, every_n=30)
    detected, _, _ = _run(moving_video, locator, every_n=1)
    assert finder.stats.tracked > 0.6 * finder.stats.frames  # most frames are tracked, not detected
    assert det_flags[0] and not det_flags.all()
    shift = np.array([shift_of(i) for i in range(len(tracked))])
    truth = np.column_stack([shift[:, 0], shift[:, 0], shift[:, 1], shift[:, 1]])
    iod = np.mean(np.abs(detected[:, 0] - detected[:, 1]))
    # every frame's position relative to frame 0 against the known motion, in % of inter-ocular distance
    err_tracked = np.abs((tracked - tracked[0]) - (truth - truth[0])).max() / iod * 100
    err_detected = np.abs((detected - detected[0]) - (truth - truth[0])).max() / iod * 100
    assert err_tracked < 1.0
    assert err_tracked <= err_detected + 0.25  # tracking is at least as accurate as detecting every frame


class _NarrowedFirst:
    """The real locator, whose first ``calls`` detections see both eyes narrowed (a blink reopening)."""

    def __init__(self, locator: FaceLocator, calls: int):
        self.locator, self.calls = locator, calls

    def detect(self, rgb: np.ndarray, full_size: tuple[int, int] | None = None):
        found = self.locator.detect(rgb, full_size)
        if self.calls > 0:
            self.calls -= 1
            found = replace(found, eyes={k: replace(e, openness=0.2) for k, e in found.eyes.items()})
        return found


def test_a_narrowed_eye_is_detected_again_not_tracked(moving_video: Path, locator: FaceLocator) -> None:
    # a tracked frame carries the last detection's openness and lids: after a detection that saw an eye
    # narrowed (a blink), the next frame must be detected again, or it would read as closed while it has
    # reopened; and again while the lids still move from one detection to the next
    finder = EyeFinder(_NarrowedFirst(locator, calls=3), every_n=30)  # type: ignore[arg-type]
    frames = [finder.locate(frame) for frame in iter_frames(moving_video)]
    detected = [f.detected for f in frames]
    # the 4th detection sees them open, the lids having moved since the 3rd: once more, then tracking
    assert detected[:6] == [True, True, True, True, True, False]
    assert [round(f.eyes["left"].openness, 2) for f in frames[:3]] == [0.2, 0.2, 0.2]
    assert min(f.eyes["left"].openness for f in frames[3:]) > TRACK_MIN_OPENNESS
    assert finder.stats.tracked > 0.6 * finder.stats.frames


class _NoFaceOnCall:
    """The real locator, which finds no face on its ``call``-th detection (counting from 1)."""

    def __init__(self, locator: FaceLocator, call: int):
        self.locator, self.call, self.calls = locator, call, 0

    def detect(self, rgb: np.ndarray, full_size: tuple[int, int] | None = None):
        self.calls += 1
        return eyes_module.NO_FACE if self.calls == self.call else self.locator.detect(rgb, full_size)


def test_a_blink_is_detected_on_every_other_frame_and_interpolated_between(
    moving_video: Path, moving_video_60fps: Path, locator: FaceLocator
) -> None:
    # while the lids move (here: the first three detections see both eyes narrowed), every other frame is
    # held and then interpolated between the detections on the frames either side of it
    finder = EyeFinder(_NarrowedFirst(locator, calls=3), every_n=30)  # type: ignore[arg-type]
    out = list(finder.locate_all(iter_frames(moving_video_60fps), interpolate=True))
    assert [f.index for f, _ in out] == list(range(24))  # every frame once, in order
    found = [e for _, e in out]
    detected = [f.detected for f in found]
    # detections on 0, 2, 4 (narrowed), 6 (open: the lids moved since 4) and 8 (settled), then tracking
    assert detected[:10] == [True, False, True, False, True, False, True, False, True, False]
    assert finder.stats.interpolated == 4 and finder.stats.held_detected == 0
    assert finder.stats.frames == 24
    for k in (1, 3, 5, 7):
        for name in ("left", "right"):
            a, e, b = (found[i].eyes[name] for i in (k - 1, k, k + 1))
            assert e.x_px == pytest.approx((a.x_px + b.x_px) / 2, abs=1e-9)
            assert e.y_px == pytest.approx((a.y_px + b.y_px) / 2, abs=1e-9)
            assert e.openness == pytest.approx((a.openness + b.openness) / 2, abs=1e-9)
            np.testing.assert_allclose(e.upper_lid, (a.upper_lid + b.upper_lid) / 2, atol=1e-9)
            np.testing.assert_allclose(e.lower_lid, (a.lower_lid + b.lower_lid) / 2, atol=1e-9)
    # frame 5 lies between a narrowed detection and an open one: its openness between the two
    assert found[4].eyes["left"].openness < found[5].eyes["left"].openness < found[6].eyes["left"].openness
    # the interpolated centres follow the known motion as well as the detections either side of them do
    # (% of inter-ocular distance from frame 0's, against the motion's)
    xy = np.array(
        [
            [f.eyes[e].x_px for e in ("left", "right")] + [f.eyes[e].y_px for e in ("left", "right")]
            for f in found
        ]
    )
    shift = np.array([shift_of(i) for i in range(len(found))])
    truth = np.column_stack([shift[:, 0], shift[:, 0], shift[:, 1], shift[:, 1]])
    iod = np.mean(np.abs(xy[:, 0] - xy[:, 1]))
    err = np.abs((xy - xy[0]) - (truth - truth[0])) / iod * 100
    for k in (1, 3, 5, 7):
        assert (err[k] <= np.maximum(err[k - 1], err[k + 1]) + 0.1).all()
    # without interpolation the same finder detects on each of those frames, and so it does at 30 fps, where
    # the two detections beside a held frame would lie 67 ms apart (INTERPOLATE_MAX_SPAN_S)
    for video, on in ((moving_video_60fps, False), (moving_video, True)):
        plain = EyeFinder(_NarrowedFirst(locator, calls=3), every_n=30)  # type: ignore[arg-type]
        flags = [e.detected for _, e in plain.locate_all(iter_frames(video), interpolate=on)]
        assert flags[:6] == [True] * 5 + [False] and plain.stats.interpolated == 0


def test_a_held_frame_is_detected_when_the_next_detection_finds_no_face(
    moving_video_60fps: Path, locator: FaceLocator
) -> None:
    # frame 1 is held after the narrowed detection of frame 0; frame 2's detection finds no face, so there is
    # nothing to interpolate towards: frame 1 gets a detection of its own, and the finder goes on from frame 2
    wrapped = _NoFaceOnCall(_NarrowedFirst(locator, calls=1), call=2)  # type: ignore[arg-type]
    finder = EyeFinder(wrapped, every_n=30)  # type: ignore[arg-type]
    found = [e for _, e in finder.locate_all(iter_frames(moving_video_60fps), interpolate=True)]
    assert found[1].detected and found[1].face_found and set(found[1].eyes) == {"left", "right"}
    assert not found[2].face_found
    assert finder.stats.held_detected == 1 and finder.stats.interpolated == 0
    # a take that ends on a held frame: it is detected, not dropped
    frames = list(iter_frames(moving_video_60fps))[:2]
    finder = EyeFinder(_NarrowedFirst(locator, calls=1), every_n=30)  # type: ignore[arg-type]
    out = list(finder.locate_all(iter(frames), interpolate=True))
    assert [f.index for f, _ in out] == [0, 1] and all(e.detected for _, e in out)
    assert finder.stats.frames == 2 and finder.stats.detections == 2


def test_rotated_video_gives_display_coordinates(
    tmp_path: Path, shared_data: Path, locator: FaceLocator
) -> None:
    base, _ = face_scene(shared_data, 640, 360)
    upright = encode_video(tmp_path / "up.mp4", [base] * 3, fps=30)
    # a portrait take: the phone stores the pixels turned and says so in the display matrix
    stored = np.ascontiguousarray(np.rot90(base, k=-1))
    rotated = encode_video(tmp_path / "rot.mp4", [stored] * 3, fps=30, rotation_deg=90)
    # ... or mirrored (a display matrix with a left-right flip; PyAV's frame.rotation reads it as -180)
    mirrored = encode_video(
        tmp_path / "mirrored.mp4", [np.ascontiguousarray(base[:, ::-1])] * 3, fps=30, mirrored=True
    )
    a, _, _ = _run(upright, locator, every_n=1)
    b, _, _ = _run(rotated, locator, every_n=1)
    c, _, _ = _run(mirrored, locator, every_n=1)
    assert np.abs(a - b).max() < 1.5  # same face, same display coordinates (pixels)
    assert np.abs(a - c).max() < 1.5  # and the same eyes: the subject's left is still the left


def test_percentiles_linear_is_numpys_percentile_bit_for_bit() -> None:
    """The limbus fit's cheap percentile must not move a single fit: exact equality with np.percentile
    (ties, tiny and large scales, both ends, odd shapes)."""
    rng = np.random.default_rng(3)
    for trial in range(3000):
        n = int(rng.integers(1, 2500))
        values = (rng.random(n) * rng.choice([1e-3, 1.0, 1e3])).astype(np.float32)
        if trial % 3 == 0:
            values = (np.round(values * 10) / 10).astype(np.float32)
        pcts = (float(rng.choice([0, 1, 10, 50])), float(rng.choice([80, 90, 99.8, 100])))
        shaped = values.reshape(-1, 1) if n % 2 else values
        assert percentiles_linear(shaped, pcts) == list(np.percentile(values, pcts))
        # the sharpness measure's own helper, through the same interpolation, on one row and on four (the
        # four directional derivatives of a crop)
        assert [float(v) for v in _percentiles(values, pcts)] == list(np.percentile(values, pcts))
        rows = np.stack([values, values[::-1] * 2, np.sqrt(values), values**2]).astype(np.float32)
        for got, want in zip(_percentiles(rows, pcts), np.percentile(rows, pcts, axis=1), strict=True):
            assert got.tolist() == want.tolist()


def test_pairwise_sum_is_numpys_row_sum_bit_for_bit() -> None:
    """The limbus fit's arc sums must not move a single fit: exact equality with NumPy's sum of contiguous
    rows for every row length (NumPy's pairwise order for 8..128, NumPy itself otherwise), along the last
    axis and along a leading one (the fit's angle-major layout), also as the mean."""
    rng = np.random.default_rng(5)
    for n in range(1, 140):
        x = (rng.normal(size=(40, 2, n)) * rng.choice([1e-3, 1.0, 1e4], size=(40, 1, 1))).astype(np.float32)
        assert np.array_equal(pairwise_sum(x), x.sum(axis=-1))
        lead = np.ascontiguousarray(np.moveaxis(x, -1, 1))  # (40, n, 2): the summed axis is not the last
        assert np.array_equal(pairwise_sum(lead, axis=1), x.sum(axis=-1))
    d = rng.normal(size=(2, 17, 225, 6)).astype(np.float32)
    mean = pairwise_sum(d, axis=1)
    np.true_divide(mean, np.intp(17), out=mean, casting="unsafe")
    assert np.array_equal(mean, np.ascontiguousarray(np.moveaxis(d, 1, -1)).mean(axis=-1))


def test_iris_fitted_tells_a_limbus_fit_from_the_face_models_guess(
    tmp_path: Path, shared_data: Path, locator: FaceLocator
) -> None:
    """crop_video's iris_fitted: True where the limbus fit placed the centre; False where the fit was
    tried and failed, so the centre is the face model's (here both irises are painted over with the skin
    beside them: no limbus to fit); null where the iris is too small to try (the same face at a third)."""
    from capture.crops import crop_video

    rgb = load_face(shared_data, "fr_obama-1080p.jpg")
    found = locator.detect(rgb)
    assert found.face_found
    painted = rgb.copy()
    for eye in found.eyes.values():
        r = eye.radius_px
        skin = rgb[int(eye.y_px + 3.5 * r), int(eye.x_px)].tolist()  # the cheek below the eye
        cv2.circle(painted, (round(eye.x_px), round(eye.y_px)), round(1.4 * r), skin, -1)
    small = cv2.resize(rgb, (rgb.shape[1] // 3 // 2 * 2, rgb.shape[0] // 3 // 2 * 2))
    fitted = {}
    for name, img in (("sharp", rgb), ("painted", painted), ("small", small)):
        video = encode_video(tmp_path / f"{name}.mp4", [img] * 3)
        table = crop_video(video, name, "s").table
        fitted[name] = {v for v, e in zip(table["iris_fitted"].to_pylist(), table["eye"].to_pylist()) if e}
    assert fitted == {"sharp": {True}, "painted": {False}, "small": {None}}


def _ringed_iris_frame(tmp_path: Path, radius: float, ring: bool = True) -> Path:
    """A pale iris (a weak limbus: iris 0.55 against sclera 0.65) whose darker inner zone ends in a stronger
    ring at 0.75 of its radius (``ring``), with a pupil; 640x480, the iris at (320, 240)."""
    yy, xx = np.mgrid[0:480, 0:640]
    rho = np.hypot(xx - 320.0, yy - 240.0)
    img = np.full(rho.shape, 0.65)
    img[rho < radius] = 0.55
    if ring:
        img[rho < 0.75 * radius] = 0.3
    img[rho < 0.3 * radius] = 0.08
    rgb = np.repeat((cv2.GaussianBlur(img, (0, 0), 1.2) * 255).astype(np.uint8)[..., None], 3, axis=2)
    return encode_video(tmp_path / f"iris-ring-{ring}.mp4", [rgb] * 2)


def test_an_edge_inside_the_iris_is_not_taken_for_the_limbus(tmp_path: Path) -> None:
    """The two-arc search runs over 0.85-1.25 of MediaPipe's radius, which reads 0.82-0.97 of the truth at a
    30 degree yaw: its smallest circles then reach 0.7 of the limbus, where a ring of the iris's texture can
    step more than a pale limbus does. A circle under LIMBUS_MIN_VERTICAL of MediaPipe's vertical radius
    (0.81-0.96 of the truth at every view) is no answer."""
    radius = 40.0
    frame = next(iter_frames(_ringed_iris_frame(tmp_path, radius)))
    eye = EyeState(
        eye="right",
        x_px=322.0,
        y_px=239.0,
        radius_px=0.85 * radius,  # MediaPipe's radius, short as at a 30 degree yaw
        openness=0.8,
        blink_score=0.0,
        upper_lid=np.empty((0, 2)),
        lower_lid=np.empty((0, 2)),
        vertical_radius_px=0.85 * radius,
    )
    # what the search scores best is the ring ...
    unguarded = fit_limbus_once(frame, replace(eye, vertical_radius_px=None))
    assert unguarded is not None and unguarded[2] < 0.85 * radius and unguarded[3]
    # ... which is not an answer when MediaPipe's vertical radius says the iris is bigger
    guarded = fit_limbus_once(frame, eye)
    assert guarded is not None and not guarded[3]
    assert fit_limbus(frame, eye) is None
    # the limbus itself still is: the same iris without the ring
    plain = next(iter_frames(_ringed_iris_frame(tmp_path, radius, ring=False)))
    fit = fit_limbus(plain, eye)
    assert fit is not None
    assert np.hypot(fit[0] - 320, fit[1] - 240) < 0.05 * radius and abs(fit[2] / radius - 1) < 0.05
    assert LIMBUS_MIN_VERTICAL * eye.vertical_radius_px < fit[2]


def _lids_shifted_up(cx: float, cy: float, radius: float, shift: float) -> tuple[np.ndarray, np.ndarray]:
    """Lid polylines (corner to corner, 9 points each) of an eye open 0.9 iris radii above and below the
    centre, the whole opening moved ``shift`` radii up (at 1.2 its lower lid runs along the pupil's top,
    as MediaPipe's did on the farther eye of simulated faces turned 30 degrees)."""
    xs = np.linspace(cx - 2.5 * radius, cx + 2.5 * radius, 9)
    bulge = np.sqrt(np.clip(1 - ((xs - cx) / (2.5 * radius)) ** 2, 0, 1))
    y0 = cy - shift * radius
    return np.c_[xs, y0 - 0.9 * radius * bulge], np.c_[xs, y0 + 0.9 * radius * bulge]


def _eye_placed_high(x_px: float, lids_x_px: float, radius: float) -> EyeState:
    """The face model's eye over the iris at (320, 240): its lids 1.2 radii too high (about ``lids_x_px``,
    :func:`_lids_shifted_up`) and its centre, at ``x_px``, 0.35 radii too high."""
    upper, lower = _lids_shifted_up(lids_x_px, 240.0, radius, shift=1.2)
    return EyeState(
        eye="right",
        x_px=x_px,
        y_px=240.0 - 0.35 * radius,
        radius_px=radius,
        openness=0.8,
        blink_score=0.0,
        upper_lid=upper,
        lower_lid=lower,
        vertical_radius_px=0.9 * radius,
    )


def test_an_iris_beyond_the_face_models_lids_is_fitted_without_them(tmp_path: Path) -> None:
    """The lid-weighted search keeps circles whose centre lies inside MediaPipe's lid opening and counts
    only the arcs inside it. On simulated faces turned 30 degrees MediaPipe put the farther eye's lids and
    centre 0.3-0.4 iris radii too high, its lower lid across the pupil: that search then found nothing,
    and the eye kept the face model's centre (0.3 radii off) on most frames. An open eye whose lid-weighted
    fit fails is fitted again without the lids (before that, this one's fit was None); one narrowed under
    TRACK_MIN_OPENNESS is not, and a lid-free circle under LIMBUS_MIN_VERTICAL of the take's radius is no
    answer (on the real face of the tracking test such a circle sat under the upper lid)."""
    radius = 40.0
    frame = next(iter_frames(_ringed_iris_frame(tmp_path, radius, ring=False)))
    eye = _eye_placed_high(322.0, 320.0, radius)
    fit = fit_limbus(frame, eye)
    assert fit is not None
    assert np.hypot(fit[0] - 320, fit[1] - 240) < 0.05 * radius and abs(fit[2] / radius - 1) < 0.05
    # a narrowed eye's failed fit stays failed: between its lids there is no limbus to trust
    assert fit_limbus(frame, replace(eye, openness=0.9 * TRACK_MIN_OPENNESS)) is None
    # and a lid-free circle smaller than the take's limbus is no answer (a circle under a lid)
    assert fit_limbus(frame, eye, prior_radius_px=radius / (0.95 * LIMBUS_MIN_VERTICAL)) is None
    assert fit_limbus(frame, eye, prior_radius_px=radius) is not None


def test_a_lid_free_circle_far_to_the_side_of_the_face_model_is_no_answer(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """MediaPipe misplaces a turned face's farther eye up or down, which the refit without lids mends; a
    lid-free circle more than LIDFREE_MAX_SHIFT_X radii to the side of its centre is no answer (on a 4K
    yaw +30 take the refit put one arc on the pupil's rim and the other beyond the iris, 0.8 radii to the
    side of MediaPipe's centre and 0.54 from the truth)."""
    radius = 40.0
    frame = next(iter_frames(_ringed_iris_frame(tmp_path, radius, ring=False)))
    # a centre 0.4 radii to the side (and as high as its lids) is mended: the limbus is found ...
    eye = _eye_placed_high(320.0 + 0.4 * radius, 320.0 + 0.4 * radius, radius)
    fit = fit_limbus(frame, eye)
    assert fit is not None and np.hypot(fit[0] - 320, fit[1] - 240) < 0.05 * radius
    # ... but where that is further sideways than LIDFREE_MAX_SHIFT_X allows, it is no answer
    monkeypatch.setattr(eyes_module, "LIDFREE_MAX_SHIFT_X", 0.3)
    assert fit_limbus(frame, eye) is None


def test_the_farther_eye_of_a_turned_face_is_fitted_where_its_lids_mislead(
    tmp_path: Path, locator: FaceLocator
) -> None:
    """A simulated face turned 30 degrees (4K): MediaPipe puts the farther eye's centre and lids 0.27 radii
    high, and the fit between those lids then slides 0.27 radii low. A fit with the lids that lands more
    than LIDS_DOUBT_SHIFT_Y radii up or down from the face model's centre is tried again without them,
    which finds the limbus."""
    from ciskit.cli import main

    take = "D2-r2c2-t1-y+30-p+00"
    out = tmp_path / "sim"
    args = ["simulate", "demo", "--takes", take, "--width", "3840", "--height", "2160", "--duration-s", "0.1"]
    args += [
        "--blur-rate",
        "0",
        "--blink-rate",
        "0",
        "--occlusion-rate",
        "0",
        "--seed",
        "111",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    truth = pq.read_table(out / "truth" / "S01-D2" / f"{take}.parquet").to_pandas()
    t = truth[(truth.frame_index == 0) & (truth.eye == "left")].iloc[0]
    found = EyeFinder(locator).locate(next(iter_frames(out / "S01-D2" / "videos" / f"{take}.mp4")))
    eye = found.eyes["left"]
    assert np.hypot(eye.x_px - t.iris_x_px, eye.y_px - t.iris_y_px) < 0.02 * t.inter_ocular_px
