"""The engine: schedules a pure per-task function over many tasks and reports results as they complete.

Only scheduling lives here; the stages provide the function (e.g. ``capture.ingest_take``), which writes
its own files atomically, so whichever engine runs it, and however often, the files are the same.

``engine="local"`` (the default) is a ``concurrent.futures`` process pool with the ``spawn`` start
method (no state leaks from the parent; libraries with threads, like MediaPipe, are safe), at most
``workers`` tasks in flight. An exception inside a task becomes a failed :class:`TaskResult`; a worker
that dies (killed, out of memory, a crash in native code) breaks the pool: the pool is rebuilt and the
tasks that were in flight are retried up to ``max_retries`` times before they count as failed. A worker
whose scheduler is gone (killed alone, not with its process group) ends within a second.
``workers=0`` runs tasks in this process (debugging). Other engines (``"ray"``) plug in behind the same
call; their options (``address``, ``cpus_per_task``, ``memory_per_task_mb``) are accepted now.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")

ENGINES = ("local", "ray")


class EngineError(RuntimeError):
    """The engine cannot run as asked (unknown engine, bad options)."""


@dataclass(frozen=True)
class TaskResult(Generic[T, R]):
    """One task's result: ``value`` when the function returned, ``error`` (a traceback) when it raised."""

    index: int
    task: T
    value: R | None
    error: str | None
    seconds: float
    attempts: int = 1

    @property
    def ok(self) -> bool:
        return self.error is None


