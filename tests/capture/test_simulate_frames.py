"""The simulated pixels agree with the sidecar: the spot a threshold finds, and the eyes and blinks a real
face locator (MediaPipe) finds."""

from __future__ import annotations

import json
from pathlib import Path

import av
import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from capture.simulate.face import IRIS_CENTRE, EventRates, FaceLandmarks
from capture.simulate.rig import simulate_study
from capture.simulate.video import VideoSpec
from protocols import load_protocol

pytest.importorskip("mediapipe")

# MediaPipe eyelid points: (upper, lower, outer corner, inner corner) per eye.
LIDS = {"right": (159, 145, 33, 133), "left": (386, 374, 263, 362)}


def _one_take(out: Path, spec: VideoSpec, events: EventRates, seed: int):
    """The first take of the demo's middle column (nearest row: the biggest spot) as decoded frames and its
    truth table. The middle column, because the phone is held on the line to the highlight: from a corner
    the front camera sees the face 45 degrees from the front, and the simulator's face is a flat photo
    (a frontal face seen from 45 degrees is no head turned by 45 for MediaPipe)."""
    raw = yaml.safe_load(Path(load_protocol("demo").source).read_text())
    raw["grid"]["cols"] = 1
    raw["runs"]["pose_region"] = [2, 1]
    (out / "proto").mkdir(parents=True)
    (out / "proto" / "demo.yaml").write_text(yaml.safe_dump(raw))
    proto = load_protocol(out / "proto" / "demo.yaml")
    result = simulate_study(
        proto, out / "sim", max_takes=1, video=spec, events=events, seed=seed, calibration_views=1
    )
    out = out / "sim"
    assert result.ok, result.failures
    take = json.loads((out / "truth" / "S01-D2" / "truth.json").read_text())["takes"][0]
    df = pq.read_table(out / "truth" / "S01-D2" / f"{take['take_id']}.parquet").to_pandas()
    with av.open(str(out / "S01-D2" / take["video"]["file"])) as c:
        frames = list(c.decode(video=0))
    return frames, df


@pytest.fixture(scope="module")
def hd_take(tmp_path_factory: pytest.TempPathFactory):
    spec = VideoSpec(width=1920, height=1080, fps=30, duration_s=0.1)
    return _one_take(tmp_path_factory.mktemp("hd"), spec, EventRates(0, 0, 0), seed=1)


def test_spot_area_in_the_decoded_frame_matches_the_sidecar(hd_take):
    frames, df = hd_take
    yy, xx = np.mgrid[0:1080, 0:1920]
    for i, frame in enumerate(frames):
        luma = frame.to_ndarray()[:1080].astype(np.float64)  # the Y plane, BT.709 limited range
        for eye in ("left", "right"):
            row = df[(df.frame_index == i) & (df.eye == eye)].iloc[0]
            assert row.spot_area_px > 50  # near the screen the spot is big enough to measure
            disc = np.hypot(xx - row.iris_x_px, yy - row.iris_y_px) < 0.9 * row.iris_radius_px
            iris_level = np.median(luma[disc])
            # Half-way between the iris and white (Y = 235): on a blurred straight edge this threshold sits
            # on the true edge. Blur, 4:2:0 chroma and compression round a ~9x9 px spot's corners, moving
            # its ~35 px outline by up to half a pixel: about 20 % of its area.
            found = float((luma[disc] > (iris_level + 235) / 2).sum())
            assert abs(found - row.spot_area_px) <= 0.2 * row.spot_area_px + 4, (
                i,
                eye,
                found,
                row.spot_area_px,
            )


def test_the_lids_open_wider_as_the_eye_looks_up(tmp_path: Path):
    """Lid-eye coordination in the sidecar: over a take's open frames the lid aperture follows the
    iris's height in the frame (up: smaller y, wider), instead of staying what the face photo had."""
    spec = VideoSpec(width=1920, height=1080, fps=30, duration_s=4.0)
    _, df = _one_take(tmp_path, spec, EventRates(0, 0, 0), seed=3)
    for eye in ("left", "right"):
        rows = df[df.eye == eye]
        assert rows.iris_y_px.max() - rows.iris_y_px.min() > 1.0, "the gaze should wander"
        assert np.corrcoef(rows.iris_y_px, rows.lid_aperture_px)[0, 1] < -0.9


def test_mediapipe_finds_the_face_and_the_irises_where_the_truth_says(hd_take):
    frames, df = hd_take
    errors = []
    with FaceLandmarks() as lm:
        for i, frame in enumerate(frames):
            pts = lm.detect(np.ascontiguousarray(frame.to_ndarray(format="rgb24")))
            assert pts is not None, f"no face found in frame {i}"
            for eye in ("left", "right"):
                row = df[(df.frame_index == i) & (df.eye == eye)].iloc[0]
                dx = pts[IRIS_CENTRE[eye], 0] - row.iris_x_px
                dy = pts[IRIS_CENTRE[eye], 1] - row.iris_y_px
                errors.append(np.hypot(dx, dy) / row.inter_ocular_px)
    # Measured 1-2.5 % of the inter-ocular distance; a face placed wrongly would be off by 10 % or more.
    assert np.median(errors) < 0.03
    assert max(errors) < 0.05


