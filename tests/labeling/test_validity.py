"""Scores and reasons from measurements: one table of cases, each crossing one threshold."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from capture.records import CROP_SCHEMA
from labeling import REASONS, LabelingError, parse_overrides, score_crops, thresholds_from_protocol
from labeling.validity import MASKS
from protocols import load_protocol
from tests.labeling.conftest import GOOD, crop_rows

THR = thresholds_from_protocol(load_protocol("demo"))

CASES = [
    ({}, []),
    ({"sharpness": 0.1}, ["motion_blur"]),
    ({"motion_blur": 0.9}, ["motion_blur"]),
    ({"openness": 0.1}, ["eye_closed"]),
    # a closed eye hides its spot: the spot reasons follow from it and are not listed
    ({"openness": 0.05, "spot_present": False, "spot_area_px": 0.0}, ["eye_closed"]),
    ({"openness": 0.05, "sharpness": 0.1, "motion_blur": 0.9}, ["eye_closed"]),
    ({"spot_present": False, "spot_area_px": None}, ["spot_missing"]),
    ({"spot_area_px": 2.0}, ["spot_missing"]),
    ({"spot_under_lid": 0.5}, ["spot_occluded"]),
    ({"spot_edge_cut": 0.6}, ["spot_occluded"]),
    ({"exposure_over": 0.5}, ["overexposed"]),
    ({"exposure_under": 0.9}, ["underexposed"]),
    ({"face_found": False, "face_score": None, "sharpness": None, "spot_present": None}, ["no_face"]),
    ({"face_score": 0.2}, ["no_face"]),
    ({"eye_in_frame": False, "spot_present": None, "sharpness": None}, ["eye_out_of_frame"]),
    ({"sharpness": 0.1, "exposure_over": 0.5}, ["motion_blur", "overexposed"]),
]


@pytest.mark.parametrize(("over", "reasons"), CASES)
def test_reasons_per_case(over, reasons):
    table = pa.Table.from_pylist(crop_rows("S01-D2", "D2-r1c1-t1-y+00-p+00", [over]), schema=CROP_SCHEMA)
    v = score_crops(table, THR)
    assert v.reasons_of(0) == reasons
    assert bool(v.valid[0]) == (not reasons)
    for r in reasons:  # a reason is set exactly when its score passes 0.5
        assert v.scores[r][0] > 0.5
    hidden = {h for r in reasons for h in MASKS.get(r, ())}  # consequences keep their scores, unlisted
    for r in set(REASONS) - set(reasons) - hidden:
        assert v.scores[r][0] <= 0.5, r


def test_table_and_dict_inputs_agree_and_scores_are_monotone():
    t = THR["sharpness_min"]
    sharp = np.unique(np.r_[np.linspace(0.0, 1.0, 41), t])
    rows = crop_rows("S01-D2", "D2-r1c1-t1-y+00-p+00", [{"sharpness": float(s)} for s in sharp])
    table = pa.Table.from_pylist(rows, schema=CROP_SCHEMA)
    v_tab = score_crops(table, THR)
    v_dict = score_crops({k: [r[k] for r in rows] for k in GOOD}, THR)
    np.testing.assert_allclose(v_tab.scores["motion_blur"], v_dict.scores["motion_blur"], rtol=1e-6)
    s = v_tab.scores["motion_blur"]
    assert np.all(np.diff(s) <= 1e-7) and s[0] == 1.0
    np.testing.assert_allclose(s[np.isclose(sharp, t)], 0.5, atol=1e-6)
    assert (v_tab.flags[:, REASONS.index("motion_blur")] == (sharp < t - 1e-7)).all()


def test_reasons_column_matches_flags():
    over = [{}, {"sharpness": 0.1}, {"openness": 0.1, "exposure_over": 0.9}, {}]
    table = pa.Table.from_pylist(crop_rows("S01-D2", "D2-r1c1-t1-y+00-p+00", over), schema=CROP_SCHEMA)
    v = score_crops(table, THR, phone_pose_ok=np.array([True, True, True, False]))
    assert v.reasons_array().to_pylist() == [
        [],
        ["motion_blur"],
        ["eye_closed", "overexposed"],
        ["phone_pose_unknown"],
    ]


def test_empty_input():
    v = score_crops(CROP_SCHEMA.empty_table(), THR)
    assert v.flags.shape == (0, len(REASONS)) and v.reasons_array().to_pylist() == []


def test_overrides_change_decisions_and_hash():
    sharp = 0.9 * THR["sharpness_min"]
    table = pa.Table.from_pylist(
        crop_rows("S01-D2", "D2-r1c1-t1-y+00-p+00", [{"sharpness": sharp}]), schema=CROP_SCHEMA
    )
    loose = thresholds_from_protocol(load_protocol("demo"), parse_overrides([f"sharpness_min={0.8 * sharp}"]))
    assert score_crops(table, THR).reasons_of(0) == ["motion_blur"]
    assert score_crops(table, loose).reasons_of(0) == []
    assert loose.sha256 != THR.sha256


@pytest.mark.parametrize("bad", [["sharpnes_min=0.2"], ["sharpness_min"], ["sharpness_min=abc"]])
def test_bad_overrides_are_named(bad):
    with pytest.raises(LabelingError, match="sharpnes"):
        thresholds_from_protocol(load_protocol("demo"), parse_overrides(bad))


def test_non_positive_threshold_refused():
    with pytest.raises(LabelingError, match="positive"):
        thresholds_from_protocol(load_protocol("demo"), {"openness_min": 0.0})
