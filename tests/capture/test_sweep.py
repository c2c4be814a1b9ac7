"""Spot size against distance and pose (the paper's Fig. 8, 11), the phone's hole, and the sweep files."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from capture.simulate import (
    SWEEP_COLUMNS,
    SubjectPose,
    SweepError,
    build_eye_scene,
    eye_positions_world,
    gaze_rotation,
    head_rotation,
    measure_spot,
    read_sweep,
    selfie_phone_pose,
    spot_sweep,
    write_sweep,
)
from capture.simulate.sweep import VISIBLE_MIN_MM2
from protocols import load_protocol, pose_orientation_angle_deg

PAPER = load_protocol("paper")
S2 = PAPER.field_spec("S2")
S2_LIGHT = np.array(S2.highlight.corners_world_m())
MID_HEIGHT_M = float(np.mean(PAPER.subject_heights_m))
SWEEP_SIZE_PX = 64  # coarse but enough for orderings; the CLI default is 128


def measure(z_m: float, yaw: float = 0.0, pitch: float = 0.0, *, phone: bool = True, gaze: str = "head"):
    """(visible spot mm^2, spot without the phone mm^2, hole fraction), mean of both eyes at x = 0 in S2."""
    pose = SubjectPose(0.0, z_m, MID_HEIGHT_M, yaw, pitch)
    ph = selfie_phone_pose(pose, target_world_m=S2_LIGHT.mean(axis=0))  # as in a take
    head_R = head_rotation(yaw, pitch)
    spots, whole = [], []
    for side, centre in eye_positions_world(pose).items():
        eye_R = head_R if gaze == "head" else gaze_rotation(head_R, centre, ph.front_camera_world_m())
        scene = build_eye_scene(pose, ph, S2_LIGHT, side, eye_R)
        if not phone:
            scene = dataclasses.replace(scene, phone_corners_world_m=None)
        m = measure_spot(scene, size_px=128, supersample=2)
        spots.append(m.spot_area_mm2)
        whole.append(m.spot_area_mm2 + m.hole_area_mm2)
    spot, unoccluded = float(np.mean(spots)), float(np.mean(whole))
    return spot, unoccluded, 1.0 - spot / unoccluded if unoccluded > 0 else 0.0


def fitted_exponent(distances: list[float], areas: list[float]) -> float:
    slope, _ = np.polyfit(np.log(distances), np.log(areas), 1)
    return float(-slope)


def test_spot_area_falls_about_as_distance_to_the_minus_1_8():
    distances = [1.0, 1.5, 2.0, 3.0, 4.0]
    rows = [measure(d) for d in distances]
    bare = fitted_exponent(distances, [r[1] for r in rows])
    seen = fitted_exponent(distances, [r[0] for r in rows])
    assert 1.4 < bare < 2.2
    # The phone hides a growing share of the spot, so the visible spot falls faster still.
    assert seen > bare + 0.2


def test_the_phone_hides_more_of_the_spot_with_distance():
    holes = [measure(d)[2] for d in (1.0, 1.5, 2.0, 3.0, 4.0)]
    assert all(b > a for a, b in zip(holes, holes[1:]))
    assert 0.15 < holes[2] < 0.32  # at 2 m (NOTES: about 20 %)
    assert 0.40 < holes[4] < 0.70  # at 4 m (NOTES: about 65 %; see docs/simulator-physics.md)


def test_spot_grows_slightly_with_yaw_then_the_cornea_edge_clips_it():
    bare = {yaw: measure(2.15, yaw, phone=False)[1] for yaw in (-25, 0, 15, 25, 45, 60)}
    assert bare[15] > bare[0] and 1.03 * bare[0] < bare[25] < 1.3 * bare[0]
    assert bare[-25] == pytest.approx(bare[25], rel=0.02)  # the two eyes mirror each other
    assert bare[45] < 0.2 * bare[0]
    assert bare[60] < 0.01 * bare[0]


def test_eyes_that_fixate_the_camera_keep_the_spot_at_any_yaw():
    # Why the sweep's default keeps the eyes in the primary position: fixating the camera cancels the pose.
    zero = measure(2.15, 0, gaze="camera")[0]
    assert measure(2.15, 60, gaze="camera")[0] > 0.5 * zero


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Path], pd.DataFrame]:
    out = tmp_path_factory.mktemp("sweep")
    paths = write_sweep(PAPER, "S2", out, size_px=SWEEP_SIZE_PX)
    return paths, read_sweep(paths["csv"])


def test_sweep_covers_the_grid_and_the_poses(written):
    _, df = written
    assert list(df.columns) == list(SWEEP_COLUMNS)
    grid, poses = df[df["kind"] == "grid"], df[df["kind"] == "pose"]
    assert len(grid) == 64 and len(poses) == 27
    assert set(zip(grid["region_row"], grid["region_col"])) == set(PAPER.grid.regions())
    assert (poses["region_row"] == 4).all() and (poses["region_col"] == 4).all()
    x, z = S2.region_centre_m(4, 4, PAPER.grid)
    assert np.allclose(poses["x_m"], x) and np.allclose(poses["z_m"], z)
    expected = [pose_orientation_angle_deg(y, p) for y, p in zip(poses["yaw_deg"], poses["pitch_deg"])]
    np.testing.assert_allclose(poses["orientation_deg"], expected)
    assert ((df["spot_fraction"] >= 0) & (df["spot_fraction"] < 1)).all()


def test_sweep_spot_shrinks_with_distance_and_vanishes_at_yaw_60(written):
    _, df = written
    grid = df[df["kind"] == "grid"]
    area = grid.pivot(index="region_row", columns="region_col", values="spot_area_mm2")
    assert (np.diff(area.mean(axis=1).to_numpy()) < 0).all()
    for col in (4, 5):  # the columns facing the highlight
        assert (np.diff(area[col].to_numpy()) < 0).all(), area[col]
    for col in (3, 6):  # just beside it: in row 1 the camera (on the line to the highlight) sees the
        # cornea at a grazing angle, and its edge clips the reflection
        assert (np.diff(area[col].to_numpy()[1:]) < 0).all(), area[col]
    frac = grid.pivot(index="region_row", columns="region_col", values="spot_fraction")
    assert (np.diff(frac.mean(axis=1).to_numpy()) < 0).all()
    poses = df[df["kind"] == "pose"]
    far = poses[poses["yaw_deg"].abs() == 60]
    assert (far["spot_area_mm2"] < VISIBLE_MIN_MM2).all() and not far["visible"].any()
    front = poses[(poses["yaw_deg"] == 0) & (poses["pitch_deg"] == 0)]
    assert front["visible"].all() and (front["spot_area_mm2"] > 1.0).all()


def test_sweep_files_round_trip(written):
    paths, df = written
    assert set(paths) == {"csv", "grid_png", "pose_png"}
    again = spot_sweep(PAPER, "S2", size_px=SWEEP_SIZE_PX)
    pd.testing.assert_frame_equal(df, again, check_exact=True)
    for key in ("grid_png", "pose_png"):
        assert paths[key].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = cv2.imread(str(paths[key]))
        assert img is not None and img.shape[0] > 200 and img.shape[1] > 300
    folder = paths["csv"].parent
    assert sorted(p.name for p in folder.iterdir()) == ["sweep-grid.png", "sweep-pose.png", "sweep.csv"]


def test_a_foreign_csv_is_refused_by_name(tmp_path: Path):
    bad = tmp_path / "sweep.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(SweepError, match=r"sweep\.csv.*missing columns"):
        read_sweep(bad)
