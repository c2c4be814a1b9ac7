"""The local engine: a process pool that survives failing tasks and dying workers; kill -9 and resume."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from capture import ingest_pool, plan_ingest, read_crops, read_takes
from capture.ingest import WORKER_MEMORY_BYTES, available_memory_bytes
from ciskit.engine import EngineError, TaskResult, run_tasks
from tests.capture.ingest_media import (
    DEMO_TAKES,
    encode_video,
    face_scene,
    make_session,
    moving_frames,
    posed_tag_photo,
    rotation_xyz,
    small_protocol,
    small_protocol_yaml,
    write_png,
)
from tests.capture.test_ingest import _ingest

REPO = Path(__file__).resolve().parents[2]


def square_or_fail(x: int) -> int:
    if x == 3:
        raise ValueError("three is not allowed")
    if x == 5:
        os._exit(7)  # the worker dies, as with a segfault or the OOM killer
    return x * x


def test_pool_reports_every_task_and_survives_failures() -> None:
    seen: list[TaskResult] = []
    results = run_tasks(square_or_fail, list(range(8)), workers=2, on_result=seen.append, max_retries=1)
    assert [r.index for r in results] == list(range(8)) and len(seen) == 8
    assert {r.index: r.value for r in results if r.ok} == {i: i * i for i in (0, 1, 2, 4, 6, 7)}
    assert "three is not allowed" in (results[3].error or "")
    assert results[3].attempts == 1  # a task's own exception is not retried
    assert "worker process died" in (results[5].error or "") and results[5].attempts == 2


def test_a_pool_found_broken_at_submit_loses_no_task(monkeypatch: pytest.MonkeyPatch) -> None:
    """A worker can die after wait() returned another task's result: the next submit then raises
    BrokenProcessPool. That task never started; it and the ones in flight must still run, once each."""
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    import ciskit.engine as engine

    class BreaksAtThirdSubmit(ProcessPoolExecutor):
        submits = 0

        def submit(self, fn, /, *args, **kwargs):  # type: ignore[no-untyped-def]
            type(self).submits += 1
            if type(self).submits == 3:
                raise BrokenProcessPool("a child process terminated abruptly")
            return super().submit(fn, *args, **kwargs)

    monkeypatch.setattr(engine, "ProcessPoolExecutor", BreaksAtThirdSubmit)
    seen: list[TaskResult] = []
    results = run_tasks(square_or_fail, [0, 1, 2, 4, 6], workers=2, on_result=seen.append, max_retries=1)
    assert BreaksAtThirdSubmit.submits > 5  # it did break, and the engine went on
    assert sorted(r.index for r in seen) == list(range(5))  # each reported exactly once
    assert [r.value for r in results] == [0, 1, 4, 16, 36] and all(r.ok for r in results)


def test_in_process_and_progress(capsys: pytest.CaptureFixture[str]) -> None:
    results = run_tasks(
        square_or_fail, [1, 2, 3], workers=0, progress=True, desc="squares", units=lambda v: v
    )
    assert [r.ok for r in results] == [True, True, False]
    assert "squares" in capsys.readouterr().err


def test_unknown_engine_and_bad_options() -> None:
    with pytest.raises(EngineError, match="not available"):
        run_tasks(square_or_fail, [1], engine="dask")
    with pytest.raises(EngineError, match="cluster engine"):
        run_tasks(square_or_fail, [1], address="10.0.0.1:6379")


def test_bad_ingest_options_are_refused_by_name() -> None:
    from capture import IngestOptions
    from capture.records import CaptureError

    with pytest.raises(CaptureError, match=r"segments 0 \(allowed: 1-16\)") as err:
        IngestOptions(segments=0)
    assert err.value.reason == "bad_options"
    with pytest.raises(CaptureError, match=r"crop_px 8 .*, jpeg_quality 0 "):
        IngestOptions(crop_px=8, jpeg_quality=0)


def _face_session(
    d: Path, shared_data: Path, takes: int, frames: int, gop: int | None = None
) -> tuple[Path, Path]:
    """A session of ``takes`` takes of the moving real face (``frames`` frames, a keyframe every ``gop``),
    each with a tag photo, and the small protocol's YAML beside it."""
    base, _ = face_scene(shared_data)
    video = encode_video(d / "v.mp4", moving_frames(base, frames), fps=30, gop=gop)
    photo = write_png(
        d / "tag.png", posed_tag_photo(2, 0.30, rotation_xyz(20, 10, 0), np.array([0.0, 0.0, 1.0]))
    )
    ids = DEMO_TAKES[:takes]
    sess = make_session(d / "S01-D2", dict.fromkeys(ids, video), dict.fromkeys(ids, photo))
    proto = d / "small.yaml"
    proto.write_text(small_protocol_yaml())
    return sess, proto


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from tests.conftest import SHARED_DATA

    if not SHARED_DATA.is_dir():
        pytest.skip("real test data missing")
    return _face_session(tmp_path_factory.mktemp("resume"), SHARED_DATA, takes=6, frames=20)


