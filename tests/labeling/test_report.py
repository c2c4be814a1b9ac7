"""The validity report: self-contained, numbers that match the labels, and what a browser shows."""

from __future__ import annotations

import base64
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from ciskit.cli import main
from labeling import LabelingError, label_work_dir, read_labels, write_report
from labeling.report import phone_axis_angles
from protocols import load_protocol, plan_takes
from tests.labeling.conftest import build_study, phone_rotation

IMG = re.compile(r'<img alt="([^"]*)" src="data:(image/\w+);base64,([^"]+)">')


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """One labelled study and its report, shared by the read-only tests of this module."""
    work = build_study(tmp_path_factory.mktemp("report") / "study")
    label_work_dir(work)
    path = write_report(work, work.parent / "out")
    return work, path, path.read_text()


def test_report_is_one_offline_file(report):
    _, path, text = report
    assert [p.name for p in path.parent.iterdir()] == ["report.html"]
    assert not re.search(r"(src|href)=\"?(https?:|//)", text), "the report must not load anything"
    assert "<script" not in text and "<link" not in text
    pngs = [m for m in IMG.finditer(text) if m.group(2) == "image/png"]
    assert len(pngs) >= 6  # reasons, subjects, heatmap, phone, heights, spot area
    for m in pngs:
        img = cv2.imdecode(np.frombuffer(base64.b64decode(m.group(3)), np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape[0] > 100, m.group(1)


def test_report_numbers_match_the_labels(report):
    work, _, text = report
    labels = read_labels(work).to_pylist()
    share = sum(r["valid"] for r in labels) / len(labels)
    assert f"{100 * share:.2f} %</span> valid: {sum(r['valid'] for r in labels):,} of {len(labels):,}" in text
    # the heatmap's table: region R(3, 1) of the position runs
    cell = [r for r in labels if r["kind"] == "position" and (r["region_row"], r["region_col"]) == (3, 1)]
    expect = f"{100 * sum(r['valid'] for r in cell) / len(cell):.1f} % of {len(cell)}"
    row3 = re.search(r"<tr><td>row 3</td>(.*?)</tr>", text)
    assert row3 and expect in row3.group(1).split("</td>")[0]
    # coverage: the last 6 planned takes of each subject are missing, and named
    missing = [t.take_id for t in plan_takes(load_protocol("demo"))[-6:]]
    for subj in ("S01", "S02"):
        row = re.search(rf"<tr><td>{subj}</td><td>{subj}-D2</td><td>D2</td>(.*?)</tr>", text)
        assert (
            row
            and "<td class=n>44</td><td class=n>38</td><td class=n>0</td><td class=n>6</td>" in row.group(1)
        )
        assert missing[0] in row.group(1)


def test_example_crops_are_the_ingested_jpegs(report):
    work, _, text = report
    labels = read_labels(work).to_pylist()
    present = {r for row in labels for r in row["reasons"]}
    for reason in present:
        assert f"<h3>{reason}: " in text
    block = text.split("<h3>motion_blur: ")[1].split("<h3>")[0]
    first = IMG.search(block)
    assert first and first.group(2) == "image/jpeg"
    crop_id = re.search(r"</?div class=crop>.*?>([^<>]+/[^<>]+/\d+/(?:left|right))<br>", block)
    assert crop_id
    session, take, frame, eye = crop_id.group(1).split("/")
    crops = pq.read_table(work / "ingest" / "crops" / session / f"{take}.parquet").to_pylist()
    jpeg = next(c["crop_jpeg"] for c in crops if c["frame_index"] == int(frame) and c["eye"] == eye)
    assert base64.b64decode(first.group(3)) == jpeg
    row = next(r for r in labels if r["crop_id"] == crop_id.group(1))
    assert "motion_blur" in row["reasons"]


def test_phone_axis_angles():
    yaw, pitch, tilt = phone_axis_angles(phone_rotation(10.0, 0.0))
    assert (yaw, pitch, tilt) == pytest.approx((10.0, 0.0, 10.0), abs=1e-6)
    assert phone_axis_angles(phone_rotation(-20.0, 15.0))[:2] == pytest.approx((-20.0, 15.0))
    assert phone_axis_angles([1, 0, 0, 0, -1, 0, 0, 0, -1]) == pytest.approx((0.0, 0.0, 0.0))


def test_report_command_and_errors(study_work_dir, tmp_path, capsys):
    with pytest.raises(LabelingError, match="no labels"):
        write_report(study_work_dir, tmp_path / "none")
    label_work_dir(study_work_dir)
    assert main(["report", str(study_work_dir), "--out", str(tmp_path / "cli"), "--examples", "2"]) == 0
    assert "report.html" in capsys.readouterr().out


def _find(screen: np.ndarray, template: np.ndarray) -> float:
    return float(cv2.minMaxLoc(cv2.matchTemplate(screen, template, cv2.TM_CCOEFF_NORMED))[1])


@pytest.mark.browser
def test_headless_chromium_shows_heatmap_and_crops(report, tmp_path):
    """Also keeps the screenshot where CISKIT_SCREENSHOT_DIR points, to look at."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("chromium not installed (make browser, or apt-get install -y chromium)")
    _, path, text = report
    shot = tmp_path / "shot.png"
    with tempfile.TemporaryDirectory() as profile:
        proc = subprocess.run(
            [
                exe,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--force-device-scale-factor=1",
                "--hide-scrollbars",
                f"--user-data-dir={profile}",
                f"--screenshot={shot}",
                "--window-size=1280,3600",
                path.as_uri(),
            ],
            capture_output=True,
            timeout=120,
        )
    assert shot.is_file(), proc.stderr.decode(errors="replace")[-2000:]
    if os.environ.get("CISKIT_SCREENSHOT_DIR"):
        shutil.copy(shot, Path(os.environ["CISKIT_SCREENSHOT_DIR"]) / "report-screenshot.png")
    screen = cv2.imread(str(shot), cv2.IMREAD_GRAYSCALE)
    images = {m.group(1): base64.b64decode(m.group(3)) for m in IMG.finditer(text)}
    heatmap = next(v for k, v in images.items() if "per region" in k)
    tmpl = cv2.imdecode(np.frombuffer(heatmap, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert _find(screen, tmpl) > 0.95, "the heatmap is not on screen"
    crop = next(v for k, v in images.items() if k == "motion_blur crop")
    tmpl = cv2.resize(cv2.imdecode(np.frombuffer(crop, np.uint8), cv2.IMREAD_GRAYSCALE), (128, 128))
    assert _find(screen, tmpl) > 0.9, "the example crops are not on screen"
