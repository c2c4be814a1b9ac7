"""Scores and reasons from measurements: one table of cases, each crossing one threshold."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from capture.records import CROP_SCHEMA
from labeling import REASONS, LabelingError, parse_overrides, score_crops, thresholds_from_protocol
from labeling.validity import MASKS, RESOLVED_SPOT_PX, STEADY_SPOT_AREA_MIN, with_take_measures
from protocols import load_protocol
from tests.labeling.conftest import GOOD, crop_rows

THR = thresholds_from_protocol(load_protocol("demo"))

CASES = [
    ({}, []),
    ({"sharpness": 0.1}, ["motion_blur"]),
    ({"motion_blur": 0.97}, ["motion_blur"]),
    ({"openness": 0.1}, ["eye_closed"]),
    # a closed eye hides its spot: the spot reasons follow from it and are not listed
    ({"openness": 0.05, "spot_present": False, "spot_area_px": 0.0}, ["eye_closed"]),
    ({"openness": 0.05, "sharpness": 0.1, "motion_blur": 0.97}, ["eye_closed"]),
    ({"spot_present": False, "spot_area_px": None}, ["spot_missing"]),
    ({"spot_area_px": 2.0}, ["spot_missing"]),
    ({"spot_under_lid": 0.5}, ["spot_occluded"]),
    ({"spot_edge_cut": 0.6}, ["spot_occluded"]),
    ({"spot_hidden": 0.8}, ["spot_occluded"]),
    ({"spot_hidden": 0.5}, []),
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


def _take(measurements: list[dict]) -> pa.Table:
    return pa.Table.from_pylist(crop_rows("S01-D2", "D2-r1c1-t1-y+00-p+00", measurements), schema=CROP_SCHEMA)


def _blurred_take(frames: int = 40, blurred: tuple[int, ...] = (10, 11, 25)) -> list[dict]:
    """Both eyes of ``frames`` frames; on ``blurred`` frames every direction but one keeps its steepness."""
    rng = np.random.default_rng(1)
    rows = []
    for f in range(frames):
        for eye in ("left", "right"):
            steep = [float(v) for v in rng.uniform(3.5, 4.5, 4)]
            if f in blurred:
                steep[2] *= 0.5  # a streak along 45 degrees halves the edges across it
            rows.append({"frame_index": f, "eye": eye, "edge_steepness": steep, "sharpness": min(steep)})
    return rows


def test_blur_relative_to_the_take_flags_the_blurred_frames_only():
    rows = _blurred_take()
    table = with_take_measures(_take(rows), THR)
    rel = table["sharpness_rel"].to_numpy(zero_copy_only=False)
    frames = table["frame_index"].to_numpy()
    blurred = np.isin(frames, (10, 11, 25))
    assert rel[blurred].max() < 0.7 and rel[~blurred].min() > THR["sharpness_rel_min"]
    flags = score_crops(table, THR).flags[:, REASONS.index("motion_blur")]
    # the absolute sharpness (>= 1.75) passes everywhere: only the take-relative measure sees the blur
    assert (flags == blurred).all()


def test_a_frame_is_as_sharp_as_its_sharpest_judged_eye():
    rows = _blurred_take(blurred=())
    for r in rows:
        if r["frame_index"] == 5 and r["eye"] == "left":
            r["edge_steepness"] = [1.0, 1.0, 1.0, 1.0]  # a strand over this eye took its edges away
        if r["frame_index"] == 7 and r["eye"] == "right":
            r["openness"] = 0.2  # too narrow to judge: the open left eye speaks for the frame
            r["edge_steepness"] = [0.5, 0.5, 0.5, 0.5]
    table = with_take_measures(_take(rows), THR)
    rel = table["sharpness_rel"].to_numpy(zero_copy_only=False)
    assert rel.min() > THR["sharpness_rel_min"]


def test_a_narrowed_eyes_lid_edges_beside_a_sharp_eye_are_no_motion_blur():
    """A lowered lid leaves an eye under blur_openness_min whose edges run mostly along the lids: its
    directional contrast (``motion_blur``) reads over motion_blur_max. Where the other eye speaks for the
    frame and finds it as sharp as usual, that is no blur; where it does not (both narrowed, or the frame
    blurred), the directional measure still counts."""
    rows = _blurred_take(blurred=(30,))
    for r in rows:
        r["openness"] = 0.6
        r["motion_blur"] = 0.2
        if r["eye"] == "right" and 10 <= r["frame_index"] <= 20:
            r["openness"] = 0.9 * THR["blur_openness_min"]
            r["motion_blur"] = THR["motion_blur_max"] + 0.02
        if r["eye"] == "right" and r["frame_index"] == 30:
            r["motion_blur"] = THR["motion_blur_max"] + 0.02
    table = with_take_measures(_take(rows), THR)
    frames = table["frame_index"].to_numpy()
    right = table["eye"].to_numpy(zero_copy_only=False) == "right"
    flags = score_crops(table, THR).flags[:, REASONS.index("motion_blur")]
    narrowed = right & (frames >= 10) & (frames <= 20)
    assert not flags[narrowed].any()
    assert flags[frames == 30].all()  # the shake: the frame is not sharp, the directional contrast counts
    # an open eye's directional contrast still counts whatever the other eye says
    rows_open = [dict(r, openness=0.6) if r["eye"] == "right" else r for r in rows]
    open_flags = score_crops(with_take_measures(_take(rows_open), THR), THR).flags[
        :, REASONS.index("motion_blur")
    ]
    assert open_flags[narrowed].all()


def test_a_blink_on_its_way_does_not_pass_for_a_blur():
    # both eyes narrow together on frames 12-13 (a blink, not yet closed) and lose edges of their own;
    # frame 30 is a real shake with both eyes at their usual opening
    rows = _blurred_take(blurred=(30,))
    for r in rows:
        r["openness"] = 0.6
        if r["frame_index"] in (12, 13):
            r["openness"] = 0.45 if r["eye"] == "left" else 0.5  # both under 0.85 x the take's 0.6
            # fewer edges, but still over the absolute floor (sharpness_min 1.8): only sharpness_rel could err
            r["edge_steepness"] = [v * 0.6 for v in r["edge_steepness"]]
            r["sharpness"] = min(r["edge_steepness"])
    table = with_take_measures(_take(rows), THR)
    frames = table["frame_index"].to_numpy()
    flags = score_crops(table, THR).flags[:, REASONS.index("motion_blur")]
    assert flags[frames == 30].all()
    assert not flags[np.isin(frames, (12, 13))].any()
    # without the relative opening the narrowed eyes would judge the frame, and call it blurred
    loose = THR.with_overrides({"blur_openness_rel_min": 1e-6, "blur_openness_min": 0.4})
    assert (
        score_crops(with_take_measures(_take(rows), loose), loose)
        .flags[frames == 12, REASONS.index("motion_blur")]
        .all()
    )


def test_an_eye_reopening_from_a_blink_does_not_pass_for_a_blur():
    # frames 14-16 closed (a blink); on frame 17 both eyes read almost their usual opening (MediaPipe's lids
    # lag behind the real ones) but show fewer edges of their own: a blink's edge, not a shake. Frame 30 is a
    # real shake. Frame 22: both eyes narrowed below blur_openness_min (nobody speaks for the frame), their
    # edges under the absolute floor in a take that is sharp otherwise: not judged, not "blurred"
    rows = _blurred_take(blurred=(30,))
    for r in rows:
        f = r["frame_index"]
        r["openness"] = 0.6
        if f in (14, 15, 16):
            r["openness"] = 0.1
        if f == 17:
            r["openness"] = 0.55  # over 0.85 x the take's 0.6: without the blink's edge this eye speaks
            r["edge_steepness"] = [v * 0.65 for v in r["edge_steepness"]]
            r["sharpness"] = min(r["edge_steepness"])
        if f == 22:
            r["openness"] = 0.4
            r["edge_steepness"] = [1.2, 1.3, 1.2, 1.4]
            r["sharpness"] = 1.2
    table = with_take_measures(_take(rows), THR)
    frames = table["frame_index"].to_numpy()
    rel = table["sharpness_rel"].to_numpy(zero_copy_only=False)
    assert np.isnan(rel[np.isin(frames, (17, 22))]).all()
    flags = score_crops(table, THR).flags[:, REASONS.index("motion_blur")]
    assert flags[frames == 30].all()
    assert not flags[frames != 30].any()
    # a frame a blink's edge away from the closed ones speaks again
    assert np.isfinite(rel[frames == 19]).all() and rel[frames == 19].min() > THR["sharpness_rel_min"]


def test_take_measures_need_a_reference():
    few = with_take_measures(_take(_blurred_take(frames=4)), THR)  # 4 crops per eye: no reference
    assert np.isnan(few["sharpness_rel"].to_numpy(zero_copy_only=False)).all()
    old = with_take_measures(_take(_blurred_take()).drop_columns(["edge_steepness"]), THR)
    assert old["sharpness_rel"].null_count == old.num_rows
    assert not score_crops(old, THR).flags[:, REASONS.index("motion_blur")].any()


def test_a_spot_missing_where_the_take_shows_it_is_also_occluded():
    rows = [{"frame_index": f, "eye": e} for f in range(20) for e in ("left", "right")]
    for r in rows:
        if r["eye"] == "left" and r["frame_index"] in (3, 4):
            r |= {"spot_present": False, "spot_area_px": 0.0}
        if r["eye"] == "right":  # this eye never shows a spot in the take: missing, nothing hides it
            r |= {"spot_present": False, "spot_area_px": 0.0}
    table = with_take_measures(_take(rows), THR)
    v = score_crops(table, THR)
    left = np.array(table["eye"].to_pylist()) == "left"
    frames = table["frame_index"].to_numpy()
    gone = left & np.isin(frames, (3, 4))
    assert all(v.reasons_of(i) == ["spot_missing", "spot_occluded"] for i in np.nonzero(gone)[0])
    assert all(v.reasons_of(i) == ["spot_missing"] for i in np.nonzero(~left)[0])
    assert v.valid[left & ~gone].all()


def test_a_spot_much_smaller_than_the_take_shows_it_is_occluded():
    rows = [{"frame_index": f, "eye": e} for f in range(30) for e in ("left", "right")]
    for r in rows:
        f, left = r["frame_index"], r["eye"] == "left"
        if left and f in (5, 6, 7, 8):
            r["spot_area_px"] = 20.0  # a strand over two thirds of it: one piece left, spot_hidden 0
        if left and f in (10, 11, 12, 13, 14):
            # the locator reads the iris 1.25 x as big: the crop shrinks the same spot by 1.25^2
            r |= {"iris_radius_px": 15.0, "spot_area_px": 60.0 / 1.25**2}
        if left and f >= 20:
            # a lock hides the spot and the search finds a bright patch of sclera, bigger and elsewhere:
            # not the spot's usual size (with it, the upper quartile would be 200 and every spot 'small')
            r |= {"spot_area_px": 200.0, "spot_cx_px": 12.0, "spot_cy_px": 40.0}
        if not left:
            r["spot_area_px"] = 12.0 + (f % 3)  # a small spot all take long is this eye's own size
    table = with_take_measures(_take(rows), THR)
    v = score_crops(table, THR)
    left = np.array(table["eye"].to_pylist()) == "left"
    frames = table["frame_index"].to_numpy()
    hidden = left & np.isin(frames, (5, 6, 7, 8))
    # the patch found where the lock hides the spot lies far from the eye's usual spot: not the spot, so
    # the spot is missing as well as hidden (as where nothing is found)
    patch = left & (frames >= 20)
    assert all(v.reasons_of(i) == ["spot_occluded"] for i in np.nonzero(hidden)[0])
    assert all(v.reasons_of(i) == ["spot_missing", "spot_occluded"] for i in np.nonzero(patch)[0])
    assert v.valid[~hidden & ~patch].all()
    moved = table["spot_moved_radii"].to_numpy(zero_copy_only=False)
    assert moved[patch].min() > 0.8 and moved[left & ~patch].max() < 0.1
    rel = table["spot_area_rel"].to_numpy(zero_copy_only=False)
    assert np.allclose(rel[left & np.isin(frames, (10, 11, 12, 13, 14))], 1.0)
    # without enough crops of an eye there is no usual size, and nothing is judged against one
    few = with_take_measures(_take(rows[:12]), THR)
    assert few["spot_area_rel"].null_count == few.num_rows


def test_a_well_resolved_spot_shows_a_smaller_occlusion():
    # both eyes lose 45 % of their spot on frames 5-8 (a strand; one piece left). The left eye's spot covers
    # ~57 frame pixels (240 crop px at 64 px for 2.6 x 12 px), whose clean area holds to a few per cent:
    # occluded. The right eye's covers ~14, whose area moves by whole pixels: not judged on that share
    rows = [{"frame_index": f, "eye": e} for f in range(30) for e in ("left", "right")]
    for r in rows:
        big = r["eye"] == "left"
        r["spot_area_px"] = (240.0 if big else 60.0) * (0.55 if r["frame_index"] in (5, 6, 7, 8) else 1.0)
    table = with_take_measures(_take(rows), THR)
    usual = table["spot_usual_px"].to_numpy(zero_copy_only=False)
    left = np.array(table["eye"].to_pylist()) == "left"
    frames = table["frame_index"].to_numpy()
    assert np.allclose(usual[left], 240 * (2.6 * 12 / 64) ** 2) and np.allclose(
        usual[~left], 60 * (2.6 * 12 / 64) ** 2
    )
    assert usual[left].min() >= RESOLVED_SPOT_PX > usual[~left].max()
    v = score_crops(table, THR)
    cut = left & np.isin(frames, (5, 6, 7, 8))
    assert all(v.reasons_of(i) == ["spot_occluded"] for i in np.nonzero(cut)[0])
    assert v.valid[~cut].all()
    # a share under spot_area_rel_min itself is occluded whatever the spot's size
    for r in rows:
        if r["eye"] == "right" and r["frame_index"] in (5, 6, 7, 8):
            r["spot_area_px"] = 60.0 * 0.4
    v = score_crops(with_take_measures(_take(rows), THR), THR)
    assert not v.valid[~left & np.isin(frames, (5, 6, 7, 8))].any()


def test_a_spot_whose_area_wavers_over_the_take_is_not_judged_on_the_resolved_margin():
    # a clean, well resolved spot (~57 frame px) that reads 0.55 of its size on half the take: where it lies
    # over the dark pupil the half-way threshold keeps less of its blurred edge than over the iris. The eye's
    # median area is then under STEADY_SPOT_AREA_MIN of its usual one, so those crops are not occluded at
    # spot_area_rel_min + the margin (0.6), only under spot_area_rel_min itself (0.5)
    rows = [{"frame_index": f, "eye": e} for f in range(30) for e in ("left", "right")]
    for r in rows:
        r["spot_area_px"] = 240.0 * (0.55 if r["frame_index"] % 2 else 1.0)
    table = with_take_measures(_take(rows), THR)
    steady = table["spot_area_steady"].to_numpy(zero_copy_only=False)
    assert steady.max() < STEADY_SPOT_AREA_MIN
    assert table["spot_usual_px"].to_numpy(zero_copy_only=False).min() >= RESOLVED_SPOT_PX
    assert score_crops(table, THR).valid.all()
    # the same spot steady at its size but for four frames: those four are occluded (the margin applies)
    for r in rows:
        r["spot_area_px"] = 240.0 * (0.55 if r["frame_index"] in (5, 6, 7, 8) else 1.0)
    steady_table = with_take_measures(_take(rows), THR)
    assert steady_table["spot_area_steady"].to_numpy(zero_copy_only=False).min() == pytest.approx(1.0)
    assert (~score_crops(steady_table, THR).valid).sum() == 8


def test_the_sharpness_floor_yields_to_a_sharp_take_but_catches_a_take_blurred_throughout():
    # frame 9's left eye: a lock of hair over the iris takes its edges away below the absolute floor, while
    # its frame is as sharp as the take usually is (the open right eye speaks for it): not a blur
    rows = _blurred_take(blurred=())
    for r in rows:
        if r["frame_index"] == 9 and r["eye"] == "left":
            r["sharpness"] = 0.5 * THR["sharpness_min"]
    table = with_take_measures(_take(rows), THR)
    assert table["sharpness_take"].to_numpy(zero_copy_only=False).min() > THR["sharpness_min"]
    assert not score_crops(table, THR).flags[:, REASONS.index("motion_blur")].any()
    # a take defocused throughout: every frame is as sharp as the take (sharpness_rel ~1), and the
    # floor, the only measure that can see it, still flags every crop
    for r in rows:
        r["sharpness"] = 0.5 * THR["sharpness_min"]
    blurred = with_take_measures(_take(rows), THR)
    rel = blurred["sharpness_rel"].to_numpy(zero_copy_only=False)
    assert rel.min() > THR["sharpness_rel_min"]
    assert score_crops(blurred, THR).flags[:, REASONS.index("motion_blur")].all()


def test_a_spot_split_by_the_phone_is_not_occluded_but_one_cut_smaller_is():
    rows = [{"frame_index": f, "eye": e} for f in range(30) for e in ("left", "right")]
    for r in rows:
        f = r["frame_index"]
        if r["eye"] == "left" and f in (4, 5, 6):
            # the phone's dark reflection splits the clean spot in two: pieces, wide apart, full size
            r |= {"spot_hidden": 0.8, "spot_edge_cut": 0.42, "spot_area_px": 66.0}
        if r["eye"] == "left" and f in (15, 16):
            r |= {"spot_hidden": 0.75, "spot_area_px": 30.0}  # a strand cut it and hid half of it
    table = with_take_measures(_take(rows), THR)
    v = score_crops(table, THR)
    left = np.array(table["eye"].to_pylist()) == "left"
    frames = table["frame_index"].to_numpy()
    cut = left & np.isin(frames, (15, 16))
    assert all(v.reasons_of(i) == ["spot_occluded"] for i in np.nonzero(cut)[0])
    assert v.valid[~cut].all()
    # the same split spot on its own, with no take to tell its usual size: the pieces decide
    alone = score_crops(_take([rows[2 * 4]]), THR)
    assert alone.reasons_of(0) == ["spot_occluded"]


def test_a_spot_at_its_usual_size_is_not_under_a_lid_the_locator_drew_through_it():
    rows = [{"frame_index": f, "eye": e} for f in range(30) for e in ("left", "right")]
    for r in rows:
        f, left = r["frame_index"], r["eye"] == "left"
        if left and f in (3, 4, 5):
            r["spot_under_lid"] = 0.6  # the locator's lid line runs through a spot of its usual size
        if left and f in (20, 21):
            # the lid came down over 40 % of it: over spot_area_rel_min, so only the lid share can tell
            r |= {"spot_under_lid": 0.6, "spot_area_px": 36.0}
        if not left:
            r["spot_under_lid"] = 0.5  # a lid over this eye's spot all take long: its usual area is cut
    table = with_take_measures(_take(rows), THR)
    lid_take = table["spot_lid_take"].to_numpy(zero_copy_only=False)
    left = np.array(table["eye"].to_pylist()) == "left"
    assert np.allclose(lid_take[left], 0.0) and np.allclose(lid_take[~left], 0.5)
    v = score_crops(table, THR)
    frames = table["frame_index"].to_numpy()
    lowered = left & np.isin(frames, (20, 21))
    assert all(v.reasons_of(i) == ["spot_occluded"] for i in np.nonzero(lowered | ~left)[0])
    assert v.valid[left & ~lowered].all()
    rel = table["spot_area_rel"].to_numpy(zero_copy_only=False)
    assert np.allclose(rel[lowered], 0.6) and THR["spot_area_rel_min"] < 0.6
    # one crop alone has no take to tell: its lid share decides
    assert score_crops(_take([rows[2 * 3]]), THR).reasons_of(0) == ["spot_occluded"]


def test_the_reference_sharpness_follows_where_the_eyes_look():
    # 90 frames at 30 fps; over frames 0-29 the eyes look elsewhere and every edge reads 0.7 of its
    # steepness elsewhere in the take (a take-wide median would call that second "blurred"); frame 15
    # is a real shake within it and frame 60 one outside it
    rows = _blurred_take(frames=90, blurred=(15, 60))
    for r in rows:
        if r["frame_index"] < 30:
            r["edge_steepness"] = [0.7 * v for v in r["edge_steepness"]]
            r["sharpness"] = min(r["edge_steepness"])
    table = with_take_measures(_take(rows), THR)
    frames = table["frame_index"].to_numpy()
    flags = score_crops(table, THR).flags[:, REASONS.index("motion_blur")]
    assert (flags == np.isin(frames, (15, 60))).all()


def test_a_glance_to_the_end_of_the_take_is_no_blur_but_shakes_before_it_are():
    # 120 frames at 30 fps; over the last 15 the eyes look down: the iris goes under the lower lid, its
    # lateral edges read 0.6 of their steepness before and the lid's edge across it 1.3. Every window
    # across that step holds as many frames before it as in it (the take ends), and its median called
    # the glance blurred (the paper protocol's S3-r1c1, seed 136). Shakes of 7 frames (0.23 s, the
    # longest the simulator makes), one at the take's start, stay blurred on every frame.
    shakes = tuple(range(3, 10)) + tuple(range(40, 47)) + tuple(range(90, 97))
    rows = _blurred_take(frames=120, blurred=shakes)
    for r in rows:
        if r["frame_index"] >= 105:
            steep = r["edge_steepness"]
            r["edge_steepness"] = [0.6 * steep[0], 1.3 * steep[1], steep[2], steep[3]]
            r["sharpness"] = min(r["edge_steepness"])
    table = with_take_measures(_take(rows), THR)
    frames = table["frame_index"].to_numpy()
    flags = score_crops(table, THR).flags[:, REASONS.index("motion_blur")]
    assert (flags == np.isin(frames, shakes)).all()
