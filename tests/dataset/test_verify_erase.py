"""verify names what is wrong; erase leaves no row or file of the subject and verify passes after it."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest

from ciskit.cli import main
from dataset import DatasetError, build_dataset, erase_subject, make_split, open_dataset, read_split, verify


def _every_byte(root):
    return {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}


def test_a_fresh_dataset_is_sound(small):
    _, root = small
    rep = verify(root, deep=True)
    assert rep.ok, rep.lines()
    assert rep.files_checked == 9 and rep.bytes_hashed > 0


@pytest.mark.parametrize("table", ["crops", "takes", "errors"])
def test_corrupting_one_file_fails_and_names_it(small, table):
    _, root = small
    victim = sorted(root.glob(f"{table}/S02/D2/*.parquet"))[0]
    data = bytearray(victim.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 8] = b"\xff" * 8
    victim.write_bytes(bytes(data))
    rep = verify(root)
    assert not rep.ok
    rel = victim.relative_to(root).as_posix()
    assert rep.bad_files == [rel], rep.lines()
    assert main(["dataset", "verify", str(root)]) == 1


def test_verify_finds_orphans_missing_files_and_count_drift(small):
    _, root = small
    stray = root / "crops/S01/D2/stray.parquet"
    stray.write_bytes((root / open_dataset(root).file_records("crops")[0]["path"]).read_bytes())
    gone = sorted(root.glob("takes/S03/D2/*.parquet"))[0]
    gone.unlink()
    info = json.loads((root / "meta/info.json").read_text())
    info["counts"]["crops"] += 1
    (root / "meta/info.json").write_text(json.dumps(info))
    rep = verify(root)
    bad = rep.bad_files
    assert "crops/S01/D2/stray.parquet" in bad
    assert gone.relative_to(root).as_posix() in bad
    assert "meta/info.json" in bad


def test_erase_leaves_no_row_or_file_of_the_subject(small, tmp_path):
    work, root = small
    make_split(root, "protocol")
    make_split(root, "subject", seed=2, test_subjects=1)
    (root / "cache").mkdir()
    (root / "cache/normalisation-S02.npy").write_bytes(b"derived from S02")
    before = open_dataset(root).info["counts"]

    rep = erase_subject(root, "S02")
    assert rep.sessions == 1 and rep.crop_rows == before["crops"] // 3 and rep.split_rows > 0

    for path, data in _every_byte(root).items():
        assert b"S02" not in data, f"{path} still holds the subject"
        assert "S02" not in str(path.relative_to(root))
    ds = open_dataset(root)
    assert ds.subjects == ["S01", "S03"]
    for t in ("crops", "takes", "errors"):
        assert "S02" not in set(ds.table(columns=["subject"], table=t)["subject"].to_pylist())
    for name in ("protocol", "subject-k1-seed2"):
        assert "S02" not in set(read_split(root, name)["subject"].to_pylist())
    assert ds.info["counts"]["crops"] == before["crops"] - rep.crop_rows
    assert not (root / "cache").exists()
    audit = [json.loads(line) for line in (root / "meta/audit.jsonl").read_text().splitlines()]
    assert len(audit) == 1 and audit[0]["crop_rows"] == rep.crop_rows and "subject_hmac" in audit[0]
    assert verify(root).ok, verify(root).lines()

    # the work dir still holds S02: a rebuild must not bring them back
    again = build_dataset(work.root, root, rebuild=True)
    assert again.refused == ("S02-D2",) and open_dataset(root).subjects == ["S01", "S03"]
    with pytest.raises(DatasetError, match="no subject"):
        erase_subject(root, "S02")


def test_erase_finishes_after_a_crash_between_commit_and_delete(small, monkeypatch):
    _, root = small
    import dataset.erase as erase_mod

    def cut(*args, **kwargs):
        raise KeyboardInterrupt("power cut")

    monkeypatch.setattr(erase_mod, "remove_files", cut)
    with pytest.raises(KeyboardInterrupt):
        erase_subject(root, "S01")
    monkeypatch.undo()
    assert open_dataset(root).subjects == ["S02", "S03"]  # committed: readers no longer see S01
    rep = verify(root)
    assert not rep.ok and all(p.split("/")[1] == "S01" for p in rep.bad_files)  # the files are still there
    erase_subject(root, "S01")  # the rerun removes them
    assert not [p for p in root.rglob("*") if "S01" in p.name] and verify(root).ok


def test_cli_erase_and_info(small, capsys):
    _, root = small
    assert main(["dataset", "erase", str(root), "--subject", "S03"]) == 0
    out = capsys.readouterr().out
    assert "erased 1 subject" in out and "S03" not in out
    assert main(["dataset", "info", str(root)]) == 0
    assert "2 subjects" in capsys.readouterr().out
    assert main(["dataset", "erase", str(root), "--subject", "S03"]) == 2
    pq.read_table(open_dataset(root).files("crops")[0])  # still plain Parquet
