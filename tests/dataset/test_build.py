"""Build: round trip through every reader, statuses of bad takes, incremental and crash-safe writes."""

from __future__ import annotations

import logging
from pathlib import Path

import duckdb
import numpy as np
import pandas as pd
import polars as pl
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
import simplejpeg

from dataset import CROPS_SCHEMA, DatasetError, build_dataset, open_dataset, verify
from dataset.synthetic import write_work_dir
from protocols import load_protocol

KEY = ["take_uid", "frame_index", "eye"]


def _sorted(t: pa.Table) -> pa.Table:
    return t.sort_by([(k, "ascending") for k in KEY])


def _source_rows(work: Path) -> pa.Table:
    """The crops of labelled ok takes straight from the work dir: what the dataset must hold."""
    rows = []
    for lab in sorted((work / "labels").glob("*/*.parquet")):
        sid, tid = lab.parent.name, lab.stem
        c = pq.read_table(
            work / "ingest/crops" / sid / f"{tid}.parquet", columns=["frame_index", "eye", "crop_jpeg"]
        )
        lt = pq.read_table(lab, columns=["frame_index", "eye", "valid", "position_z_m"])
        c = c.sort_by([("frame_index", "ascending"), ("eye", "ascending")])
        lt = lt.sort_by([("frame_index", "ascending"), ("eye", "ascending")])
        rows.append(
            pa.table(
                {
                    "take_uid": [f"{sid}/{tid}"] * c.num_rows,
                    "frame_index": c["frame_index"],
                    "eye": c["eye"],
                    "jpeg": c["crop_jpeg"],
                    "valid": lt["valid"],
                    "position_z_m": lt["position_z_m"],
                }
            )
        )
    return _sorted(pa.concat_tables(rows))


def test_round_trip_pyarrow_duckdb_polars_pandas_datasets(small):
    work, root = small
    want = _source_rows(work.root)
    ds = open_dataset(root)
    assert ds.info["counts"]["crops"] == want.num_rows == work.crops - 3 * 8  # 3 unlabelled takes x 8 rows
    glob = str(root / "crops/**/*.parquet")

    got = _sorted(ds.table(columns=[*KEY, "image", "valid", "position_z_m"]))
    assert got["take_uid"].equals(want["take_uid"]) and got["frame_index"].equals(want["frame_index"])
    assert got["image"].combine_chunks().field("bytes").equals(want["jpeg"].combine_chunks())
    assert got["valid"].equals(want["valid"])

    # plain readers over the directory, no ciskit code
    con = duckdb.connect()
    dk = con.sql(
        f"select take_uid, frame_index, eye, valid, image.bytes as jpeg from read_parquet('{glob}')"
    ).arrow()
    dk = _sorted(dk.read_all() if hasattr(dk, "read_all") else dk)
    assert dk["jpeg"].combine_chunks().equals(want["jpeg"].combine_chunks().cast(dk["jpeg"].type))
    assert dk["valid"].to_pylist() == want["valid"].to_pylist()
    subjects = con.sql(f"select distinct subject from read_parquet('{glob}') order by 1").fetchall()
    assert subjects == [("S01",), ("S02",), ("S03",)]

    pl_df = pl.read_parquet(glob).sort(KEY)
    assert pl_df.height == want.num_rows
    assert pl_df["image"].struct.field("bytes").to_list() == want["jpeg"].to_pylist()

    # the directory as-is: plain sub-folders, so no reader invents clashing partition columns
    pd_df = pd.read_parquet(root / "crops").sort_values(KEY)
    assert pd_df["valid"].tolist() == want["valid"].to_pylist()
    direct = _sorted(pq.read_table(root / "crops", columns=[*KEY, "valid"]))
    assert direct.to_pydict() == want.select([*KEY, "valid"]).to_pydict()
    assert pl.read_parquet(root / "crops").height == want.num_rows

    files = sorted(root.glob("crops/*/*/*.parquet"))

    datasets = pytest.importorskip("datasets")
    hf = datasets.load_dataset("parquet", data_files=[str(f) for f in files], split="train")
    assert hf.num_rows == want.num_rows
    assert type(hf.features["image"]).__name__ == "Image"
    assert hf.features["subject"].dtype == "string"  # keys are real columns, not only directory names
    first = hf[0]
    img = np.asarray(first["image"])
    key = (first["take_uid"], first["frame_index"], first["eye"])
    row = want.filter(
        (pc.field("take_uid") == key[0]) & (pc.field("frame_index") == key[1]) & (pc.field("eye") == key[2])
    )
    assert np.array_equal(img, simplejpeg.decode_jpeg(row["jpeg"][0].as_py(), colorspace="RGB"))
    hf_rows = sorted(zip(hf["take_uid"], hf["frame_index"], hf["eye"], hf["valid"]))
    assert hf_rows == sorted(zip(*(want[c].to_pylist() for c in [*KEY, "valid"])))


