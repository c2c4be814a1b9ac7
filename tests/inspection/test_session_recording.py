"""A session's recording, read back with Rerun's own reader: entity paths, frame counts and values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest
import rerun as rr
import simplejpeg
from rerun.chunk import RrdReader

from inspection import (
    InspectionError,
    RecordingOptions,
    read_rrd_rows,
    record_session,
    rrd_entity_paths,
    verify_rrd,
)
from inspection.room import share_rgba
from labeling import read_labels
from protocols import load_protocol
from tests.inspection.conftest import FRAMES, HEIGHT_M, Fixture, H, W, write_video


def esc(take_id: str) -> str:
    return rr.escape_entity_path_part(take_id)


def column(rows: list[dict], name: str) -> list:
    return [r[name] for r in rows if r.get(name) is not None]


@pytest.fixture
def recorded(tiny: Fixture, tmp_path: Path) -> tuple[Fixture, Path]:
    out = tmp_path / "session.rrd"
    summary = record_session(
        out, session_dir=tiny.session_dir, work_dir=tiny.work_dir, options=RecordingOptions(frame_step=2)
    )
    assert summary.path == out and summary.takes == (tiny.take_ids[0],)
    assert summary.frames == {tiny.take_ids[0]: FRAMES // 2}
    return tiny, out


def test_entity_paths_and_rrd_verify(recorded: tuple[Fixture, Path]) -> None:
    fx, out = recorded
    verify_rrd(out)
    paths = set(rrd_entity_paths(out))
    t0, t1 = (esc(t) for t in fx.take_ids)
    for want in (
        "/room/highlight",
        "/room/regions",
        "/room/apriltag",
        f"/room/phones/{t0}",
        f"/room/phones/{t1}",
        "/room/phone_centres",
        "/room/subjects/S07",
        "/session",
        f"/takes/{t0}/frame",
        f"/takes/{t0}/frame/iris",
        f"/takes/{t0}/eyes/left/crop",
        f"/takes/{t0}/eyes/right/crop",
        f"/takes/{t0}/eyes/left/spot",
        f"/takes/{t0}/validity/left/valid",
        f"/takes/{t0}/validity/right/eye_closed",
        f"/takes/{t0}/reasons",
        f"/takes/{t0}/info",
    ):
        assert want in paths, want
    # Only the selected take is there in full.
    assert not any(p.startswith(f"/takes/{t1}") for p in paths)
    assert RrdReader(out).blueprints(), "the default layout travels with the file"


def test_frames_are_small_jpegs_every_nth_frame(recorded: tuple[Fixture, Path]) -> None:
    fx, out = recorded
    rows = read_rrd_rows(out, f"takes/{esc(fx.take_ids[0])}/frame")
    assert [r["frame"] for r in rows] == list(range(0, FRAMES, 2))
    assert all(r["EncodedImage:media_type"] == ["image/jpeg"] for r in rows)
    for r in rows:
        blob = bytes(r["EncodedImage:blob"][0])
        assert simplejpeg.decode_jpeg_header(blob)[:2] == (H, W)
    times = [r["time"] for r in rows]
    assert times == sorted(times) and len(set(times)) == len(times)


def test_crops_are_ingests_own_jpegs_with_iris_and_spot(recorded: tuple[Fixture, Path]) -> None:
    fx, out = recorded
    tid = fx.take_ids[0]
    crops = fx.crops[tid]
    for eye in ("left", "right"):
        rows = read_rrd_rows(out, f"takes/{esc(tid)}/eyes/{eye}/crop")
        sub = crops.filter(pc.equal(crops.column("eye"), eye)).sort_by("frame_index")
        assert [r["frame"] for r in rows] == sub.column("frame_index").to_pylist()
        assert [bytes(r["EncodedImage:blob"][0]) for r in rows] == sub.column("crop_jpeg").to_pylist()
        spot = read_rrd_rows(out, f"takes/{esc(tid)}/eyes/{eye}/spot")
        centres = column(spot, "Boxes2D:centers")
        assert len(centres) == FRAMES
        np.testing.assert_allclose(centres[0][0], [32.0, 30.0])
        np.testing.assert_allclose(column(spot, "Boxes2D:half_sizes")[0][0], [4.0, 3.0])
    # The irises drawn over the selfie frame sit where ingest found them (frame at full size here).
    iris = read_rrd_rows(out, f"takes/{esc(tid)}/frame/iris")
    assert [r["frame"] for r in iris] == list(range(0, FRAMES, 2))
    left = np.asarray(iris[1]["LineStrips2D:strips"][0])[:-1]  # frame 2, left eye first; open the loop
    np.testing.assert_allclose(left.mean(axis=0), [130.0 + 2, 80.0], atol=0.5)
    np.testing.assert_allclose(np.linalg.norm(left - left.mean(axis=0), axis=1), 9.0, rtol=0.02)


def test_validity_series_and_reasons_equal_the_labels(recorded: tuple[Fixture, Path]) -> None:
    fx, out = recorded
    tid = fx.take_ids[0]
    labels = read_labels(fx.work_dir)
    labels = labels.filter(pc.equal(labels.column("take_id"), tid))
    invalid_frames = set()
    for eye in ("left", "right"):
        sub = labels.filter(pc.equal(labels.column("eye"), eye)).sort_by("frame_index")
        rows = [r for r in read_rrd_rows(out, f"takes/{esc(tid)}/validity/{eye}/valid") if "frame" in r]
        assert [r["frame"] for r in rows] == sub.column("frame_index").to_pylist()
        assert [r["Scalars:scalars"][0] for r in rows] == [float(v) for v in sub.column("valid").to_pylist()]
        scores = [
            r for r in read_rrd_rows(out, f"takes/{esc(tid)}/validity/{eye}/eye_closed") if "frame" in r
        ]
        np.testing.assert_allclose(
            [r["Scalars:scalars"][0] for r in scores], sub.column("score_eye_closed").to_pylist(), rtol=1e-6
        )
        invalid_frames |= {
            (eye, f)
            for f, v in zip(sub.column("frame_index").to_pylist(), sub.column("valid").to_pylist())
            if not v
        }
    assert ("left", 3) in invalid_frames and ("left", 4) in invalid_frames  # the fixture's blinks
    reasons = read_rrd_rows(out, f"takes/{esc(tid)}/reasons")
    assert sorted((r["TextLog:text"][0].split(":")[0], r["frame"]) for r in reasons) == sorted(invalid_frames)
    assert all("eye_closed" in r["TextLog:text"][0] for r in reasons if r["frame"] in (3, 4))


def test_room_and_phone_poses_equal_the_protocol_and_ingest(recorded: tuple[Fixture, Path]) -> None:
    fx, out = recorded
    proto = load_protocol("demo")
    fld = proto.field_spec("D2")
    mesh = read_rrd_rows(out, "room/highlight")
    verts = column(mesh, "Mesh3D:vertex_positions")[0]
    np.testing.assert_allclose(verts, fld.highlight.corners_world_m(), atol=1e-6)

    regions = [r for r in read_rrd_rows(out, "room/regions") if "Boxes3D:centers" in r][0]
    centres = np.asarray(regions["Boxes3D:centers"])
    expected = [
        (x, 0.0, z) for x, z in (fld.region_centre_m(r, c, proto.grid) for r, c in proto.grid.regions())
    ]
    np.testing.assert_allclose(centres, expected, atol=1e-6)
    labels = read_labels(fx.work_dir)
    share = float(np.mean(labels.column("valid").to_pylist()))  # every fixture take is in R(1,1)
    colour = regions["Boxes3D:colors"][0]
    assert colour == int.from_bytes(bytes(share_rgba(share)), "big")
    assert regions["Boxes3D:labels"][0] == f"R(1,1) {share:.0%}"

    for tid in fx.take_ids:
        row = fx.take_rows[tid]
        got = [r for r in read_rrd_rows(out, f"room/phones/{esc(tid)}") if "Transform3D:translation" in r][0]
        np.testing.assert_allclose(got["Transform3D:translation"][0], row["phone_C_world_m"], atol=1e-6)
        # Rerun stores 3x3 matrices column-major.
        r_got = np.asarray(got["Transform3D:mat3x3"][0]).reshape(3, 3).T
        np.testing.assert_allclose(r_got, np.asarray(row["phone_R_world"]).reshape(3, 3), atol=1e-6)
    centres_row = read_rrd_rows(out, "room/phone_centres")[0]
    assert centres_row["Points3D:labels"] == list(fx.take_ids)

    heads = [r for r in read_rrd_rows(out, "room/subjects/S07") if "Points3D:positions" in r][0]
    assert {round(p[1], 4) for p in heads["Points3D:positions"]} == {HEIGHT_M}


def test_session_folder_alone_shows_room_and_frames(tiny: Fixture, tmp_path: Path) -> None:
    out = tmp_path / "alone.rrd"
    summary = record_session(out, session_dir=tiny.session_dir, take_ids=[tiny.take_ids[1]])
    paths = set(rrd_entity_paths(out))
    t1 = esc(tiny.take_ids[1])
    assert f"/takes/{t1}/frame" in paths
    assert not any("phones" in p or "/eyes/" in p for p in paths)
    assert any("no work dir" in n for n in summary.notes)
    assert summary.frames[tiny.take_ids[1]] == len(range(0, FRAMES, RecordingOptions().frame_step))


def test_work_dir_alone_finds_its_session_folder(tiny: Fixture, tmp_path: Path) -> None:
    out = tmp_path / "work.rrd"
    summary = record_session(out, work_dir=tiny.work_dir, session_dirs=[tiny.session_dir.parent])
    assert summary.frames[tiny.take_ids[0]] > 0
    # Found without being told: the sessions folder beside the work dir (make demo's layout).
    found = record_session(tmp_path / "near.rrd", work_dir=tiny.work_dir, session_dirs=[tmp_path / "nowhere"])
    assert found.frames == summary.frames
    (tmp_path / "moved").mkdir()
    tiny.session_dir.rename(tmp_path / "moved" / "S07-D2")
    lost = record_session(tmp_path / "lost.rrd", work_dir=tiny.work_dir)
    assert lost.frames[tiny.take_ids[0]] == 0 and any("--sessions" in n for n in lost.notes)
    out2 = tmp_path / "work2.rrd"
    summary2 = record_session(
        out2,
        work_dir=tiny.work_dir,
        session_dirs=[tmp_path / "moved"],
        options=RecordingOptions(log_frames=False),
    )
    assert summary2.frames[tiny.take_ids[0]] == 0
    assert summary2.crops[tiny.take_ids[0]] == 2 * FRAMES


def test_frames_are_resized_and_overlays_scaled(tiny: Fixture, tmp_path: Path) -> None:
    video = tiny.session_dir / "videos" / f"{tiny.take_ids[0]}.mp4"
    write_video(video, frames=4, width=640, height=360)
    out = tmp_path / "small.rrd"
    record_session(
        out,
        session_dir=tiny.session_dir,
        work_dir=tiny.work_dir,
        options=RecordingOptions(frame_step=1, frame_width_px=200),
    )
    rows = read_rrd_rows(out, f"takes/{esc(tiny.take_ids[0])}/frame")
    assert len(rows) == 4
    h, w = simplejpeg.decode_jpeg_header(bytes(rows[0]["EncodedImage:blob"][0]))[:2]
    assert (w, h) == (200, 112)
    strip = np.asarray(
        read_rrd_rows(out, f"takes/{esc(tiny.take_ids[0])}/frame/iris")[0]["LineStrips2D:strips"][0]
    )[:-1]
    np.testing.assert_allclose(strip.mean(axis=0), [130.0 * 200 / 640, 80.0 * 200 / 640], atol=0.3)


def test_a_broken_video_costs_its_frames_not_the_recording(tiny: Fixture, tmp_path: Path) -> None:
    video = tiny.session_dir / "videos" / f"{tiny.take_ids[0]}.mp4"
    video.write_bytes(b"not a video at all")
    out = tmp_path / "broken.rrd"
    summary = record_session(out, session_dir=tiny.session_dir, work_dir=tiny.work_dir)
    assert summary.frames[tiny.take_ids[0]] == 0
    assert any(str(video) in n for n in summary.notes)
    assert f"/takes/{esc(tiny.take_ids[0])}/eyes/left/crop" in rrd_entity_paths(out)
    verify_rrd(out)


def test_bad_requests_raise_named_errors(tiny: Fixture, tmp_path: Path) -> None:
    with pytest.raises(InspectionError, match="no take"):
        record_session(tmp_path / "x.rrd", session_dir=tiny.session_dir, take_ids=["D2-r3c3-t1-y+00-p+00"])
    with pytest.raises(InspectionError, match=r"\.rrd"):
        record_session(tmp_path / "x.txt", session_dir=tiny.session_dir)
    with pytest.raises(InspectionError, match="frame_step"):
        RecordingOptions(frame_step=0)
    with pytest.raises(InspectionError, match="no ingested session"):
        record_session(tmp_path / "x.rrd", work_dir=tiny.work_dir, session_id="S99-D2")
    assert not list(tmp_path.glob("*.rrd")) and not list(tmp_path.glob(".x.rrd*")), "nothing half-written"