def test_takes_are_cut_the_same_way_whatever_the_pool(tmp_path: Path, shared_data: Path) -> None:
    """A take with a keyframe every 32 frames, ingested with --segments 2: in this process or in a pool of
    two, the same rows; without segments (the default) the rows before the cut are the same too, and the
    ingest version differs, so a change of segments re-ingests."""
    from ciskit.cli import main

    sess, proto = _face_session(tmp_path, shared_data, takes=2, frames=64, gop=32)
    common = ["--protocol", str(proto), "--every-n", "10"]
    runs = {
        "inproc": ["--workers", "0", "--segments", "2"],
        "pool": ["--workers", "2", "--segments", "2"],
        "one": ["--workers", "0"],
    }
    for name, extra in runs.items():
        assert main(["ingest", str(sess), "--out", str(tmp_path / name)] + extra + common) == 0
    crops = {name: read_crops(tmp_path / name) for name in runs}
    assert crops["pool"].equals(crops["inproc"])
    versions = {name: set(read_takes(tmp_path / name)["ingest_version"].to_pylist()) for name in runs}
    assert versions["inproc"] == versions["pool"] != versions["one"]
    assert "/s2/" in versions["inproc"].pop()
    seg, one = crops["inproc"].to_pandas(), crops["one"].to_pandas()
    assert (seg["frame_index"] == one["frame_index"]).all() and (seg["time_s"] == one["time_s"]).all()
    first = seg["frame_index"] < 32
    assert seg[first].equals(one[first])
    # the second segment starts with a detection of its own, as a take does
    assert not seg[seg["frame_index"] == 32]["tracked"].any()


def test_interpolate_blinks_is_part_of_the_ingest_version(tmp_path: Path, shared_data: Path) -> None:
    """``ciskit ingest --interpolate-blinks`` reaches the eye finder through IngestOptions: its own ingest
    version (so turning it on re-ingests), and on a take without a blink the same rows as without it (the
    interpolation itself: test_eyes.py and test_ingest_sim.py)."""
    from ciskit.cli import main

    sess, proto = _face_session(tmp_path, shared_data, takes=1, frames=30)
    common = ["--protocol", str(proto), "--workers", "0"]
    for name, extra in {"plain": [], "interp": ["--interpolate-blinks"]}.items():
        assert main(["ingest", str(sess), "--out", str(tmp_path / name)] + extra + common) == 0
    (plain,), (interp,) = (
        set(read_takes(tmp_path / n)["ingest_version"].to_pylist()) for n in ("plain", "interp")
    )
    assert "/blinks-interpolated/" in interp and "blinks" not in plain
    assert read_crops(tmp_path / "interp").equals(read_crops(tmp_path / "plain"))


def test_kill_9_then_rerun_gives_the_same_rows(tmp_path: Path, session: tuple[Path, Path]) -> None:
    sess, proto = session
    _ingest([sess], tmp_path / "reference")
    work = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "ciskit.cli",
        "ingest",
        str(sess),
        "--out",
        str(work),
        "--workers",
        "0",
        "--protocol",
        str(proto),
    ]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    takes_dir = work / "ingest" / "takes" / "S01-D2"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if takes_dir.is_dir() and any(p.suffix == ".parquet" for p in takes_dir.iterdir()):
            break
        time.sleep(0.02)
    assert proc.poll() is None, "ingest finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(list(takes_dir.glob("*.parquet")))
    assert 1 <= done < 6
    plan = plan_ingest([sess], work, protocol=small_protocol())
    assert len(plan.skipped) == done and len(plan.jobs) == 6 - done
    _ingest([sess], work)
    assert read_takes(work).equals(read_takes(tmp_path / "reference"))
    assert read_crops(work).equals(read_crops(tmp_path / "reference"))
    assert not [p for p in work.rglob(".*")]  # the killed run's temporaries are cleaned up