def default_workers() -> int:
    """Half the cores (at least one): each worker's decoder already uses a few threads."""
    return max(1, (os.cpu_count() or 2) // 2)


# How often (s) a worker checks that the scheduler that started it is still there.
PARENT_POLL_S = 0.5


def _exit_with_parent(parent_pid: int) -> None:
    """Pool initializer: end this worker soon after the scheduler's process is gone.

    A worker of a ``spawn`` pool outlives its parent when only the parent is killed (``kill PID``, a batch
    system's SIGTERM, an OOM kill): it would sit idle holding its MediaPipe model (~500 MB), or finish
    the take it holds, beside the workers of the rerun. A take it leaves half done costs nothing, since
    shards are written atomically and the rerun does that take again.
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _call(fn: Callable[[T], R], task: T) -> tuple[R, float]:
    t0 = time.perf_counter()
    value = fn(task)
    return value, time.perf_counter() - t0


def run_tasks(
    fn: Callable[[T], R],
    tasks: Iterable[T],
    *,
    workers: int | None = None,
    on_result: Callable[[TaskResult[T, R]], None] | None = None,
    progress: bool = False,
    desc: str = "",
    units: Callable[[R], int] | None = None,
    unit_name: str = "frames",
    engine: str = "local",
    address: str | None = None,
    cpus_per_task: float = 1.0,
    memory_per_task_mb: int | None = None,
    max_retries: int = 1,
    read_paths: Sequence[str | os.PathLike[str]] = (),
    write_paths: Sequence[str | os.PathLike[str]] = (),
) -> list[TaskResult[T, R]]:
    """Run ``fn`` on every task; results in task order, reported to ``on_result`` as they complete.

    ``fn`` and the tasks must be picklable (a module-level function, frozen dataclasses). ``units`` counts
    work inside a result (e.g. frames of a take) for the progress bar's rate. ``read_paths`` and
    ``write_paths`` are what the workers must see and write: a cluster engine checks them on every node.
    """
    if engine not in ENGINES:
        raise EngineError(f"engine {engine!r} is not available; engines: {', '.join(ENGINES)}")
    if address is not None and engine == "local":
        raise EngineError("an address is for a cluster engine (ray); the local engine runs on this machine")
    todo = list(tasks)
    n_workers = default_workers() if workers is None else workers
    if n_workers < 0:
        raise EngineError(f"workers must be >= 0, got {n_workers}")
    results: list[TaskResult[T, R] | None] = [None] * len(todo)
    bar = _Progress(len(todo), desc, unit_name, units) if progress else None

    def report(res: TaskResult[T, R]) -> None:
        results[res.index] = res
        if bar is not None:
            bar.update(res)
        if on_result is not None:
            on_result(res)

    try:
        if engine == "ray":
            _run_ray(
                fn,
                todo,
                report,
                workers,
                address,
                cpus_per_task,
                memory_per_task_mb,
                max_retries,
                read_paths,
                write_paths,
            )
        elif n_workers == 0:
            for i, task in enumerate(todo):
                t0 = time.perf_counter()
                try:
                    value, secs = _call(fn, task)
                    report(TaskResult(i, task, value, None, secs))
                except Exception:
                    report(TaskResult(i, task, None, traceback.format_exc(), time.perf_counter() - t0))
        else:
            _run_pool(fn, todo, min(n_workers, max(1, len(todo))), max_retries, report)
    finally:
        if bar is not None:
            bar.close()
    return [r for r in results if r is not None]


def _run_ray(
    fn: Callable[[T], R],
    todo: list[T],
    report: Callable[[TaskResult[T, R]], None],
    workers: int | None,
    address: str | None,
    cpus_per_task: float,
    memory_per_task_mb: int | None,
    max_retries: int,
    read_paths: Sequence[str | os.PathLike[str]],
    write_paths: Sequence[str | os.PathLike[str]],
) -> None:
    """Hand the tasks to the Ray backend (ciskit.ray_engine), which reports each one exactly once."""
    try:
        from ciskit.ray_engine import RayOptions, run_ray
    except ImportError as exc:
        raise EngineError(f"the Ray engine is not available: {exc}") from exc
    opts = RayOptions(
        address=address,
        cpus_per_task=cpus_per_task,
        memory_per_task_mb=memory_per_task_mb,
        max_retries=max_retries,
    )

    def ray_report(i: int, value: Any, error: str | None, secs: float, attempts: int) -> None:
        report(TaskResult(i, todo[i], value, error, secs, attempts))

    run_ray(
        fn, todo, ray_report, workers=workers, options=opts, read_paths=read_paths, write_paths=write_paths
    )


def _run_pool(
    fn: Callable[[T], R],
    todo: list[T],
    n_workers: int,
    max_retries: int,
    report: Callable[[TaskResult[T, R]], None],
) -> None:
    ctx = multiprocessing.get_context("spawn")
    queue = list(range(len(todo)))[::-1]  # pop() takes the next task in order
    # Tasks that were in flight when a worker died: each is rerun alone, so the one that kills its worker
    # is the only one blamed for it; rerun beside the others, a task in flight with it would use up its
    # retries on someone else's deaths (16 workers: 15 takes failed for one crashing video). The price is
    # a few takes' time on one worker after each death.
    suspects: list[int] = []
    attempts = [0] * len(todo)
    started: dict[int, float] = {}
    while queue or suspects:
        batch, width = (suspects, 1) if suspects else (queue, n_workers)
        pool = ProcessPoolExecutor(
            max_workers=width, mp_context=ctx, initializer=_exit_with_parent, initargs=(os.getpid(),)
        )
        inflight: dict[Future[Any], int] = {}
        broken = False
        try:
            while batch or inflight:
                while batch and len(inflight) < width:
                    i = batch.pop()
                    try:
                        fut = pool.submit(_call, fn, todo[i])
                    except BrokenProcessPool:
                        # a worker died after the last wait() returned another task's result: i never
                        # started, so it goes back to its batch; the tasks in flight are the suspects
                        batch.append(i)
                        broken = True
                        break
                    attempts[i] += 1
                    started[i] = time.perf_counter()
                    inflight[fut] = i
                if broken:
                    break
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = inflight.pop(fut)
                    try:
                        value, secs = fut.result()
                        report(TaskResult(i, todo[i], value, None, secs, attempts[i]))
                    except BrokenProcessPool:
                        inflight[fut] = i  # handled below with the rest of the pool's tasks
                        broken = True
                    except Exception as exc:
                        tb = "".join(traceback.format_exception(exc))
                        report(
                            TaskResult(i, todo[i], None, tb, time.perf_counter() - started[i], attempts[i])
                        )
                if broken:
                    break
        finally:
            pool.shutdown(wait=not broken, cancel_futures=True)
        if broken:
            # The pool died with these tasks in flight: one of them probably killed it. Each is rerun
            # alone; a task gives up once it was in flight for more than max_retries deaths.
            for i in sorted(inflight.values(), reverse=True):  # pop() then takes them in order
                if attempts[i] > max_retries:
                    report(
                        TaskResult(
                            i,
                            todo[i],
                            None,
                            f"the worker process died while running this task ({attempts[i]} attempts)",
                            time.perf_counter() - started[i],
                            attempts[i],
                        )
                    )
                else:
                    suspects.append(i)
            log.warning(
                "a worker process died; rerunning %d task(s) alone, then %d more",
                len(suspects),
                len(queue),
            )


class _Progress:
    """tqdm bar counting tasks, with the rate of ``units`` (frames) per second as its postfix."""

    def __init__(self, total: int, desc: str, unit_name: str, units: Callable[[Any], int] | None):
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=desc or "tasks", unit="take", dynamic_ncols=True)
        self.units, self.unit_name = units, unit_name
        self.count = 0
        self.failed = 0
        self.t0 = time.perf_counter()

    def update(self, res: TaskResult[Any, Any]) -> None:
        if res.ok and self.units is not None and res.value is not None:
            self.count += int(self.units(res.value))
        if not res.ok or (res.value is not None and getattr(res.value, "ok", True) is False):
            self.failed += 1
        rate = self.count / max(time.perf_counter() - self.t0, 1e-9)
        post = {f"{self.unit_name}/s": f"{rate:.1f}"} if self.units is not None else {}
        if self.failed:
            post["failed"] = str(self.failed)
        self.bar.set_postfix(post, refresh=False)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()