def test_schema_layout_and_row_groups(small):
    _, root = small
    ds = open_dataset(root)
    info = ds.info
    assert (
        info["layout_version"] == 1
        and info["protocol"]["ref"] == load_protocol("demo").ref
        and len(info["protocol"]["sha256"]) == 64
    )
    assert {"crops", "takes", "errors", "split"} <= set(info["path_templates"])
    for f in ds.files("crops"):
        pf = pq.ParquetFile(f)
        assert pf.schema_arrow.equals(CROPS_SCHEMA, check_metadata=False)
        assert b"huggingface" in pf.schema_arrow.metadata
        t = pf.read(columns=["region_row", "region_col", "yaw_deg", "pitch_deg"]).to_pandas()
        keys = list(zip(t.region_row, t.region_col, t.yaw_deg, t.pitch_deg))
        assert keys == sorted(keys), f"{f} is not sorted by region then pose"
        md = pf.metadata
        for i in range(md.num_row_groups):
            assert md.row_group(i).num_rows <= info["row_group_rows"]
            cols = {
                md.row_group(i).column(j).path_in_schema: md.row_group(i).column(j)
                for j in range(md.num_columns)
            }
            assert cols["region_row"].is_stats_set and not cols["image.bytes"].is_stats_set
            assert cols["image.bytes"].compression == "UNCOMPRESSED"
        # every key is a column as well as a directory
        sub = f.parent.parent.name
        assert set(pf.read(columns=["subject"])["subject"].to_pylist()) == {sub}


def test_failed_and_unlabelled_takes_are_indexed_with_reasons(small):
    work, root = small
    ds = open_dataset(root)
    takes = ds.takes()
    status = takes.group_by("dataset_status").aggregate([("take_uid", "count")]).to_pydict()
    assert dict(zip(status["dataset_status"], status["take_uid_count"])) == {
        "included": work.takes - 6,
        "ingest_failed": 3,
        "unlabelled": 3,
    }
    errors = ds.errors()
    assert sorted(set(errors["source"].to_pylist())) == ["dataset", "ingest"]
    unl = errors.filter(pc.field("reason") == "unlabelled")
    assert unl.num_rows == 3 and all("labels" in p for p in unl["path"].to_pylist())
    inc = takes.filter(pc.field("dataset_status") == "included")
    assert pc.sum(inc["crop_rows"]).as_py() == ds.info["counts"]["crops"]


def test_adding_a_session_rewrites_nothing_else(make_work_dir, tmp_path):
    w = make_work_dir(subjects=("S01", "S02"), frames=2, max_takes=12)
    root = tmp_path / "ds"
    first = build_dataset(w.root, root)
    assert first.built == ("S01-D2", "S02-D2")
    before = {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in root.rglob("*.parquet")}
    again = build_dataset(w.root, root)
    assert again.built == () and set(again.skipped) == {"S01-D2", "S02-D2"}
    write_work_dir(w.root, subjects=("S03",), frames=2, max_takes=12, seed=5)  # a new session arrives
    third = build_dataset(w.root, root)
    assert third.built == ("S03-D2",)
    after = {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in root.rglob("*.parquet")}
    assert all(after[p] == v for p, v in before.items()), "an old session's file was rewritten"
    assert len(after) == len(before) + 3
    assert open_dataset(root).info["counts"]["subjects"] == 3
    assert verify(root).ok


def test_changed_session_is_replaced_and_old_files_go(make_work_dir, tmp_path):
    w = make_work_dir(subjects=("S01",), frames=2, max_takes=8, unlabelled_takes=2)
    root = tmp_path / "ds"
    build_dataset(w.root, root)
    old = set(root.rglob("*.parquet"))
    write_work_dir(w.root, subjects=("S01",), frames=2, max_takes=8)  # labelling caught up
    rep = build_dataset(w.root, root)
    assert rep.built == ("S01-D2",)
    new = set(root.rglob("*.parquet"))
    assert not (old & new) and len(new) == 3
    assert open_dataset(root).info["counts"]["takes_included"] == 8
    assert verify(root).ok


def test_crash_before_commit_leaves_previous_dataset_readable(make_work_dir, tmp_path, monkeypatch):
    w = make_work_dir(subjects=("S01",), frames=2, max_takes=8)
    root = tmp_path / "ds"
    build_dataset(w.root, root)
    want = open_dataset(root).table(columns=KEY)
    write_work_dir(w.root, subjects=("S02",), frames=2, max_takes=8, seed=3)

    import dataset.build as build_mod

    def crash(*args, **kwargs):
        raise KeyboardInterrupt("power cut")

    monkeypatch.setattr(build_mod, "commit", crash)  # S02's files are written, the manifest is not
    with pytest.raises(KeyboardInterrupt):
        build_dataset(w.root, root)
    # and a half-written file from a killed writer, under the temporary name the writer uses
    tmp = root / "crops/S02/D2/.S02-D2-g000009.parquet.x.tmp"
    tmp.write_bytes(b"PAR1 half a file")
    monkeypatch.undo()

    ds = open_dataset(root)
    assert ds.subjects == ["S01"]
    assert _sorted(ds.table(columns=KEY)).equals(_sorted(want))
    rep = verify(root)
    assert not rep.ok and any("S02-D2-g000002" in p for p in rep.bad_files)
    assert any(".tmp" in w.path for w in rep.warnings)

    done = build_dataset(w.root, root)  # the rerun cleans up and resumes
    assert done.built == ("S02-D2",) and done.skipped == ("S01-D2",)
    assert not tmp.exists() and verify(root).ok
    assert open_dataset(root).subjects == ["S01", "S02"]


