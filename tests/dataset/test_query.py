"""Queries read only what they need: bytes measured by a counting filesystem, rows checked against a scan."""

from __future__ import annotations

import pyarrow.compute as pc
import pytest
import simplejpeg

from dataset import DatasetError, build_dataset, crop_filter, export_jpegs, open_dataset, query

COLS = ["take_uid", "frame_index", "eye"]


def _keys(t):
    return sorted(zip(*(t[c].to_pylist() for c in COLS)))


def _check_slices(root, subject=None):
    ds = open_dataset(root)
    full = ds.table(columns=[*COLS, "region_row", "region_col", "yaw_deg", "pitch_deg", "subject", "valid"])

    # the counter counts: a full scan reads (about) every byte of the crops files
    everything = query(ds)
    assert everything.rows == full.num_rows
    assert 0.95 * everything.bytes_total <= everything.bytes_read <= 1.2 * everything.bytes_total

    for kwargs in (
        {"region": (4, 4), "yaw": 0, "pitch": 0},  # a position-run slice
        {"region": (4, 4), "yaw": 15, "pitch": 0},  # a pose-run slice
        {"region": (7, 2), "yaw": 0, "pitch": 0, "valid": True},
        *([{"region": (4, 4), "yaw": 0, "pitch": 0, "subject": subject}] if subject else []),
    ):
        res = query(ds, **kwargs)
        want = full.filter(crop_filter(**kwargs))
        assert want.num_rows > 0
        assert _keys(res.table) == _keys(want), kwargs
        assert res.bytes_read < 0.1 * res.bytes_total, (kwargs, res.summary())
        assert res.row_groups_read < 0.1 * res.row_groups_total
    return ds


def test_region_pose_slice_reads_under_a_tenth_small(make_work_dir, tmp_path):
    """Always on: one paper-protocol subject, ~10k crops in row groups of 128 rows (the 100k test's
    proportions: a (region, pose) slice is about 1 % of the rows)."""
    w = make_work_dir(protocol="paper", subjects=("S01",), fields=("S2",), frames=14, crop_px=48)
    assert w.crops >= 10_000
    build_dataset(w.root, tmp_path / "ds", row_group_rows=128)
    _check_slices(tmp_path / "ds")


def test_subject_query_opens_only_that_subjects_file(small):
    _, root = small
    ds = open_dataset(root)
    one = query(ds, subject="S02", region=(1, 2))
    assert one.files_read == 1 and one.files_total == 3
    assert set(one.table["subject"].to_pylist()) == {"S02"}
    assert one.bytes_read < 0.4 * one.bytes_total


@pytest.mark.slow
def test_region_pose_slice_reads_under_a_tenth_of_100k_crops(make_work_dir, tmp_path):
    w = make_work_dir(protocol="paper", subjects=("S01", "S02"), fields=("S2",), frames=70, crop_px=24)
    assert w.crops >= 100_000
    build_dataset(w.root, tmp_path / "ds")
    ds = _check_slices(tmp_path / "ds", "S01")
    assert ds.info["counts"]["crops"] >= 100_000


def test_export_writes_decodable_jpegs_and_an_index(small, tmp_path):
    _, root = small
    res = query(root, region=(2, 2), yaw=-30, subject="S01")
    n = export_jpegs(res.table, tmp_path / "out")
    files = sorted((tmp_path / "out").rglob("*.jpg"))
    assert n == len(files) == res.rows > 0
    img = simplejpeg.decode_jpeg(files[0].read_bytes())
    assert img.ndim == 3 and img.shape[2] == 3
    lines = (tmp_path / "out/index.csv").read_text().splitlines()
    assert len(lines) == n + 1 and lines[0].startswith("file,crop_id,subject")
    with pytest.raises(DatasetError, match="image column"):
        export_jpegs(query(root, region=(2, 2), columns=["take_uid"]).table, tmp_path / "x")


def test_query_validates_columns_and_handles_empty_slices(small):
    _, root = small
    with pytest.raises(DatasetError, match="unknown crop column"):
        query(root, columns=["nope"])
    empty = query(root, region=(3, 3), yaw=30)  # pose runs are at R(2,2) only
    assert empty.rows == 0 and empty.table.schema.names == open_dataset(root).scan().schema.names
    valid = query(root, valid=True, columns=["valid"])
    assert valid.rows == open_dataset(root).info["counts"]["valid"] and pc.all(valid.table["valid"]).as_py()
