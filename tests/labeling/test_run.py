"""Labelling a work dir: one file per ok take, labels from the protocol, incremental, atomic, robust."""

from __future__ import annotations

import pyarrow.parquet as pq
import pytest

from capture.records import TAKE_SCHEMA
from labeling import LABEL_SCHEMA, LabelingError, label_shards, label_work_dir, read_labels
from labeling.store import read_provenance
from protocols import load_protocol
from tests.labeling.conftest import take_row, write_rows

T1 = "D2-r1c1-t1-y+00-p+00"
T2 = "D2-r3c2-centre-y+00-p+00"
T3 = "D2-r2c2-t2-y+30-p+00"
FAILED = "D2-r2c3-t1-y+00-p+00"


@pytest.fixture
def work(make_work_dir):
    return make_work_dir(
        {
            T1: [{}, {}, {"sharpness": 0.05}, {"openness": 0.1}],
            T2: [{}, {"spot_area_px": 1.0}],
            T3: [{}, {}],
            FAILED: [],
        },
        take_over={T3: {"phone_pose_ok": False, "phone_pose_reason": "no tag"}, FAILED: {"status": "failed"}},
    )


def test_labels_one_file_per_ok_take_every_crop_a_row(work):
    summary = label_work_dir(work)
    assert summary.failed == [] and summary.labelled == 3 and summary.rows == 8
    assert sorted(t for _, t, _ in label_shards(work)) == sorted([T1, T2, T3])
    labels = read_labels(work)
    assert labels.schema.equals(LABEL_SCHEMA) and labels.num_rows == 8
    rows = {(r["take_id"], r["frame_index"], r["eye"]): r for r in labels.to_pylist()}
    assert rows[(T1, 1, "left")]["reasons"] == ["motion_blur"]
    assert rows[(T1, 1, "right")]["reasons"] == ["eye_closed"]
    assert rows[(T2, 0, "right")]["reasons"] == ["spot_missing"]
    assert all(rows[(T3, 0, e)]["reasons"] == ["phone_pose_unknown"] for e in ("left", "right"))
    assert summary.rows_valid == sum(r["valid"] for r in rows.values()) == 3


def test_labels_follow_the_protocol_geometry(work):
    label_work_dir(work)
    proto = load_protocol("demo")
    f = proto.field_spec("D2")
    r = next(r for r in read_labels(work).to_pylist() if r["take_id"] == T2)
    cx, cz = f.region_centre_m(3, 2, proto.grid)
    assert (r["region_row"], r["region_col"]) == (3, 2)
    assert r["region_centre_x_m"] == pytest.approx(cx) and r["region_centre_z_m"] == pytest.approx(cz)
    assert (r["position_x_m"], r["position_z_m"]) == pytest.approx((cx, cz))  # centre
    assert r["split_role"] == "test" and r["kind"] == "position"
    assert r["highlight_area_m2"] == pytest.approx(1.30 * 1.20)
    assert r["crop_id"] == f"S01-D2/{T2}/{r['frame_index']}/{r['eye']}"
    assert r["video_id"] == "ab" * 8 and r["subject"] == "S01" and r["height_m"] == pytest.approx(1.72)
    t1 = next(r for r in read_labels(work).to_pylist() if r["take_id"] == T1)
    px, pz = f.position_m(1, 1, "t1", proto.grid, proto.positions)
    assert (t1["position_x_m"], t1["position_z_m"]) == pytest.approx((px, pz)) and t1["split_role"] == "train"
    t3 = next(r for r in read_labels(work).to_pylist() if r["take_id"] == T3)
    assert t3["yaw_deg"] == 30 and t3["kind"] == "pose"


def test_rerun_is_incremental_and_thresholds_redo_only_what_changed(work, make_work_dir):
    label_work_dir(work)
    old_hash = {r["thresholds_sha256"] for r in read_labels(work, columns=["thresholds_sha256"]).to_pylist()}
    mtimes = {t: p.stat().st_mtime_ns for _, t, p in label_shards(work)}
    again = label_work_dir(work)
    assert (again.labelled, again.skipped) == (0, 3)
    assert {t: p.stat().st_mtime_ns for _, t, p in label_shards(work)} == mtimes

    changed = label_work_dir(work, overrides={"sharpness_min": 0.01})
    assert changed.labelled == 3
    labels = read_labels(work, columns=["take_id", "reasons", "thresholds_sha256"]).to_pylist()
    new_hash = {r["thresholds_sha256"] for r in labels}
    assert len(old_hash) == len(new_hash) == 1 and old_hash != new_hash
    assert ["motion_blur"] not in [r["reasons"] for r in labels]

    # re-ingesting one take (new crop shard) relabels that take only
    make_work_dir({T2: [{}, {}, {}]}, work=work)
    partial = label_work_dir(work, overrides={"sharpness_min": 0.01})
    assert (partial.labelled, partial.skipped) == (1, 2) and read_labels(work).num_rows == 9


def test_provenance_and_no_temporaries(work):
    label_work_dir(work)
    for _, _, path in label_shards(work):
        prov = read_provenance(path)
        assert prov and prov["protocol"] == load_protocol("demo").ref and len(prov["ingest_sha256"]) == 64
        assert pq.read_schema(path).equals(LABEL_SCHEMA)
    leftovers = [p for p in (work / "labels").rglob("*") if p.name.startswith(".")]
    assert leftovers == [] and (work / "labels" / "_manifest.json").is_file()


def test_labels_of_takes_no_longer_ok_are_removed(work):
    label_work_dir(work)
    write_rows(
        work / "ingest" / "takes" / "S01-D2" / f"{T1}.parquet",
        [take_row("S01-D2", T1, status="failed", error="decode")],
        TAKE_SCHEMA,
    )
    summary = label_work_dir(work)
    assert summary.removed == 1 and T1 not in {t for _, t, _ in label_shards(work)}


@pytest.mark.expected_errors
def test_a_broken_shard_fails_its_take_not_the_run(work):
    label_work_dir(work)  # its labels from the older, good shard must not survive as current
    (work / "ingest" / "crops" / "S01-D2" / f"{T2}.parquet").write_bytes(b"not parquet at all")
    summary = label_work_dir(work)
    assert [t for t, _ in summary.failed] == [T2] and "Parquet" in summary.failed[0][1]
    assert summary.labelled == 0 and summary.skipped == 2
    assert T2 not in {t for _, t, _ in label_shards(work)}


def test_not_a_work_dir(tmp_path):
    with pytest.raises(LabelingError, match="ingest"):
        label_work_dir(tmp_path)


def test_read_labels_unknown_column(work):
    with pytest.raises(LabelingError, match="nope"):
        read_labels(work, columns=["nope"])


def test_worker_processes_write_the_same_labels(work, tmp_path):
    import shutil

    other = tmp_path / "copy"
    shutil.copytree(work, other)
    a = label_work_dir(work)
    b = label_work_dir(other, workers=2)
    assert (a.labelled, a.rows, a.rows_valid) == (b.labelled, b.rows, b.rows_valid)
    assert read_labels(work).equals(read_labels(other))
