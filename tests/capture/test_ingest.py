"""Ingest end to end on real encoded videos and tag photos: rows, readers, bad inputs, resume, CLI."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import yaml

from capture import (
    CROP_SCHEMA,
    ERROR_SCHEMA,
    TAKE_SCHEMA,
    crop_shards,
    ingest_take,
    plan_ingest,
    read_crops,
    read_errors,
    read_takes,
    write_session_errors,
)
from ciskit.cli import main
from tests.capture.ingest_media import (
    DEMO_TAKES,
    encode_video,
    face_scene,
    make_session,
    moving_frames,
    posed_tag_photo,
    rotation_xyz,
    small_protocol,
    small_protocol_yaml,
    tag_photo,
    truncate,
    write_png,
)

N_FRAMES = 16
R_CAM_TAG = rotation_xyz(25, -15, 3)
T_CAM_TAG = np.array([0.05, -0.02, 1.2])


@pytest.fixture(scope="module")
def media(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from tests.conftest import SHARED_DATA

    if not SHARED_DATA.is_dir():
        pytest.skip(f"real test data not found at {SHARED_DATA}")
    d = tmp_path_factory.mktemp("media")
    base, _ = face_scene(SHARED_DATA)
    good = encode_video(d / "good.mp4", moving_frames(base, N_FRAMES), fps=30)
    out = {
        "good": good,
        "fps25": encode_video(d / "fps25.mp4", moving_frames(base, N_FRAMES), fps=25),
        "photo": write_png(d / "tag.png", posed_tag_photo(2, 0.30, R_CAM_TAG, T_CAM_TAG)),
        "tagless": write_png(d / "tagless.png", tag_photo([])),
        "zero": d / "zero.mp4",
        "truncated": d / "truncated.mp4",
        "protocol": d / "small.yaml",
    }
    out["zero"].write_bytes(b"")
    out["truncated"].write_bytes(good.read_bytes())
    truncate(out["truncated"], 0.6)
    out["protocol"].write_text(small_protocol_yaml())
    return out


def _session(
    root: Path, media: dict[str, Path], spec: dict[str, tuple[str | None, str | None]], **kw
) -> Path:
    takes = DEMO_TAKES[: len(spec)]
    videos = {t: (media[v] if v else None) for t, (v, _) in zip(takes, spec.values())}
    photos = {t: (media[p] if p else None) for t, (_, p) in zip(takes, spec.values())}
    return make_session(root, videos, photos, **kw)


def _ingest(sessions: list[Path], work: Path, **kw) -> list:
    plan = plan_ingest(sessions, work, protocol=small_protocol(), **kw)
    write_session_errors(plan)
    return [ingest_take(job) for job in plan.jobs]


def test_good_takes_give_rows_crops_and_the_phone_pose(tmp_path: Path, media: dict[str, Path]) -> None:
    sess = _session(
        tmp_path / "S01-D2", media, {"a": ("good", "photo"), "b": ("good", None), "c": ("good", "tagless")}
    )
    outcomes = _ingest([sess], tmp_path / "work")
    assert [o.status for o in outcomes] == ["ok", "ok", "ok"]
    assert outcomes[1].warnings == ("photo_missing",) and outcomes[2].warnings == ("no_tag",)

    takes = read_takes(tmp_path / "work")
    assert takes.schema.equals(TAKE_SCHEMA)
    rows = {r["take_id"]: r for r in takes.to_pylist()}
    first = rows[DEMO_TAKES[0]]
    assert (first["codec"], first["width"], first["height"], first["frame_count"]) == (
        "h264",
        640,
        360,
        N_FRAMES,
    )
    assert first["fps"] == pytest.approx(30) and first["status"] == "ok" and first["phone_pose_ok"]
    C_truth = np.diag([1.0, -1, -1]) @ (-R_CAM_TAG.T @ T_CAM_TAG) + np.array([0, 1.4, 0])
    assert np.linalg.norm(np.array(first["phone_C_world_m"]) - C_truth) < 0.01
    assert len(first["video_sha256"]) == 64 and len(first["apriltag_sha256"]) == 64
    assert rows[DEMO_TAKES[1]]["phone_pose_reason"] == "photo_missing"
    assert rows[DEMO_TAKES[1]]["apriltag_sha256"] is None
    assert rows[DEMO_TAKES[2]]["phone_pose_reason"] == "no_tag" and not rows[DEMO_TAKES[2]]["phone_pose_ok"]

    errors = read_errors(tmp_path / "work")
    assert errors.schema.equals(ERROR_SCHEMA)
    assert sorted((e["reason"], e["fatal"]) for e in errors.to_pylist()) == [
        ("no_tag", False),
        ("photo_missing", False),
    ]
    assert all(e["stage"] == "apriltag" for e in errors.to_pylist())

    shards = crop_shards(tmp_path / "work")
    assert [s[1] for s in shards] == DEMO_TAKES[:3]
    crops = read_crops(shards[0][2])
    assert crops.schema.equals(CROP_SCHEMA)
    assert crops.num_rows == 2 * N_FRAMES
    df = crops.to_pandas()
    assert df.face_found.all() and df.eye_in_frame.all() and df.crop_jpeg.notna().all()
    assert (df.crop_px == 128).all()
    assert all(sorted(g) == ["left", "right"] for _, g in df.groupby("frame_index").eye)
    assert df.tracked.any() and not df.tracked.all()
    assert df.time_s.is_monotonic_increasing
    assert df.time_s.iloc[-1] == pytest.approx((N_FRAMES - 1) / 30)
    # the bare take id finds it in every session; session/take narrows it
    assert read_crops(tmp_path / "work", DEMO_TAKES[0]).num_rows == 2 * N_FRAMES
    assert (
        read_crops(tmp_path / "work", f"S01-D2/{DEMO_TAKES[1]}", columns=["eye", "sharpness"]).num_columns
        == 2
    )


@pytest.mark.expected_errors
def test_bad_videos_fail_their_take_only(
    tmp_path: Path, media: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    sess = _session(
        tmp_path / "S01-D2",
        media,
        {
            "ok": ("good", "photo"),
            "t": ("truncated", "photo"),
            "z": ("zero", "photo"),
            "r": ("fps25", "photo"),
            "m": (None, "photo"),
        },
    )
    work = tmp_path / "work"
    rc = main(
        ["ingest", str(sess), "--out", str(work), "--workers", "0", "--protocol", str(media["protocol"])]
    )
    assert rc == 1
    err = capsys.readouterr().err
    status = {r["take_id"]: r["status"] for r in read_takes(work).to_pylist()}
    assert status == dict(zip(DEMO_TAKES[:5], ["ok", "failed", "failed", "failed", "failed"]))
    fatal = {e["take_id"]: e["reason"] for e in read_errors(work).to_pylist() if e["fatal"]}
    assert fatal == dict(zip(DEMO_TAKES[1:5], ["truncated", "empty_file", "wrong_fps", "missing_file"]))
    for take in DEMO_TAKES[1:5]:
        assert take in err  # each failure is named on stderr, with its file
    assert "0 bytes" in err and "25.000 fps" in err and "truncated" in err
    assert [s[1] for s in crop_shards(work)] == [DEMO_TAKES[0]]


def test_lenient_records_protocol_breaches_as_warnings(tmp_path: Path, media: dict[str, Path]) -> None:
    sess = _session(tmp_path / "S01-D2", media, {"r": ("fps25", "photo")})
    outcomes = _ingest([sess], tmp_path / "work", strict=False)
    assert outcomes[0].ok and outcomes[0].warnings == ("wrong_fps",)
    (err,) = read_errors(tmp_path / "work").to_pylist()
    assert (err["stage"], err["reason"], err["fatal"]) == ("probe", "wrong_fps", False)


@pytest.mark.expected_errors
def test_refused_sessions(tmp_path: Path, media: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    good = _session(tmp_path / "S01-D2", media, {"a": ("good", "photo")})
    no_consent = _session(tmp_path / "S02-D2", media, {"a": ("good", "photo")}, subject="S02", consent=False)
    corrupt = _session(tmp_path / "S03-D2", media, {"a": ("good", "photo")}, subject="S03")
    (corrupt / "session.yaml").write_text("subject: [unclosed\n  - : :")
    bad_csv = _session(tmp_path / "S04-D2", media, {"a": ("good", "photo")}, subject="S04")
    with (bad_csv / "takes.csv").open("a") as fh:
        fh.write("D2-r9c9-t1-y+00-p+00,videos/x.mp4,apriltag/x.png\n")
    work = tmp_path / "work"
    rc = main(
        [
            "ingest",
            *map(str, [good, no_consent, corrupt, bad_csv]),
            "--out",
            str(work),
            "--workers",
            "0",
            "--protocol",
            str(media["protocol"]),
        ]
    )
    assert rc == 1
    err = capsys.readouterr().err
    assert "consent is not recorded" in err and "not valid YAML" in err and "D2-r9c9" in err
    assert {r["session_id"] for r in read_takes(work).to_pylist()} == {"S01-D2"}
    refused = {(e["session"], e["reason"]) for e in read_errors(work).to_pylist() if e["fatal"]}
    assert refused == {("S02-D2", "no_consent"), ("S03-D2", "bad_session_yaml"), ("S04-D2", "bad_takes_csv")}
    # lenient: the valid lines of a bad takes.csv are ingested, the bad one is a warning
    plan = plan_ingest([bad_csv], work, protocol=small_protocol(), strict=False)
    assert [j.take_id for j in plan.jobs] == [DEMO_TAKES[0]]
    assert [(p.reason, p.fatal) for p in plan.problems] == [("takes_csv_unknown", False)]
    # fixing the session clears its session-level errors on the next run
    shutil.copy(good / "session.yaml", corrupt / "session.yaml")
    text = (corrupt / "session.yaml").read_text().replace("S01", "S03")
    (corrupt / "session.yaml").write_text(text)
    write_session_errors(plan_ingest([corrupt], work, protocol=small_protocol()))
    assert ("S03-D2", "bad_session_yaml") not in {
        (e["session"], e["reason"]) for e in read_errors(work).to_pylist()
    }


@pytest.mark.expected_errors
def test_rerun_skips_finished_takes_and_redoes_changed_or_failed(
    tmp_path: Path, media: dict[str, Path]
) -> None:
    sess = _session(
        tmp_path / "S01-D2", media, {"a": ("good", "photo"), "b": ("good", "photo"), "c": ("zero", "photo")}
    )
    work = tmp_path / "work"
    first = _ingest([sess], work)
    assert [o.status for o in first] == ["ok", "ok", "failed"]
    before = read_crops(work).to_pandas()
    plan = plan_ingest([sess], work, protocol=small_protocol())
    assert [j.take_id for j in plan.jobs] == [DEMO_TAKES[2]]  # only the failed take
    assert len(plan.skipped) == 2
    # same content, new mtime: rehashed and still skipped; new content: redone
    vid_a, vid_b = sess / f"videos/{DEMO_TAKES[0]}.mp4", sess / f"videos/{DEMO_TAKES[1]}.mp4"
    vid_a.write_bytes(vid_a.read_bytes())
    vid_b.write_bytes(media["fps25"].read_bytes())
    (sess / f"videos/{DEMO_TAKES[2]}.mp4").write_bytes(media["good"].read_bytes())  # the broken one, fixed
    plan = plan_ingest([sess], work, protocol=small_protocol(), strict=False)
    assert [j.take_id for j in plan.jobs] == DEMO_TAKES[:3]  # lenient is another ingest version: all redone
    plan = plan_ingest([sess], work, protocol=small_protocol())
    assert [j.take_id for j in plan.jobs] == DEMO_TAKES[1:3]
    outcomes = [ingest_take(j) for j in plan.jobs]
    assert [o.status for o in outcomes] == ["failed", "ok"]  # b now breaks the rate; c is fixed
    errors = {e["take_id"]: e["reason"] for e in read_errors(work).to_pylist()}
    assert errors == {DEMO_TAKES[1]: "wrong_fps"}  # c's old error is gone with its success
    after = read_crops(work).to_pandas()
    a_before = before[before.take_id == DEMO_TAKES[0]].reset_index(drop=True)
    assert a_before.equals(after[after.take_id == DEMO_TAKES[0]].reset_index(drop=True))
    assert set(after.take_id) == {DEMO_TAKES[0], DEMO_TAKES[2]}  # b's stale crops are gone


def test_rows_are_deterministic(tmp_path: Path, media: dict[str, Path]) -> None:
    sess = _session(tmp_path / "S01-D2", media, {"a": ("good", "photo")})
    _ingest([sess], tmp_path / "w1")
    _ingest([sess], tmp_path / "w2")
    a, b = read_crops(tmp_path / "w1"), read_crops(tmp_path / "w2")
    assert a.equals(b)
    ta, tb = read_takes(tmp_path / "w1"), read_takes(tmp_path / "w2")
    assert ta.equals(tb)


def test_every_file_is_complete_parquet_and_no_temporaries_remain(
    tmp_path: Path, media: dict[str, Path]
) -> None:
    sess = _session(tmp_path / "S01-D2", media, {"a": ("good", None)})
    _ingest([sess], tmp_path / "work")
    files = list((tmp_path / "work").rglob("*"))
    assert not [f for f in files if f.name.startswith(".")]
    for f in files:
        if f.suffix == ".parquet":
            assert isinstance(pa.parquet.read_table(f), pa.Table)  # type: ignore[attr-defined]
    take_file = tmp_path / "work/ingest/takes/S01-D2" / f"{DEMO_TAKES[0]}.parquet"
    meta = pa.parquet.read_schema(take_file).metadata  # type: ignore[attr-defined]
    assert b"ciskit.source_fingerprint" in meta


def test_calibration_folder_is_calibrated_once(tmp_path: Path, media: dict[str, Path]) -> None:
    sess = _session(tmp_path / "S01-D2", media, {"a": ("good", "photo")})
    info = yaml.safe_load((sess / "session.yaml").read_text())
    info["calibration"] = "calibration/missing.yaml"
    (sess / "session.yaml").write_text(yaml.safe_dump(info))
    plan = plan_ingest([sess], tmp_path / "work", protocol=small_protocol())
    assert [(p.stage, p.reason, p.fatal) for p in plan.problems] == [("calibration", "missing_file", False)]
    outcome = ingest_take(plan.jobs[0])
    assert outcome.ok and outcome.warnings == ("no_intrinsics",)
