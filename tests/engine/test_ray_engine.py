"""The Ray backend against a real Ray head on 127.0.0.1: exactly-once results, retries of lost workers,
no retries of raised errors, node checks, and resumption after the driver dies."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ciskit.ray_engine import (
    RayEngineError,
    RayOptions,
    UnsupportedInputError,
    is_loopback,
    run_ray,
    worker_path,
)
from tests.engine.conftest import REPO, RayHead, ray_env
from tests.engine.tasks import Unit, UnitOutcome, attempts, output_path, record_failure, square_unit


def run_units(units: list[Unit], seen: list[str] | None = None, **kw: object) -> list[UnitOutcome]:
    """Run on Ray and collect in task order; a failed unit is recorded the way ingest records a crash."""
    results: dict[int, UnitOutcome] = {}
    reads, writes = kw.pop("read_paths", ()), kw.pop("write_paths", ())

    def report(i: int, value: object, error: str | None, secs: float, attempts: int) -> None:
        assert i not in results, f"unit {i} reported twice"
        assert secs >= 0 and attempts >= 1
        results[i] = record_failure(units[i], error) if error is not None else value  # type: ignore[assignment]
        if seen is not None:
            seen.append(units[i].key)

    run_ray(square_unit, units, report, options=RayOptions(**kw), read_paths=reads, write_paths=writes)  # type: ignore[arg-type]
    assert sorted(results) == list(range(len(units)))
    return [results[i] for i in range(len(units))]


def _outputs(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(folder.glob("*.json"))}


# -- no Ray needed --------------------------------------------------------------------------------------


def test_worker_path_takes_paths_and_file_uris(tmp_path: Path) -> None:
    assert worker_path(tmp_path / "a") == tmp_path / "a"
    assert worker_path(f"file://{tmp_path}/b%20c") == tmp_path / "b c"
    assert worker_path("rel/x").is_absolute()


@pytest.mark.parametrize("uri", ["s3://bucket/sessions/S01", "gs://b/x", "hdfs://nn/x", "file://host/x"])
def test_worker_path_refuses_object_storage_clearly(uri: str) -> None:
    with pytest.raises(UnsupportedInputError, match=uri.split("/")[0]) as err:
        worker_path(uri)
    assert uri in str(err.value)


def test_loopback_addresses() -> None:
    assert is_loopback(None) and is_loopback("local") and is_loopback("127.0.0.1:6379")
    assert not is_loopback("10.0.0.5:6379") and not is_loopback("auto")


@pytest.mark.parametrize("kw", [{"cpus_per_task": 0}, {"memory_per_task_mb": -1}, {"max_retries": -1}])
def test_bad_options_are_refused(kw: dict) -> None:
    with pytest.raises(RayEngineError):
        RayOptions(**kw)


# -- a real Ray head --------------------------------------------------------------------------------------


def test_same_files_as_a_local_run_each_unit_once(ray_head: RayHead, tmp_path: Path) -> None:
    units = [Unit(str(tmp_path / "ray"), f"u{i}", i) for i in range(6)]
    seen: list[str] = []
    results = run_units(
        units, seen, address=ray_head.address, read_paths=[tmp_path], write_paths=[tmp_path / "ray"]
    )
    assert [r.key for r in results] == [u.key for u in units]  # in task order
    assert sorted(seen) == sorted(u.key for u in units) and len(seen) == len(units)
    assert all(r.status == "ok" for r in results)
    assert {r.pid for r in results}.isdisjoint({os.getpid()})  # ran in Ray workers, not here
    local = [Unit(str(tmp_path / "local"), u.key, u.value) for u in units]
    for u in local:
        square_unit(u)
    assert _outputs(tmp_path / "ray") == _outputs(tmp_path / "local")
    assert json.loads((tmp_path / "ray" / "u5.json").read_text())["square"] == 25


def test_cluster_listens_on_loopback_only(ray_head: RayHead) -> None:
    import ray

    from ciskit.ray_engine import ray_session

    with ray_session(ray_head.address) as info:
        nodes = [n for n in ray.nodes() if n["Alive"]]
    assert info.nodes == 1 and info.cpus == 2
    assert {n["NodeManagerAddress"] for n in nodes} == {"127.0.0.1"}


def test_killed_worker_is_retried_and_every_output_written_once(ray_head: RayHead, tmp_path: Path) -> None:
    out = tmp_path / "out"
    units = [Unit(str(out), f"u{i}", i, kill="once" if i == 2 else "") for i in range(4)]
    results = run_units(units, address=ray_head.address, max_retries=2)
    assert [r.status for r in results] == ["ok"] * 4
    assert (out / "u2.killed").is_file()  # the first attempt did die mid-write
    assert attempts(out, "u2") == 2 and all(attempts(out, f"u{i}") == 1 for i in (0, 1, 3))
    assert sorted(p.name for p in out.iterdir() if p.is_file()) == [
        "u0.json",
        "u1.json",
        "u2.json",
        "u2.killed",
        "u3.json",
    ]  # one output each, no half-written temporaries left
    assert json.loads(output_path(units[2]).read_text())["square"] == 4


def test_raised_errors_are_not_retried_lost_workers_are_until_spent(
    ray_head: RayHead, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    units = [
        Unit(str(out), "good", 3),
        Unit(str(out), "bad", 4, raise_error=True),
        Unit(str(out), "doomed", 5, kill="always"),
    ]
    results = run_units(units, address=ray_head.address, max_retries=1)
    good, bad, doomed = results
    assert good.status == "ok"
    assert bad.status == "failed" and "ValueError" in bad.message and "bad input" in bad.message
    assert attempts(out, "bad") == 1  # a deterministic error: no retry storm
    assert doomed.status == "failed" and "worker process died" in doomed.message
    assert "(2 attempts)" in doomed.message
    assert attempts(out, "doomed") == 2  # the first run and max_retries=1 retry
    assert (out / "bad.failed").is_file() and (out / "doomed.failed").is_file()


def test_nodes_that_cannot_see_inputs_or_fit_a_unit_fail_early(ray_head: RayHead, tmp_path: Path) -> None:
    units = [Unit(str(tmp_path), "x", 1)]
    with pytest.raises(RayEngineError, match="cannot see .*nowhere"):
        run_units(units, address=ray_head.address, read_paths=[tmp_path / "nowhere"])
    with pytest.raises(RayEngineError, match="no Ray node can run a unit asking for 1 CPU and 9e"):
        run_units(units, address=ray_head.address, memory_per_task_mb=9e9)
    with pytest.raises(RayEngineError, match="3 CPU"):
        run_units(units, address=ray_head.address, cpus_per_task=3)
    assert not output_path(units[0]).exists()


DRIVER = """
import sys
from ciskit.ray_engine import RayOptions, run_ray
from tests.engine.tasks import Unit, square_unit
units = [Unit(sys.argv[2], f"u{i}", i, sleep_s=3.0) for i in range(int(sys.argv[3]))]
run_ray(square_unit, units, lambda *a: None, options=RayOptions(address=sys.argv[1]))
"""


def test_rerun_after_the_driver_dies_finishes_every_unit_once(ray_head: RayHead, tmp_path: Path) -> None:
    out, n = tmp_path / "out", 6
    driver = subprocess.Popen(
        [sys.executable, "-c", DRIVER, ray_head.address, str(out), str(n)], cwd=REPO, env=ray_env()
    )
    deadline = time.monotonic() + 90
    while len(list(out.glob("*.json"))) < 2:
        assert driver.poll() is None and time.monotonic() < deadline, "driver ended before it was killed"
        time.sleep(0.05)
    driver.send_signal(signal.SIGKILL)
    driver.wait(10)
    first = set(_outputs(out))
    assert 2 <= len(first) < n
    time.sleep(5)  # longer than a unit: units still running for the dead driver would have finished
    assert set(_outputs(out)) == first  # Ray ended the dead driver's units with it
    # What a rerun does: plan the units whose output is missing, run only those.
    todo = [Unit(str(out), f"u{i}", i) for i in range(n) if f"u{i}.json" not in first]
    results = run_units(todo, address=ray_head.address)
    assert all(r.status == "ok" for r in results)
    assert sorted(_outputs(out)) == sorted(f"u{i}.json" for i in range(n))
    for i in range(n):
        assert json.loads((out / f"u{i}.json").read_text()) == {"key": f"u{i}", "value": i, "square": i * i}
    assert not list(out.glob(".*.tmp"))  # the dead driver's in-flight units left nothing visible
