"""`ciskit ingest --engine ray` on a simulated session against the shared 127.0.0.1 Ray head: the same
files as `--engine local`, and a worker SIGKILLed mid-take costs nothing but a retry."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from ciskit.cli import main as cli_main
from tests.engine.conftest import RayHead

TAKES = 2


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim")
    argv = ["simulate", "demo", "--subjects", "1", "--seed", "1", "--width", "640", "--height", "360"]
    argv += ["--duration-s", "1", "--max-takes", str(TAKES), "--out", str(out)]
    assert cli_main(argv) == 0
    (sess,) = [p for p in out.iterdir() if (p / "session.yaml").is_file()]
    return sess


@pytest.fixture(scope="module")
def local_work(session: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("local") / "work"
    argv = ["ingest", str(session), "--out", str(work), "--lenient", "--engine", "local", "--workers", "1"]
    assert cli_main(argv) == 0
    return work


def files(work: Path) -> dict[str, str]:
    """sha256 of every file the run left, by path under the work dir (temporaries would show here too)."""
    return {
        str(p.relative_to(work)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(work.rglob("*"))
        if p.is_file()
    }


def share_calibration(local: Path, work: Path) -> None:
    """Start from the local run's camera calibration, which the driver computes before any take is sent.

    OpenCV's multithreaded calibrateCamera is not bit-reproducible from run to run (last digits of K,
    whichever engine follows), and the phone pose in each take row inherits those digits. Seeding the
    calibration cache keeps this test about the engine.
    """
    shutil.copytree(local / "ingest" / "calibration", work / "ingest" / "calibration")


def assert_same_outputs(a: Path, b: Path) -> None:
    fa, fb = files(a), files(b)
    assert sorted(fa) == sorted(fb)  # same names, nothing extra, no temporaries
    per_take = [k for k in fa if k.startswith(("ingest/takes/", "ingest/crops/"))]
    assert len(per_take) == 2 * TAKES
    assert {k: fa[k] for k in per_take} == {k: fb[k] for k in per_take}  # byte for byte
    # Error rows carry the wall-clock time they were found; everything else must match.
    for k in (k for k in fa if k.startswith("ingest/errors/")):
        ta, tb = (pq.read_table(w / k).drop_columns(["time_utc"]) for w in (a, b))
        assert ta.equals(tb), k


@pytest.mark.slow  # about 90 s here: simulation, a local ingest and a Ray ingest
def test_local_and_ray_ingest_write_the_same_files(
    ray_head: RayHead, session: Path, local_work: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    work = tmp_path / "work"
    argv = ["ingest", str(session), "--out", str(work), "--lenient", "--engine", "ray"]
    argv += ["--address", ray_head.address, "--cpus-per-take", "1", "--memory-per-take-mb", "400"]
    argv += ["--max-retries", "2", "--progress"]
    share_calibration(local_work, work)
    assert cli_main(argv) == 0
    out = capsys.readouterr()
    assert f"ingested {TAKES} takes" in out.out and "0 failed" in out.out
    assert f"{TAKES}/{TAKES}" in out.err  # the progress bar saw every take finish on the cluster
    assert_same_outputs(local_work, work)
    # A rerun on Ray finds everything done and sends nothing.
    assert cli_main(argv) == 0
    assert f"0 takes to ingest, {TAKES} already done" in capsys.readouterr().out


@pytest.mark.slow
def test_a_worker_killed_mid_take_is_retried_to_the_same_files(
    ray_head: RayHead, session: Path, local_work: Path, tmp_path: Path
) -> None:
    from capture import plan_ingest, read_takes
    from ciskit.engine import run_tasks
    from tests.engine.tasks import ingest_killed_once

    work = tmp_path / "work"
    share_calibration(local_work, work)
    plan = plan_ingest([session], work, strict=False)
    results = run_tasks(
        ingest_killed_once,
        plan.jobs,
        engine="ray",
        address=ray_head.address,
        max_retries=1,
        read_paths=[session],
        write_paths=[work],
    )
    assert (work / "killed-once").is_file()  # one attempt did die after decoding, before writing
    (work / "killed-once").unlink()
    assert [r.ok and r.value is not None and r.value.ok for r in results] == [True] * TAKES
    takes = read_takes(work)
    assert sorted(takes.column("take_id").to_pylist()) == sorted(j.take_id for j in plan.jobs)  # once each
    assert set(takes.column("status").to_pylist()) == {"ok"}
    assert_same_outputs(local_work, work)


def test_refuses_object_storage_and_unreachable_paths(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli_main(["ingest", "s3://bucket/S01-D2", "--out", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err
    assert "s3://bucket/S01-D2" in err and "not supported" in err and "Mount the bucket" in err
