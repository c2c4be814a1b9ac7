"""Simulated sessions: the real session layout, a ground-truth sidecar that matches the pixels, and
determinism for a seed."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import av
import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from capture.coverage import check_coverage
from capture.session import load_session
from capture.simulate.face import EventRates
from capture.simulate.rig import SimulationError, select_takes, simulate_study
from capture.simulate.take import TRUTH_SCHEMA
from capture.simulate.video import VideoSpec
from protocols import load_protocol, plan_takes

SPEC = VideoSpec(width=320, height=180, fps=30, duration_s=0.4)  # 12 frames
BUSY = EventRates(motion_blur_per_s=2.0, blink_per_s=2.0, occlusion_per_s=2.0)


@pytest.fixture(scope="module")
def tiny_protocol(tmp_path_factory: pytest.TempPathFactory):
    """The demo protocol cut to one region, two positions and one extra yaw: three takes."""
    raw = yaml.safe_load(Path(load_protocol("demo").source).read_text())
    raw["name"] = "tiny"
    raw["grid"] = {"rows": 1, "cols": 1}
    raw["positions"] = {"training": {"t1": [-0.25, -0.25]}}
    raw["poses"]["yaw_deg"] = [0, 30]
    raw["runs"] = {"position_pose_deg": [0, 0], "pose_region": [1, 1], "pose_positions": ["centre"]}
    path = tmp_path_factory.mktemp("proto") / "tiny.yaml"
    path.write_text(yaml.safe_dump(raw))
    proto = load_protocol(path)
    assert len(plan_takes(proto, "D2")) == 3
    return proto


def _study(proto, out: Path, seed: int = 3, **kw):
    return simulate_study(proto, out, video=SPEC, events=BUSY, seed=seed, calibration_views=2, **kw)


@pytest.fixture(scope="module")
def study(tiny_protocol, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("study")
    result = _study(tiny_protocol, out)
    assert result.ok, result.failures
    return tiny_protocol, out, result


def _decoded_hash(path: Path) -> str:
    h = hashlib.sha256()
    with av.open(str(path)) as c:
        for f in c.decode(video=0):
            h.update(f.to_ndarray().tobytes())
    return h.hexdigest()


def test_session_folder_has_the_real_layout_and_loads(study):
    proto, out, result = study
    sdir = out / "S01-D2"
    assert result.sessions == (sdir,)
    session = load_session(sdir, proto)
    assert session.info.subject == "S01" and session.info.field == "D2"
    assert session.info.consent.recorded and session.info.phone_model == "simulated"
    assert proto.subject_heights_m[0] <= session.info.height_m <= proto.subject_heights_m[1]
    assert session.info.calibration == "calibration/"
    assert [t.take_id for t in session.takes] == [t.take_id for t in plan_takes(proto, "D2")]
    for t in session.takes:
        assert t.video.is_file() and t.apriltag_photo.is_file()
    board = yaml.safe_load((sdir / "calibration" / "charuco.yaml").read_text())
    assert {"dictionary", "squares_x", "squares_y", "square_m", "marker_m"} <= set(board)
    assert len(list((sdir / "calibration").glob("charuco_*.jpg"))) == 2
    assert not list(out.rglob(".*.tmp"))  # nothing half-written left behind


def test_coverage_is_complete_then_names_a_missing_and_a_duplicate_take(study, tmp_path: Path):
    proto, out, _ = study
    assert check_coverage(out / "S01-D2", proto).complete
    copy = tmp_path / "S01-D2"
    shutil.copytree(out / "S01-D2", copy)
    lines = (copy / "takes.csv").read_text().splitlines()
    dropped = lines[2].split(",")[0]
    (copy / "takes.csv").write_text("\n".join(lines[:2] + lines[3:]) + "\n")
    report = check_coverage(copy, proto)
    assert not report.complete and report.missing == [dropped]
    (copy / "takes.csv").write_text("\n".join([*lines, lines[1]]) + "\n")
    report = check_coverage(copy, proto)
    assert not report.complete and len(report.duplicate) == 1
    assert lines[1].split(",")[0] in report.duplicate[0]


def test_videos_decode_as_simulated_and_truth_has_a_row_per_frame_and_eye(study):
    proto, out, _ = study
    truth = json.loads((out / "truth" / "S01-D2" / "truth.json").read_text())
    assert truth["front_camera"]["distortion"] == [0.0] * 5
    K = np.array(truth["front_camera"]["K"])
    assert 75 < truth["front_camera"]["hfov_deg"] < 85 and K[0, 0] == K[1, 1]
    assert {t["take_id"] for t in truth["takes"]} == {t.take_id for t in plan_takes(proto, "D2")}
    for take in truth["takes"]:
        with av.open(str(out / "S01-D2" / take["video"]["file"])) as c:
            s = c.streams.video[0]
            assert (s.width, s.height, s.codec_context.name) == (320, 180, "h264")
            times = [f.time for f in c.decode(s)]
        table = pq.read_table(out / "truth" / "S01-D2" / f"{take['take_id']}.parquet")
        assert table.schema.remove_metadata() == TRUTH_SCHEMA
        df = table.to_pandas()
        assert len(df) == 2 * len(times) == 2 * SPEC.n_frames
        assert set(df.eye) == {"left", "right"}
        left, right = df[df.eye == "left"], df[df.eye == "right"]
        assert np.allclose(left.time_s.to_numpy(), times)
        # Unmirrored selfie: the subject's left eye is on the image's right.
        assert (left.iris_x_px.to_numpy() > right.iris_x_px.to_numpy()).all()
        assert df.eye_in_frame.all()
        iod = left.inter_ocular_px.to_numpy()
        assert np.allclose(
            iod,
            np.hypot(
                left.iris_x_px.to_numpy() - right.iris_x_px.to_numpy(),
                left.iris_y_px.to_numpy() - right.iris_y_px.to_numpy(),
            ),
            atol=1e-3,
        )
        # A 63 mm eye distance about 35 cm from an 80-degree camera 320 px wide.
        assert 25 < iod.mean() < 45
        assert ((df.iris_radius_px / df.inter_ocular_px).between(0.07, 0.11)).all()


def test_injected_events_are_in_the_truth_where_they_were_drawn(study):
    _, out, _ = study
    truth = json.loads((out / "truth" / "S01-D2" / "truth.json").read_text())
    kinds = set()
    for take in truth["takes"]:
        df = pq.read_table(out / "truth" / "S01-D2" / f"{take['take_id']}.parquet").to_pandas()
        for ev in take["events"]:
            kinds.add(ev["kind"])
            rows = df[(df.frame_index >= ev["start_frame"]) & (df.frame_index < ev["end_frame"])]
            if ev["kind"] == "blink":
                assert rows.blink.all()
                assert rows.openness.min() < 0.5
            elif ev["kind"] == "motion_blur":
                assert rows.motion_blur.all() and (rows.blur_length_px >= 2).all()
            else:
                mine = rows[rows.eye == ev["eye"]]
                assert mine.occluded.all() and not rows[rows.eye != ev["eye"]].occluded.any()
                hidden = mine[mine.spot_area_unoccluded_px > 0].occluded_fraction
                assert (hidden > 0.05).all()
        quiet = df[~(df.blink | df.motion_blur | df.occluded)]
        assert (quiet.openness == 1.0).all() and (quiet.blur_length_px == 0).all()
        assert (df.spot_area_px <= df.spot_area_unoccluded_px + 1e-3).all()
    assert kinds == {"blink", "motion_blur", "occlusion"}


def test_same_seed_same_files_and_another_seed_differs(study, tmp_path: Path):
    proto, out, _ = study
    again = _study(proto, tmp_path / "again")
    other = _study(proto, tmp_path / "other", seed=4)
    truth = Path("truth/S01-D2/truth.json")
    assert (out / truth).read_bytes() == (tmp_path / "again" / truth).read_bytes()
    assert (out / truth).read_bytes() != (tmp_path / "other" / truth).read_bytes()
    for t in plan_takes(proto, "D2"):
        a, b = out / "S01-D2" / t.video_file, tmp_path / "again" / "S01-D2" / t.video_file
        assert _decoded_hash(a) == _decoded_hash(b)
        assert _decoded_hash(a) != _decoded_hash(tmp_path / "other" / "S01-D2" / t.video_file)
        ta = pq.read_table(out / "truth" / "S01-D2" / f"{t.take_id}.parquet")
        tb = pq.read_table(tmp_path / "again" / "truth" / "S01-D2" / f"{t.take_id}.parquet")
        assert ta.equals(tb)
        assert (out / "S01-D2" / t.apriltag_file).read_bytes() == (
            tmp_path / "again" / "S01-D2" / t.apriltag_file
        ).read_bytes()
    assert again.takes_rendered == 3 and other.ok


def test_a_rerun_resumes_without_touching_finished_takes(study):
    proto, out, _ = study
    video = out / "S01-D2" / plan_takes(proto, "D2")[0].video_file
    before = video.stat().st_mtime_ns
    result = _study(proto, out)
    assert result.takes_resumed == 3 and result.takes_rendered == 0
    assert video.stat().st_mtime_ns == before
    assert check_coverage(out / "S01-D2", proto).complete


@pytest.mark.slow
def test_output_does_not_depend_on_the_worker_count(study, tmp_path: Path):
    proto, out, _ = study
    _study(proto, tmp_path / "pool", workers=2)
    truth = Path("truth/S01-D2/truth.json")
    assert (out / truth).read_bytes() == (tmp_path / "pool" / truth).read_bytes()
    for t in plan_takes(proto, "D2"):
        assert _decoded_hash(out / "S01-D2" / t.video_file) == _decoded_hash(
            tmp_path / "pool" / "S01-D2" / t.video_file
        )


def test_select_takes_keeps_the_takes_a_glob_names() -> None:
    paper = load_protocol("paper")
    every = select_takes(paper, "S2", ["position"], None)
    picked = select_takes(paper, "S2", ["position"], None, "*-r5c4-t1-*")
    assert [t.take_id for t in picked] == ["S2-r5c4-t1-y+00-p+00"]
    assert {t.take_id for t in select_takes(paper, "S2", ["position"], None, "*-r5c4-*")} == {
        t.take_id for t in every if "-r5c4-" in t.take_id
    }
    with pytest.raises(SimulationError, match="matches"):
        select_takes(paper, "S2", ["position"], None, "*-r9c9-*")