def test_cli_with_a_worker_pool(
    tmp_path: Path, session: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    from ciskit.cli import main

    sess, proto = session
    args = ["ingest", str(sess), "--out", str(tmp_path / "w"), "--workers", "2"]
    args += ["--protocol", str(proto), "--every-n", "10"]
    rc = main(args)
    assert rc == 0
    out = capsys.readouterr().out
    assert "ingested 6 takes (120 frames, 240 crops" in out
    rc = main(args)  # the same command again: every take is finished
    assert rc == 0 and "6 skipped" in capsys.readouterr().out


def test_one_decoder_thread_per_worker_gives_the_same_rows(
    tmp_path: Path, session: tuple[Path, Path]
) -> None:
    """The pool's decoder threads are a speed choice only: a pool of single-threaded decoders writes
    exactly the rows one in-process ingest with FFmpeg's own threads does."""
    from ciskit.cli import main

    sess, proto = session
    common = ["--protocol", str(proto), "--every-n", "10"]
    assert main(["ingest", str(sess), "--out", str(tmp_path / "a"), "--workers", "0"] + common) == 0
    pool = ["--workers", "2", "--decode-threads", "1"]
    assert main(["ingest", str(sess), "--out", str(tmp_path / "b")] + pool + common) == 0
    assert read_crops(tmp_path / "b").equals(read_crops(tmp_path / "a"))
    assert read_takes(tmp_path / "b").equals(read_takes(tmp_path / "a"))


@pytest.mark.parametrize(
    ("takes", "workers", "cores", "expected"),
    [
        (100, None, 16, (16, 1)),  # a study: a worker per core, one decoder thread each
        (3, None, 16, (3, 0)),  # fewer takes than cores: their decoders take the idle cores
        (1, None, 2, (1, 0)),
        (10, 4, 16, (4, 0)),  # a user's smaller pool leaves cores to FFmpeg's threads
        (20, 16, 16, (16, 1)),
        (10, 16, 16, (16, 0)),  # a pool bigger than the takes: cores would idle
        (10, 0, 2, (0, 0)),  # in-process
        (0, None, 8, (1, 0)),
    ],
)
def test_ingest_pool_size_and_decoder_threads(
    takes: int, workers: int | None, cores: int, expected: tuple[int, int]
) -> None:
    assert ingest_pool(takes, workers, cores, memory_bytes=64 << 30) == expected


@pytest.mark.parametrize(
    ("takes", "workers", "cores", "expected"),
    [
        (100, None, 16, (8, 1)),  # a study: a worker per two cores, each take's two decoders on a thread each
        (1, None, 2, (1, 1)),  # one take fills two cores with its two segments
        (3, None, 16, (3, 0)),  # three takes leave cores idle: FFmpeg's threads take them
        (100, None, 3, (2, 1)),
        (100, None, 1, (1, 1)),
    ],
)
def test_ingest_pool_counts_each_take_as_its_segments(
    takes: int, workers: int | None, cores: int, expected: tuple[int, int]
) -> None:
    assert ingest_pool(takes, workers, cores, memory_bytes=64 << 30, segments=2) == expected
    # memory for 5 segments: two workers
    assert ingest_pool(100, None, 16, memory_bytes=5 * WORKER_MEMORY_BYTES, segments=2) == (2, 0)


def test_ingest_pool_fits_the_memory() -> None:
    # 16 cores but memory for 5 workers: 5 of them, and their decoders use the idle cores
    assert ingest_pool(100, None, 16, memory_bytes=5 * WORKER_MEMORY_BYTES + 1) == (5, 0)
    assert ingest_pool(100, None, 16, memory_bytes=1) == (1, 0)  # always at least one
    assert ingest_pool(100, 16, 16, memory_bytes=1) == (16, 1)  # a pool the user asked for is kept
    assert available_memory_bytes() is None or available_memory_bytes() > 0


def _dies_on_five(x: int) -> int:
    if x == 5:
        os._exit(7)
    time.sleep(0.2)  # long enough that the others are in flight when 5 kills its worker
    return x


def test_a_dying_task_is_the_only_one_blamed() -> None:
    """Four workers, so three other tasks are in flight each time task 5 kills its worker: they are rerun
    alone and succeed; only 5 uses up its retries (before, its partners shared its deaths and failed)."""
    results = run_tasks(_dies_on_five, list(range(10)), workers=4, max_retries=1)
    assert {r.index for r in results if not r.ok} == {5}
    assert results[5].attempts == 2 and "worker process died" in (results[5].error or "")
    assert {r.index: r.value for r in results if r.ok} == {i: i for i in range(10) if i != 5}


def _note_pid_and_sleep(folder: str) -> int:
    """A task that says which worker runs it, then holds that worker as a long take would."""
    Path(folder, f"pid-{os.getpid()}").write_text("")
    time.sleep(60)
    return os.getpid()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by its new parent) is gone for our purpose
    with open(f"/proc/{pid}/stat") as fh:
        return fh.read().rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc to see the workers")
def test_workers_end_when_the_scheduler_is_killed(tmp_path: Path) -> None:
    """kill -9 of the scheduler alone (not its process group): its workers notice and end within seconds,
    instead of holding their models idle or finishing their takes beside a rerun's workers."""
    code = (
        "from ciskit.engine import run_tasks\n"
        "from tests.capture.test_ingest_engine import _note_pid_and_sleep\n"
        f"run_tasks(_note_pid_and_sleep, [{str(tmp_path)!r}] * 2, workers=2)\n"
    )
    scheduler = subprocess.Popen([sys.executable, "-c", code], cwd=REPO)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 90
        while len(workers) < 2 and time.monotonic() < deadline:
            workers = [int(p.name.split("-")[1]) for p in tmp_path.glob("pid-*")]
            time.sleep(0.2)
        assert len(workers) == 2, "the workers did not start"
        scheduler.kill()
        scheduler.wait()
        deadline = time.monotonic() + 10
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not [p for p in workers if _alive(p)], "workers outlived their scheduler"
    finally:
        scheduler.kill()
        for p in workers:
            if _alive(p):
                os.kill(p, signal.SIGKILL)