def test_bad_inputs_fail_their_take_or_session(make_work_dir, tmp_path, caplog):
    w = make_work_dir(subjects=("S01", "S02"), frames=2, max_takes=6)
    bad_crops = next((w.root / "ingest/crops/S01-D2").glob("*.parquet"))
    bad_crops.write_bytes(b"not parquet")
    # S02's takes claim two subjects: the session cannot be partitioned
    t = next((w.root / "ingest/takes/S02-D2").glob("*.parquet"))
    tab = pq.read_table(t)
    pq.write_table(tab.set_column(tab.schema.get_field_index("subject"), "subject", pa.array(["S99"])), t)
    with caplog.at_level(logging.WARNING):
        rep = build_dataset(w.root, tmp_path / "ds")
    assert rep.built == ("S01-D2",)
    assert rep.failed and rep.failed[0][0] == "S02-D2" and "one subject" in rep.failed[0][1]
    takes = open_dataset(tmp_path / "ds").takes()
    bad = takes.filter(pc.field("dataset_status") == "unreadable")
    assert bad.num_rows == 1 and str(bad_crops) in bad["dataset_error"][0].as_py()


def test_not_a_work_dir_and_not_a_dataset(tmp_path):
    with pytest.raises(DatasetError, match="not a work dir"):
        build_dataset(tmp_path / "nothing", tmp_path / "ds")
    with pytest.raises(DatasetError, match="missing"):
        open_dataset(tmp_path)
    (tmp_path / "w/ingest").mkdir(parents=True)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy/notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not a ciskit dataset"):
        build_dataset(tmp_path / "w", tmp_path / "busy")


def test_build_with_two_workers_matches_serial(make_work_dir, tmp_path):
    w = make_work_dir(subjects=("S01", "S02"), frames=2, max_takes=6)
    build_dataset(w.root, tmp_path / "a")
    build_dataset(w.root, tmp_path / "b", workers=2)
    a = _sorted(open_dataset(tmp_path / "a").table(columns=[*KEY, "valid", "image"]))
    b = _sorted(open_dataset(tmp_path / "b").table(columns=[*KEY, "valid", "image"]))
    assert a.equals(b)


def test_a_clean_build_leaves_no_temporaries(small):
    _, root = small
    assert [p for p in root.rglob("*") if p.name.startswith(".") and p.name != ".lock"] == []


def test_rows_without_a_crop_are_kept_with_a_null_image(make_work_dir, tmp_path):
    from dataset import CropStream

    w = make_work_dir(subjects=("S01",), frames=3, max_takes=5, missing_crop_every=3)
    root = tmp_path / "ds"
    build_dataset(w.root, root)
    ds = open_dataset(root)
    c = ds.info["counts"]
    assert c["crops"] == w.crops == 30 and c["images"] == 20
    t = ds.table(columns=["image", "valid", "reasons", "eye_in_frame"])
    nulls = t.filter(pc.is_null(t["image"]))
    assert (
        nulls.num_rows == 10
        and not any(nulls["valid"].to_pylist())
        and not any(nulls["eye_in_frame"].to_pylist())
    )
    assert all(r == ["eye_out_of_frame"] for r in nulls["reasons"].to_pylist())
    assert pc.sum(ds.takes()["image_rows"]).as_py() == 20
    pytest.importorskip("torch")
    assert sum(1 for _ in CropStream(root, valid_only=False)) == 20
    assert verify(root, deep=True).ok


def test_a_take_file_of_an_older_ingest_says_to_ingest_again(make_work_dir, tmp_path):
    """A work dir whose take files predate a TAKE_SCHEMA column (INGEST_VERSION 10's ``mirrored``) fails
    its session with the missing column named and what to do about it."""
    w = make_work_dir(subjects=("S01",), frames=2, max_takes=2)
    t = next((w.root / "ingest/takes/S01-D2").glob("*.parquet"))
    pq.write_table(pq.read_table(t).drop_columns(["mirrored"]), t)
    rep = build_dataset(w.root, tmp_path / "ds")
    assert rep.failed and rep.failed[0][0] == "S01-D2"
    assert "lacks columns ['mirrored']" in rep.failed[0][1] and "run ciskit ingest again" in rep.failed[0][1]
