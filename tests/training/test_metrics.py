"""The paper's aggregation on hand-made predictions whose answers are known exactly."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest

from protocols import pose_orientation_angle_deg
from training import evaluate_predictions
from training.columns import TARGETS
from training.metrics import angle_between_deg, orientation_vectors, pred_col, truth_col, video_estimates

ROW_OFFSET_M = {1: 0.1, 2: 0.2, 3: 0.4}  # floor-plane offset of every prediction in that row
YAW_OFFSET_DEG = {-30.0: 6.0, 30.0: 9.0, 0.0: 2.0}


def _frames() -> pd.DataFrame:
    """Two subjects, 3x3 grid at pose 0, pose runs at R(2, 2); frame noise cancels within each video."""
    rows = []
    for subject, height in (("S01", 1.6), ("S02", 1.8)):
        takes = [("position", r, c, 0.0) for r, c in itertools.product((1, 2, 3), (1, 2, 3))]
        takes += [("pose", 2, 2, y) for y in (-30.0, 30.0)]
        for kind, r, c, yaw in takes:
            x, z = (c - 2) * 0.9, 0.6 + (r - 0.5) * 0.9
            d = ROW_OFFSET_M[r] if kind == "position" else 0.0
            for frame, sign in enumerate((1, -1, 1, -1)):
                for eye in ("left", "right"):
                    truth = {
                        "position_x_m": x,
                        "position_z_m": z,
                        "height_m": height,
                        "yaw_deg": yaw,
                        "pitch_deg": 0.0,
                    }
                    # +-0.05 m and +-1 deg of noise per frame: gone in the video average (Est)
                    pred = {
                        "position_x_m": x + 0.6 * d + sign * 0.05,
                        "position_z_m": z + 0.8 * d,
                        "height_m": height + 0.03,
                        "yaw_deg": yaw + YAW_OFFSET_DEG[yaw] + sign,
                        "pitch_deg": 0.0,
                    }
                    row = {
                        "take_id": f"D2-r{r}c{c}-centre-y{int(yaw):+03d}-p+00",
                        "video_id": f"{subject}-{r}{c}{yaw}",
                        "subject": subject,
                        "field": "D2",
                        "kind": kind,
                        "region_row": r,
                        "region_col": c,
                        "frame_index": frame,
                        "eye": eye,
                    }
                    row |= {truth_col(t): truth[t] for t in TARGETS}
                    row |= {pred_col("m", t): pred[t] for t in TARGETS}
                    rows.append(row)
    return pd.DataFrame(rows)


def test_loffset_is_the_row_offset_and_height_is_apart():
    metrics = evaluate_predictions(_frames(), ["m"])
    field = metrics["models"]["m"]["fields"]["D2"]
    lo = field["loffset"]
    assert [e["row"] for e in lo] == [1, 2, 3]
    assert [e["loffset_m"] for e in lo] == pytest.approx([ROW_OFFSET_M[r] for r in (1, 2, 3)], abs=1e-9)
    assert all(e["height_offset_m"] == pytest.approx(0.03) for e in lo)
    assert all(e["n_regions"] == 3 and e["n_videos"] == 6 for e in lo)
    assert lo[0]["distance_m"] == pytest.approx(1.05)


def test_poffset_at_the_pose_region_by_orientation_angle():
    metrics = evaluate_predictions(_frames(), ["m"])
    assert metrics["pose_region"] == [2, 2]
    po = metrics["models"]["m"]["fields"]["D2"]["poffset"]
    by_yaw = {p["yaw_deg"]: p for p in po}
    assert set(by_yaw) == {-30.0, 0.0, 30.0}
    for yaw, p in by_yaw.items():
        # pitch 0: the angle between orientation vectors is the yaw offset itself
        assert p["poffset_deg"] == pytest.approx(YAW_OFFSET_DEG[yaw], abs=1e-6)
        assert p["yaw_offset_deg"] == pytest.approx(YAW_OFFSET_DEG[yaw], abs=1e-6)
        assert p["orientation_angle_deg"] == pytest.approx(abs(yaw))
    assert [p["orientation_angle_deg"] for p in po] == sorted(p["orientation_angle_deg"] for p in po)


def test_per_subject_and_overall():
    metrics = evaluate_predictions(_frames(), ["m"])
    subjects = metrics["models"]["m"]["fields"]["D2"]["subjects"]
    assert [s["subject"] for s in subjects] == ["S01", "S02"]
    expected = np.mean([ROW_OFFSET_M[r] for r in (1, 2, 3)])
    assert all(s["position_error_m"] == pytest.approx(expected) for s in subjects)
    assert all(s["height_error_m"] == pytest.approx(0.03) for s in subjects)
    overall = metrics["models"]["m"]["overall"]
    assert overall["n_videos"] == 22 and overall["n_frames"] == 22 * 8
    assert overall["position_error_m"] == pytest.approx(expected)
    # frames are noisier than their videos
    assert overall["frame_position_error_m"] > overall["position_error_m"]


def test_video_estimates_average_frames_of_both_eyes():
    est = video_estimates(_frames(), "m")
    assert len(est) == 22 and (est["n_frames"] == 8).all()


def test_orientation_vectors_follow_the_protocol_convention():
    # yaw +90: the face turns to the subject's left, towards -x; pitch +90 looks up (+y)
    assert orientation_vectors(np.array([90.0]), np.array([0.0]))[0] == pytest.approx([-1, 0, 0], abs=1e-12)
    assert orientation_vectors(np.array([0.0]), np.array([90.0]))[0] == pytest.approx([0, 1, 0], abs=1e-12)
    for yaw, pitch in itertools.product((-60, -15, 0, 45), (-30, 0, 30)):
        a = angle_between_deg(np.array([yaw]), np.array([pitch]), np.array([0.0]), np.array([0.0]))[0]
        assert a == pytest.approx(pose_orientation_angle_deg(yaw, pitch))
