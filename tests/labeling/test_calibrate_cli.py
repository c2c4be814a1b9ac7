"""Calibration against hand labels, and the label command in-process."""

from __future__ import annotations

import numpy as np
import pytest

from ciskit.cli import main
from labeling import LabelingError, calibrate, read_hand_labels, read_labels

TAKE = "D2-r2c2-t1-y+00-p+00"


@pytest.fixture
def hand_work(make_work_dir, tmp_path):
    """40 crops: sharpness spread over 0.05..0.6 and openness over 0.1..0.9; a person saw blur below 0.2
    and a closed eye below 0.25, not where the demo protocol puts its thresholds. No directional edge
    steepness (as ingested before it existed): the absolute sharpness alone decides blur, and that is
    the threshold to fit (a take-relative measure would yield the floor to a take this sharp)."""
    rng = np.random.default_rng(3)
    sharp = rng.uniform(0.05, 0.6, 40)
    openness = rng.uniform(0.1, 0.9, 40)
    meas = [
        {"sharpness": float(s), "openness": float(o), "edge_steepness": None} for s, o in zip(sharp, openness)
    ]
    work = make_work_dir({TAKE: meas})
    lines = ["crop_id,verdict"]
    for i, (s, o) in enumerate(zip(sharp, openness)):
        verdict = "eye_closed" if o < 0.25 else "motion_blur" if s < 0.2 else "valid"  # root cause first
        lines.append(f"S01-D2/{TAKE}/{i // 2}/{('left', 'right')[i % 2]},{verdict}")
    csv_path = tmp_path / "hand.csv"
    csv_path.write_text("\n".join(lines) + "\n")
    return work, csv_path, sharp, openness


def test_calibration_finds_the_hand_threshold(hand_work):
    work, csv_path, sharp, openness = hand_work
    cal = calibrate(work, csv_path)
    fits = {f.reason: f for f in cal.fits}
    assert cal.crops == 40 and cal.unmatched == []
    assert fits["motion_blur"].before != (1.0, 1.0)  # the protocol's threshold disagrees with the person
    assert fits["motion_blur"].after == (1.0, 1.0)
    assert sharp[sharp < 0.2].max() < cal.overrides["sharpness_min"] <= sharp[sharp >= 0.2].min()
    assert fits["eye_closed"].after == (1.0, 1.0)
    assert cal.accuracy_after > cal.accuracy_before
    assert "--set sharpness_min=" in "\n".join(cal.lines())


def test_label_command_with_calibration_and_set(hand_work, capsys):
    work, csv_path, _, _ = hand_work
    assert main(["label", str(work), "--calibrate", str(csv_path)]) == 0
    out = capsys.readouterr().out
    assert "calibrated on 40 hand-labelled crops" in out and "rows/s" in out
    verdicts = dict(line.split(",") for line in csv_path.read_text().splitlines()[1:])
    labels = read_labels(work).to_pylist()
    assert {r["crop_id"]: (r["reasons"] or ["valid"])[0] for r in labels} == verdicts
    assert (work / "labels" / "_calibration.json").is_file()

    assert main(["label", str(work), "--set", "sharpness_min=0.7"]) == 0
    assert all(r["reasons"] in (["motion_blur"], ["eye_closed"]) for r in read_labels(work).to_pylist())


def test_label_command_reports_bad_input(tmp_path, capsys):
    assert main(["label", str(tmp_path)]) == 2
    assert "no ingest/ folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("crop,verdict\n", "header"),
        ("crop_id,verdict\nS/T/1/left,blurry\n", ":2: verdict 'blurry'"),
        ("crop_id,verdict\nS/T/left,valid\n", ":2: crop_id"),
        ("crop_id,verdict\nS/T/1/left,valid\nS/T/1/left,valid\n", ":3: crop_id S/T/1/left is labelled twice"),
    ],
)
def test_hand_label_errors_name_file_and_line(tmp_path, text, match):
    p = tmp_path / "hand.csv"
    p.write_text(text)
    with pytest.raises(LabelingError, match=match):
        read_hand_labels(p)