def test_a_rendered_blink_closes_the_eyes_for_mediapipe_too(tmp_path: Path):
    spec = VideoSpec(width=1280, height=720, fps=30, duration_s=0.8)
    frames, df = _one_take(tmp_path, spec, EventRates(0, 3.0, 0), seed=2)
    right = df[df.eye == "right"].set_index("frame_index")
    assert (right.openness == 0).any(), "the seed should give a blink"
    shut, open_ = [], []
    with FaceLandmarks() as lm:
        for i, frame in enumerate(frames):
            pts = lm.detect(np.ascontiguousarray(frame.to_ndarray(format="rgb24")))
            assert pts is not None
            for eye, (up, lo, outer, inner) in LIDS.items():
                ear = np.linalg.norm(pts[up, :2] - pts[lo, :2]) / np.linalg.norm(
                    pts[outer, :2] - pts[inner, :2]
                )
                openness = df[(df.frame_index == i) & (df.eye == eye)].openness.iloc[0]
                if openness == 0:
                    shut.append(ear)
                elif openness == 1:
                    open_.append(ear)
    assert max(shut) < 0.5 * min(open_)


def _spot_light(frame: np.ndarray, clear: np.ndarray, row) -> tuple[float, float]:
    """(light above the iris level in ``frame``, the same in ``clear``) over the spot of ``clear`` (the same
    eye at the same gaze state with nothing over it), within the limbus."""
    x, y, r = row.iris_x_px, row.iris_y_px, row.iris_radius_px
    y0, y1, x0, x1 = int(y - r), int(y + r) + 1, int(x - r), int(x + r) + 1
    a, b = frame[y0:y1, x0:x1], clear[y0:y1, x0:x1]
    yy, xx = np.mgrid[y0:y1, x0:x1]
    disc = np.hypot(xx - x, yy - y) < r
    # the spot: what is nearly white (the window's mirror image is clipped), where the lid's skin, the
    # sclera and the iris are not, and two pixels around it (the optics' blur); the iris level from the rest
    low = np.percentile(b[disc], 10)
    white = ((b > low + 0.85 * (235 - low)) & disc).astype(np.uint8)
    near = cv2.dilate(white, np.ones((5, 5), np.uint8)) > 0
    region = disc & near
    level = np.median(b[disc & ~near])
    return float(np.clip(a - level, 0, None)[region].sum()), float(np.clip(b - level, 0, None)[region].sum())


@pytest.mark.parametrize(("seed", "occluder"), [(7, "hair"), (6, "lashes"), (1, "lock")])
def test_the_hidden_share_of_the_spot_is_what_the_frame_shows(tmp_path: Path, seed: int, occluder: str):
    """The truth's occluded_fraction (coverage of the spot by the occluder's mask before the optics' blur)
    is the share of the spot's light missing from the decoded frame: the blur moves light about but keeps
    it. Compared with a frame of the same eye and gaze state that nothing covers. (Not for a lowered lid:
    its skin is brighter than the iris, so light above the iris level is no longer all the spot's.)"""
    spec = VideoSpec(width=1920, height=1080, fps=30, duration_s=1.0)
    frames, df = _one_take(tmp_path, spec, EventRates(0, 0, 2.0), seed)
    take = json.loads((tmp_path / "sim" / "truth" / "S01-D2" / "truth.json").read_text())["takes"][0]
    luma = [f.to_ndarray()[:1080].astype(np.float64) for f in frames]
    checked = 0
    for ev in take["events"]:
        if ev["kind"] != "occlusion" or ev["occluder"] != occluder:
            continue
        eye = df[df.eye == ev["eye"]]
        for _, row in eye[
            (eye.frame_index >= ev["start_frame"]) & (eye.frame_index < ev["end_frame"])
        ].iterrows():
            clear = eye[(eye.gaze_state == row.gaze_state) & ~eye.occluded & (eye.openness == 1)]
            if clear.empty:
                continue
            seen, whole = _spot_light(luma[int(row.frame_index)], luma[int(clear.frame_index.iloc[0])], row)
            # measured: the frame shows 0-0.11 more hidden than the truth (H.264 rounds the thin slivers
            # between strands off); a truth blind to the occluder would be 0.4-1 off
            assert abs((1 - seen / whole) - row.occluded_fraction) < 0.15, (row.frame_index, seen / whole)
            checked += 1
    assert checked >= 5, "the seed should give this occluder over frames with a clear twin"
