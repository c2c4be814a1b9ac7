"""Splits: the paper's, subject-disjoint and leave-one-field-out; stored, reproducible, checked for leakage."""

from __future__ import annotations

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from dataset import DatasetError, build_dataset, list_splits, make_split, open_dataset, read_split, verify


def _side(t, side, col):
    return set(t.filter(pc.field("side") == side)[col].to_pylist())


def test_protocol_split_is_the_papers(small):
    _, root = small
    rep = make_split(root, "protocol", seed=1)
    t = read_split(root, "protocol")
    assert _side(t, "test", "position") == {"centre"}
    assert _side(t, "train", "position") == {"t1", "t2", "t3"}
    assert not (_side(t, "train", "video_id") & _side(t, "test", "video_id"))
    takes = open_dataset(root).takes(filter=pc.field("dataset_status") == "included")
    assert t.num_rows == takes.num_rows
    assert (
        rep.counts["train"]["crops"] + rep.counts["test"]["crops"]
        == open_dataset(root).info["counts"]["crops"]
    )
    info = open_dataset(root).info["splits"]["protocol"]
    assert info["scheme"] == "protocol" and info["seed"] == 1
    assert list_splits(root) == ["protocol"] and verify(root).ok


def test_subject_split_is_disjoint_and_reproducible(small):
    _, root = small
    a = make_split(root, "subject", seed=7, test_subjects=1, name="a")
    b = make_split(root, "subject", seed=7, test_subjects=1, name="b")
    ta, tb = read_split(root, "a"), read_split(root, "b")
    assert ta.equals(tb) and a.params["test_subject_ids"] == b.params["test_subject_ids"]
    assert not (_side(ta, "train", "subject") & _side(ta, "test", "subject"))
    assert len(_side(ta, "test", "subject")) == 1
    picks = {
        tuple(make_split(root, "subject", seed=s, test_subjects=1, name=f"s{s}").params["test_subject_ids"])
        for s in range(6)
    }
    assert len(picks) > 1, "the seed does not change the draw"
    with pytest.raises(DatasetError, match="test subjects"):
        make_split(root, "subject", test_subjects=3)


def test_field_split_and_indistinguishable_rows(make_work_dir, tmp_path):
    # the paper protocol: three fields, row 8 indistinguishable in each; position takes of rows 1 and 8
    w = make_work_dir(
        protocol="paper",
        subjects=("S01",),
        frames=1,
        take_filter=lambda t: t.kind == "position" and t.region_row in (1, 8),
    )
    build_dataset(w.root, tmp_path / "ds")
    root = tmp_path / "ds"
    rep = make_split(root, "field", seed=0, test_field="S3")
    t = read_split(root, rep.name)
    assert _side(t, "test", "field") == {"S3"} and _side(t, "train", "field") == {"S1", "S2"}
    assert 8 in set(t["region_row"].to_pylist())
    ex = make_split(root, "protocol", exclude_indistinguishable=True)
    te = read_split(root, ex.name)
    assert ex.name == "protocol-distinguishable" and 8 not in set(te["region_row"].to_pylist())
    assert ex.params["excluded_takes"] == t.num_rows - te.num_rows > 0
    with pytest.raises(DatasetError, match="not a field"):
        make_split(root, "field", test_field="S9")


def test_leakage_is_caught_on_read_and_by_verify(small):
    _, root = small
    make_split(root, "protocol")
    path = root / "splits/protocol.parquet"
    t = pq.read_table(path)
    # move one centre take to the train side: a protocol leak
    i = t["position"].to_pylist().index("centre")
    sides = t["side"].to_pylist()
    sides[i] = "train"
    pq.write_table(t.set_column(t.schema.get_field_index("side"), "side", pa.array(sides)), path)
    with pytest.raises(DatasetError, match="wrong side"):
        read_split(root, "protocol")
    rep = verify(root)
    assert not rep.ok and "splits/protocol.parquet" in rep.bad_files


def test_field_split_needs_two_fields(small):
    _, root = small
    with pytest.raises(DatasetError, match="two fields"):
        make_split(root, "field")
