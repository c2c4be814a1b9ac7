"""The ``ciskit dataset`` commands, in process."""

from __future__ import annotations

from ciskit.cli import main


def test_build_query_split_verify(make_work_dir, tmp_path, capsys):
    w = make_work_dir(subjects=("S01", "S02"), frames=3)
    out = tmp_path / "ds"
    assert main(["dataset", "build", str(w.root), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "built 2 session(s)" in text and f"{w.crops} crops" in text

    assert (
        main(
            [
                "dataset",
                "query",
                str(out),
                "--region",
                "2,2",
                "--yaw",
                "0",
                "--pitch",
                "0",
                "--subject",
                "S01",
                "--valid",
                "--export",
                str(tmp_path / "x"),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "4 takes, 1 subjects" in text and "bytes" in text and "exported" in text
    assert len(list((tmp_path / "x").rglob("*.jpg"))) > 0

    assert (
        main(["dataset", "split", str(out), "--scheme", "subject", "--seed", "3", "--test-subjects", "1"])
        == 0
    )
    assert "test" in capsys.readouterr().out
    assert main(["dataset", "split", str(out), "--scheme", "field"]) == 2  # one field only: a clear error
    assert "two fields" in capsys.readouterr().err
    assert main(["dataset", "verify", str(out)]) == 0
    assert "sound" in capsys.readouterr().out


def test_query_argument_errors(small, capsys):
    _, root = small
    try:
        main(["dataset", "query", str(root), "--region", "4"])
    except SystemExit as exc:
        assert exc.code == 2
    assert "ROW,COL" in capsys.readouterr().err
    assert main(["dataset", "info", str(root / "nope")]) == 2
