"""`ciskit protocol plan|check|show` in-process."""

from __future__ import annotations

import csv

from ciskit.cli import main
from tests.capture.test_session import make_session


def test_plan_writes_csv_and_checklist(tmp_path, capsys):
    assert (
        main(["protocol", "plan", "paper", "--subject", "S07", "--field", "S2", "--out", str(tmp_path)]) == 0
    )
    out = capsys.readouterr().out
    assert "360 takes for S07" in out and "S2 position: 256" in out and "S2 pose: 104" in out
    rows = list(csv.DictReader((tmp_path / "plan-S07.csv").open()))
    assert len(rows) == 360 and rows[0]["video_file"] == f"videos/{rows[0]['take_id']}.mp4"
    assert (tmp_path / "plan-S07.html").stat().st_size > 10_000


def test_plan_refuses_a_name_as_subject(tmp_path, capsys):
    assert main(["protocol", "plan", "demo", "--subject", "Jane Doe", "--out", str(tmp_path)]) == 2
    assert not list(tmp_path.iterdir())


def test_check_exit_status_follows_coverage(tmp_path, capsys):
    make_session(tmp_path)
    assert main(["protocol", "check", str(tmp_path)]) == 0
    assert "complete" in capsys.readouterr().out
    lines = (tmp_path / "takes.csv").read_text().splitlines()
    (tmp_path / "takes.csv").write_text("\n".join(lines[:-1]) + "\n")
    assert main(["protocol", "check", str(tmp_path)]) == 1
    assert f"missing take: {lines[-1].split(',')[0]}" in capsys.readouterr().out


def test_errors_become_messages_not_tracebacks(tmp_path, capsys):
    assert main(["protocol", "check", str(tmp_path / "nope")]) == 2
    assert "session.yaml" in capsys.readouterr().err
    assert main(["protocol", "show", "nonexistent"]) == 2
    assert "not a shipped protocol" in capsys.readouterr().err
