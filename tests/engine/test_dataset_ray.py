"""`ciskit dataset build --engine ray` against the shared 127.0.0.1 Ray head writes the same dataset as
`--engine local`: same file names, byte-identical data files, the same manifest and info but for the
fields that say when and under which random audit key a build ran."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest

from ciskit.cli import main as cli_main
from dataset import verify
from dataset.synthetic import SyntheticWorkDir, write_work_dir
from tests.engine.conftest import RayHead

SUBJECTS = ("S01", "S02", "S03")  # the demo protocol has one field: three sessions


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> SyntheticWorkDir:
    # failed_takes: each session also has an ingest error row and an ingest_failed take. No unlabelled
    # takes: the dataset's own error rows carry the wall-clock time they were found (time_utc), which
    # differs between any two builds, local or not.
    root = tmp_path_factory.mktemp("dsray") / "work"
    return write_work_dir(root, subjects=SUBJECTS, frames=2, max_takes=5, failed_takes=1)


def data_files(root: Path) -> dict[str, str]:
    """sha256 of every file under the dataset but meta/ (temporaries would show here too)."""
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.relative_to(root).parts[0] != "meta"
    }


def manifest_minus_times(root: Path) -> dict[str, Any]:
    man = json.loads((root / "meta/manifest.json").read_text())
    for rec in man["sessions"].values():
        rec.pop("built_utc")  # when this run built the session
    return dict(man)


def info_minus_run_fields(root: Path) -> dict[str, Any]:
    info = json.loads((root / "meta/info.json").read_text())
    # when the dataset was made and last changed, and the random key of its audit log (new per dataset)
    for k in ("created_utc", "updated_utc", "audit_key"):
        info.pop(k)
    return dict(info)


def build(work: str | Path, out: Path, *extra: str) -> int:
    return cli_main(["dataset", "build", str(work), "--out", str(out), *extra])


def test_local_and_ray_dataset_builds_write_the_same_files(
    ray_head: RayHead, work: SyntheticWorkDir, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    local, ray = tmp_path / "local", tmp_path / "ray"
    assert build(work.root, local, "--engine", "local", "--workers", "2") == 0
    argv = ["--engine", "ray", "--address", ray_head.address, "--workers", "2", "--cpus-per-session", "1"]
    argv += ["--memory-per-session-mb", "300", "--max-retries", "1", "--progress"]
    assert build(work.root, ray, *argv) == 0
    out = capsys.readouterr()
    assert f"built {len(SUBJECTS)} session(s)" in out.out
    assert f"{len(SUBJECTS)}/{len(SUBJECTS)}" in out.err  # the progress bar saw every session on the cluster

    fl, fr = data_files(local), data_files(ray)
    assert sorted(fl) == sorted(fr)  # same names, nothing extra, no temporaries
    assert len(fl) == 3 * len(SUBJECTS)  # crops, takes and errors of each session
    assert fl == fr  # byte for byte
    ml, mr = manifest_minus_times(local), manifest_minus_times(ray)
    assert ml == mr  # includes every file's sha256, rows and row groups, and each session's counts
    assert {f["path"] for rec in mr["sessions"].values() for f in rec["files"].values()} == set(fr)
    assert info_minus_run_fields(local) == info_minus_run_fields(ray)
    assert info_minus_run_fields(ray)["counts"]["takes"] == work.takes
    for root in (local, ray):
        rep = verify(root)
        assert rep.ok, rep.lines()

    # A rerun on Ray finds every session unchanged and sends nothing.
    before = (ray / "meta/manifest.json").read_text()
    assert build(work.root, ray, *argv) == 0
    assert f"built 0 session(s), kept {len(SUBJECTS)} unchanged" in capsys.readouterr().out
    assert data_files(ray) == fr
    assert json.loads((ray / "meta/manifest.json").read_text())["sessions"] == json.loads(before)["sessions"]


def test_dataset_build_refuses_object_storage(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert build("s3://bucket/work", tmp_path / "ds") == 2
    err = capsys.readouterr().err
    assert "s3://bucket/work" in err and "not supported" in err
    assert not (tmp_path / "ds").exists()
