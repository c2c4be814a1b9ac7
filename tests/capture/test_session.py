"""The session folder contract: consent, pseudonyms, takes.csv paths and ids, coverage against the plan."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from capture.coverage import check_coverage
from capture.session import (
    Consent,
    ConsentError,
    SessionError,
    SessionInfo,
    load_session,
    write_session_info,
    write_takes_table,
)
from protocols import load_protocol, plan_takes


def make_session(root: Path, *, n_takes: int | None = None, consent: bool = True, media: bool = True) -> Path:
    proto = load_protocol("demo")
    info = SessionInfo(
        session_id="S01-D2",
        subject="S01",
        height_m=1.72,
        field="D2",
        protocol_name="demo",
        protocol_version=load_protocol("demo").version,
        phone_model="test",
        calibration="calibration/",
        consent=Consent(True, "C-001", "2026-12-01"),
    )
    write_session_info(root, info)
    if not consent:
        doc = yaml.safe_load((root / "session.yaml").read_text())
        doc.pop("consent")
        (root / "session.yaml").write_text(yaml.safe_dump(doc))
    takes = plan_takes(proto, "D2")[:n_takes]
    for t in takes:
        if media:
            for rel in (t.video_file, t.apriltag_file):
                (root / rel).parent.mkdir(parents=True, exist_ok=True)
                (root / rel).write_bytes(b"x")
    write_takes_table(root, [(t.take_id, t.video_file, t.apriltag_file) for t in takes])
    return root


def test_a_complete_session_loads(tmp_path):
    s = load_session(make_session(tmp_path))
    assert s.info.subject == "S01" and s.protocol.ref == load_protocol("demo").ref
    assert len(s.takes) == len(plan_takes(s.protocol, "D2"))
    assert s.takes[0].video == tmp_path / s.takes[0].planned.video_file
    assert check_coverage(tmp_path).complete


def test_a_session_without_consent_is_refused(tmp_path):
    make_session(tmp_path, consent=False)
    with pytest.raises(ConsentError, match="consent is not recorded"):
        load_session(tmp_path)
    doc = yaml.safe_load((tmp_path / "session.yaml").read_text())
    doc["consent"] = {"recorded": False, "form_id": "C-1", "date": "2026-01-01"}
    (tmp_path / "session.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(ConsentError):
        load_session(tmp_path)


@pytest.mark.parametrize("name", ["Jane Doe", "janedoe", "S01; rm -rf", ""])
def test_subjects_must_be_pseudonym_codes(tmp_path, name):
    make_session(tmp_path)
    doc = yaml.safe_load((tmp_path / "session.yaml").read_text())
    doc["subject"] = name
    (tmp_path / "session.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(SessionError, match="pseudonym"):
        load_session(tmp_path)


def test_corrupt_session_yaml_names_the_file(tmp_path):
    make_session(tmp_path)
    (tmp_path / "session.yaml").write_text("subject: [S01\n")
    with pytest.raises(SessionError, match=r"session\.yaml: not valid YAML"):
        load_session(tmp_path)
    (tmp_path / "session.yaml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(SessionError, match="session.yaml"):
        load_session(tmp_path)


def test_a_phone_that_mirrors_its_selfies_is_declared_and_written_back(tmp_path):
    make_session(tmp_path)
    assert load_session(tmp_path).info.selfies_mirrored is False  # the default: nothing declared
    doc = yaml.safe_load((tmp_path / "session.yaml").read_text())
    doc["phone"]["selfies_mirrored"] = True
    (tmp_path / "session.yaml").write_text(yaml.safe_dump(doc))
    info = load_session(tmp_path).info
    assert info.selfies_mirrored is True
    write_session_info(tmp_path / "copy", info)
    assert (
        yaml.safe_load((tmp_path / "copy" / "session.yaml").read_text())["phone"]["selfies_mirrored"] is True
    )
    doc["phone"]["selfies_mirrored"] = "yes"
    (tmp_path / "session.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(SessionError, match=r"session\.yaml.*phone\.selfies_mirrored.*true or false"):
        load_session(tmp_path)


@pytest.mark.parametrize(
    ("video", "problem"),
    [
        ("../../etc/passwd", "leaves the session folder"),
        ("/etc/passwd", "absolute path"),
        ("C:\\videos\\a.mp4", "absolute path"),
        ("", "empty"),
    ],
)
def test_takes_table_rejects_bad_paths_with_file_and_line(tmp_path, video, problem):
    make_session(tmp_path, n_takes=3)
    lines = (tmp_path / "takes.csv").read_text().splitlines()
    tid, _, photo = lines[2].split(",")
    lines[2] = f'{tid},"{video}",{photo}'
    (tmp_path / "takes.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(SessionError) as info:
        load_session(tmp_path)
    assert f"takes.csv:3: {'video' if video else 'video'}" in str(info.value) and problem in str(info.value)


def test_unknown_and_duplicate_takes_are_rejected_and_reported(tmp_path):
    make_session(tmp_path, n_takes=4)
    table = tmp_path / "takes.csv"
    lines = table.read_text().splitlines()
    lines.append(lines[2])  # duplicate take, line 6
    lines.append("D2-r9c9-t1-y+00-p+00,videos/x.mp4,apriltag/x.jpg")  # unknown take, line 7
    table.write_text("\n".join(lines) + "\n")
    with pytest.raises(SessionError) as info:
        load_session(tmp_path)
    msg = str(info.value)
    assert "takes.csv:6: take D2-r1c1-t2-y+00-p+00 is listed again (first on line 3)" in msg
    assert "takes.csv:7: take id 'D2-r9c9-t1-y+00-p+00' is not in the plan" in msg


def test_coverage_names_missing_extra_and_duplicate_takes(tmp_path):
    make_session(tmp_path)
    table = tmp_path / "takes.csv"
    lines = table.read_text().splitlines()
    deleted = lines.pop(5).split(",")[0]
    lines.append(lines[3])
    table.write_text("\n".join(lines) + "\n")
    (tmp_path / "videos" / f"{lines[1].split(',')[0]}.mp4").unlink()
    report = check_coverage(tmp_path)
    assert not report.complete
    assert report.missing == [deleted]
    assert len(report.duplicate) == 1 and lines[3].split(",")[0] in report.duplicate[0]
    assert report.missing_files == [f"{lines[1].split(',')[0]}: videos/{lines[1].split(',')[0]}.mp4"]
    text = "\n".join(report.lines())
    assert f"missing take: {deleted}" in text and "INCOMPLETE" in text
