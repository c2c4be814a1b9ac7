"""The shipped protocols load, say what the paper says, and bad files are refused with a precise message."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from protocols import (
    ProtocolError,
    load_protocol,
    make_take_id,
    parse_protocol,
    parse_take_id,
    plan_takes,
    plan_to_csv,
    pose_orientation_angle_deg,
    shipped_protocols,
    write_plan,
)


@pytest.fixture(scope="module")
def paper():
    return load_protocol("paper")


@pytest.fixture
def paper_raw() -> dict:
    return yaml.safe_load(shipped_protocols()["paper"].read_text())


def test_shipped_protocols_are_paper_and_demo():
    assert {"paper", "demo"} <= set(shipped_protocols())
    for name in shipped_protocols():
        assert load_protocol(name).name == name


def test_paper_protocol_matches_the_paper(paper):
    sizes = {k: (f.highlight.width_m, f.highlight.height_m, f.region_side_m) for k, f in paper.fields.items()}
    assert sizes == {"S1": (2.80, 1.60, 0.90), "S2": (1.30, 1.20, 0.50), "S3": (0.55, 0.33, 0.25)}
    assert (paper.grid.rows, paper.grid.cols) == (8, 8)
    assert paper.poses.yaw_deg == tuple(float(v) for v in range(-60, 61, 15))
    assert paper.poses.pitch_deg == (-30.0, 0.0, 30.0)
    assert len(paper.poses.all_poses()) == 27
    assert paper.poses.roll_deg == 0
    assert paper.positions.names() == ["t1", "t2", "t3", "centre"]
    assert (paper.take.min_duration_s, paper.take.fps, paper.take.width, paper.take.height) == (
        15,
        60,
        3840,
        2160,
    )
    assert paper.runs.pose_region == (4, 4)
    assert paper.sha256 and len(paper.sha256) == 64


def test_paper_plan_counts(paper):
    for field in paper.fields:
        takes = plan_takes(paper, field)
        position = [t for t in takes if t.kind == "position"]
        pose = [t for t in takes if t.kind == "pose"]
        assert len(position) == 256  # 64 regions x 4 positions at pose 0
        assert {(t.yaw_deg, t.pitch_deg) for t in position} == {(0.0, 0.0)}
        # 26 further poses x 4 positions at R(4, 4): the zero pose is already in the position run
        assert len(pose) == 26 * 4
        assert {(t.region_row, t.region_col) for t in pose} == {(4, 4)}
        assert len({t.take_id for t in takes}) == len(takes)
    assert len(plan_takes(paper)) == 3 * 360
    # every take of the study: 60 subjects x 3 fields x 256 position takes = the paper's 46,080 videos
    assert 60 * sum(1 for t in plan_takes(paper) if t.kind == "position") == 46_080


def test_region_geometry_follows_the_convention(paper):
    s2 = paper.fields["S2"]
    x11, z11 = s2.region_centre_m(1, 1, paper.grid)
    x88, z88 = s2.region_centre_m(8, 8, paper.grid)
    assert z11 == pytest.approx(s2.grid_near_m + 0.25)  # row 1 is nearest the wall
    assert z88 - z11 == pytest.approx(7 * 0.5)
    assert x11 == pytest.approx(-x88)  # the grid is centred on the highlight
    x, z = s2.position_m(4, 4, "t1", paper.grid, paper.positions)
    cx, cz = s2.region_centre_m(4, 4, paper.grid)
    assert (x - cx, z - cz) == pytest.approx((-0.125, -0.125))
    with pytest.raises(ValueError, match="outside the 8x8 grid"):
        s2.region_centre_m(9, 1, paper.grid)


def test_zero_pose_faces_the_highlight_centre(paper):
    assert paper.poses.zero_faces == "highlight"
    s1 = paper.fields["S1"]
    for row, col in [(1, 1), (1, 8), (4, 4), (8, 2)]:
        x, z = s1.region_centre_m(row, col, paper.grid)
        b = math.radians(paper.facing_yaw_deg(x, z))
        forward = np.array([-math.sin(b), -math.cos(b)])  # R_y(b) (0, 0, -1) on the floor (x, z)
        to_highlight = -np.array([x, z]) / math.hypot(x, z)
        assert forward @ to_highlight == pytest.approx(1.0)
    x11, z11 = s1.region_centre_m(1, 1, paper.grid)
    assert paper.facing_yaw_deg(x11, z11) < -60  # left of the highlight, turned right (negative yaw)
    wall = dataclasses.replace(paper, poses=dataclasses.replace(paper.poses, zero_faces="wall"))
    assert wall.facing_yaw_deg(x11, z11) == 0.0


def test_orientation_angles_are_the_papers(paper):
    angles = sorted({round(pose_orientation_angle_deg(y, p), 1) for y, p in paper.poses.all_poses()})
    assert angles == [0.0, 15.0, 30.0, 33.2, 41.4, 45.0, 52.2, 60.0, 64.3]


def test_take_ids_round_trip():
    tid = make_take_id("S2", 4, 4, "t1", 15, -30)
    assert tid == "S2-r4c4-t1-y+15-p-30"
    assert parse_take_id(tid) == {
        "field": "S2",
        "region_row": 4,
        "region_col": 4,
        "position": "t1",
        "yaw_deg": 15.0,
        "pitch_deg": -30.0,
    }
    with pytest.raises(ValueError, match="not a take id"):
        parse_take_id("../etc/passwd")


def test_plan_files_round_trip(tmp_path: Path, paper):
    csv_path, html_path = write_plan(paper, "S01", tmp_path, "S1")
    import csv

    rows = list(csv.DictReader(csv_path.open()))
    takes = plan_takes(paper, "S1")
    assert [r["take_id"] for r in rows] == [t.take_id for t in takes]
    assert csv_path.read_text() == plan_to_csv(takes)
    page = html_path.read_text()
    assert page.count("&#9744;") == len(takes) and "S01" in page
    assert "Mirror Front Camera" in page and "selfies_mirrored: true" in page  # the operator's check
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


@pytest.mark.parametrize(
    ("edit", "field_path", "message"),
    [
        (lambda d: d.pop("grid"), "grid", "missing"),
        (lambda d: d["grid"].update(rows=0), "grid.rows", "integer >= 1"),
        (
            lambda d: d["fields"]["S1"]["highlight"].update(width_m=-2),
            "fields.S1.highlight.width_m",
            "positive",
        ),
        (lambda d: d["fields"]["S2"].update(region_side_m="50cm"), "fields.S2.region_side_m", "'50cm'"),
        (lambda d: d["poses"].update(yaw_deg=[0, 0]), "poses.yaw_deg", "duplicate"),
        (lambda d: d["poses"].update(pitch_deg=[0, 120]), "poses.pitch_deg[1]", "120"),
        (lambda d: d["poses"].update(zero_faces="door"), "poses.zero_faces", "'door'"),
        (lambda d: d["runs"].update(pose_region=[9, 4]), "runs.pose_region", "outside"),
        (lambda d: d["validity"].update(sharpnes_min=1), "validity.sharpnes_min", "unknown threshold"),
        (
            lambda d: d["positions"]["training"].update(t4=[0.9, 0]),
            "positions.training.t4",
            "inside the region",
        ),
        (
            lambda d: d["fields"]["S3"]["apriltag"].update(size_m=2.0),
            "fields.S3.apriltag.size_m",
            "does not fit",
        ),
    ],
)
def test_bad_protocols_name_file_field_and_value(paper_raw, tmp_path, edit, field_path, message):
    doc = copy.deepcopy(paper_raw)
    edit(doc)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ProtocolError) as info:
        load_protocol(path)
    assert info.value.field_path == field_path
    assert str(path) in str(info.value) and message in str(info.value)


def test_unparseable_and_unknown_protocols(tmp_path):
    bad = tmp_path / "broken.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ProtocolError, match="not valid YAML"):
        load_protocol(bad)
    with pytest.raises(ProtocolError, match="not a shipped protocol"):
        load_protocol("no-such-protocol")
    with pytest.raises(ProtocolError, match="expected a mapping"):
        parse_protocol([1, 2], source="list.yaml")


def test_atomic_writes_leave_no_temp_files_and_normal_permissions(tmp_path):
    import os
    import stat

    from protocols import atomic_path, write_text_atomic

    target = tmp_path / "out" / "a.txt"
    write_text_atomic(target, "hello")
    assert target.read_text() == "hello"
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~mask
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash mid-write")
    assert target.read_text() == "hello"  # the old file survives a crash
    assert sorted(p.name for p in target.parent.iterdir()) == ["a.txt"]
