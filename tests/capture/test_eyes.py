"""Eye locator and tracker on real photos and real encoded videos with known motion."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from capture.decode import iter_frames
from capture.eyes import TRACK_MIN_OPENNESS, EyeFinder, FaceLocator, pairwise_sum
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


@pytest.fixture(scope="module")
def moving_video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tests.conftest import SHARED_DATA

    if not SHARED_DATA.is_dir():
        pytest.skip("real test data missing")
    base, _ = face_scene(SHARED_DATA, 1280, 720)
    return encode_video(tmp_path_factory.mktemp("eyes") / "moving.mp4", moving_frames(base, 24), fps=30)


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


def test_rotated_video_gives_display_coordinates(
    tmp_path: Path, shared_data: Path, locator: FaceLocator
) -> None:
    base, _ = face_scene(shared_data, 640, 360)
    upright = encode_video(tmp_path / "up.mp4", [base] * 3, fps=30)
    # a portrait take: the phone stores the pixels turned and says so in the display matrix
    stored = np.ascontiguousarray(np.rot90(base, k=-1))
    rotated = encode_video(tmp_path / "rot.mp4", [stored] * 3, fps=30, rotation_deg=90)
    a, _, _ = _run(upright, locator, every_n=1)
    b, _, _ = _run(rotated, locator, every_n=1)
    assert np.abs(a - b).max() < 1.5  # same face, same display coordinates (pixels)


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
        # the sharpness measure's own helper, through the same interpolation
        assert [float(v) for v in _percentiles(values, pcts)] == list(np.percentile(values, pcts))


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
