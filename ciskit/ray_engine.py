"""The Ray backend of the engine: schedule a pure per-unit function on a Ray cluster.

Ray only schedules; the function writes its own files (atomically, through ``protocols.atomic``) on a
filesystem every node sees, so a Ray run leaves the same files as a local run, and a rerun after any
crash resumes from them. Ray's Data writers are not used: they rename files and drop partition columns.

Two kinds of failure are kept apart:

- the function raises: a bug or a bad input, deterministic, so it is *not* retried; the unit is
  reported with the remote traceback as its error (ingest then records a failed take row and an
  errors row, as it does for the local pool);
- the worker or its node is lost (SIGKILL, the OOM killer, a node gone): Ray reruns the unit up to
  ``max_retries`` times, on any node; only when those are spent is the unit reported as failed.

``address`` picks the cluster: ``None`` or ``"local"`` starts a private Ray on this machine (bound to
127.0.0.1) and stops it afterwards; ``"auto"`` is the cluster started on this machine with ``ray start``;
``HOST:PORT`` is a head's GCS address. Ray is imported only when this backend is used.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
import secrets
import socket
import sys
import time
import urllib.parse
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from ciskit.engine import EngineError

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")

# Ray resolves 127.0.0.1 to the machine's outward address (and binds its servers there) unless this
# variable, meant for single-machine Ray on macOS and Windows, says 0. A loopback cluster sets it so
# nothing listens beyond 127.0.0.1; a real cluster must not, or the driver would be unreachable.
_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
_LOOPBACK_HOSTS = {"127.0.0.1", "localhost", "::1", "[::1]"}
_URI = re.compile(r"^([A-Za-z][A-Za-z0-9+.\-]*)://")
# Errors after which Ray has already spent the unit's retries on lost workers, nodes or memory.
_LOST_NAMES = (
    "WorkerCrashedError",
    "NodeDiedError",
    "OutOfMemoryError",
    "LocalRayletDiedError",
    "ObjectLostError",
    "OwnerDiedError",
    "TaskCancelledError",
)


class RayEngineError(EngineError):
    """The Ray backend cannot run: no cluster, a node that cannot see the files, resources nobody has."""


class UnsupportedInputError(RayEngineError):
    """An input or output named by a URI scheme that the workers cannot open (s3://, gs://, ...)."""


@dataclass(frozen=True)
class ClusterInfo:
    """What the driver found: the alive nodes and their logical resources."""

    address: str
    nodes: int
    cpus: float
    memory_mb: float
    started_here: bool  # a private local Ray this run started (and stops)


@dataclass(frozen=True)
class RayOptions:
    """How units are placed: Ray's logical resources per unit and the retries on lost workers."""

    address: str | None = None
    cpus_per_task: float = 1.0
    memory_per_task_mb: float | None = None
    max_retries: int = 3

    def __post_init__(self) -> None:
        if self.cpus_per_task <= 0:
            raise RayEngineError(f"cpus per task must be positive, found {self.cpus_per_task}")
        if self.memory_per_task_mb is not None and self.memory_per_task_mb <= 0:
            raise RayEngineError(f"memory per task must be positive MB, found {self.memory_per_task_mb}")
        if self.max_retries < 0:
            raise RayEngineError(f"max retries must be 0 or more, found {self.max_retries}")


def worker_path(spec: str | os.PathLike[str]) -> Path:
    """The absolute path a worker opens for ``spec``: a path (on a filesystem shared by all nodes at the
    same mount point) or a ``file://`` URI. Object-storage URIs raise :class:`UnsupportedInputError`.
    """
    text = os.fspath(spec)
    m = _URI.match(text)
    if m is None:
        return Path(text).expanduser().absolute()
    scheme = m.group(1).lower()
    if scheme == "file":
        parsed = urllib.parse.urlparse(text)
        if parsed.netloc not in ("", "localhost"):
            raise UnsupportedInputError(f"{text}: file:// URIs must name a local path (file:///...)")
        return Path(urllib.parse.unquote(parsed.path)).absolute()
    raise UnsupportedInputError(
        f"{text}: {scheme}:// inputs are not supported; ciskit's per-take code opens files by path. "
        f"Mount the bucket at the same path on every node (e.g. s3fs, gcsfuse, mountpoint-s3, blobfuse2) "
        f"and pass that path, or copy the sessions to a shared filesystem (NFS, Lustre, CephFS)"
    )


def is_loopback(address: str | None) -> bool:
    """True where the cluster lives on this machine's loopback (a private local Ray or 127.0.0.1:PORT)."""
    if address in (None, "local"):
        return True
    host = str(address).rsplit(":", 1)[0] if ":" in str(address).strip("[]") else str(address)
    return host in _LOOPBACK_HOSTS


def _import_ray(address: str | None) -> Any:
    if is_loopback(address):
        os.environ[_LOOPBACK_ENV] = "0"
        # Already imported (a test, a notebook): the flag is read when an address is resolved.
        consts: Any = sys.modules.get("ray._private.ray_constants")
        if consts is not None:
            consts.ENABLE_RAY_CLUSTER = False
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address in (None, "local") and "ray" not in sys.modules and "RAY_AUTH_MODE" not in os.environ:
        # A private Ray gets a token of its own, held in this process's environment (the Ray processes
        # it starts inherit it). Ray's default would write ~/.ray/auth_token, which silently turns on
        # token auth for every later `ray start` of this user. Ray reads the mode once, at import.
        os.environ["RAY_AUTH_MODE"] = "token"
        os.environ["RAY_AUTH_TOKEN"] = secrets.token_hex(32)
    try:
        import ray
    except ImportError as exc:
        raise RayEngineError(
            'the Ray engine needs Ray: pip install "ciskit[ray]" (ray[default]==2.60.0) on the driver and '
            "on every node"
        ) from exc
    return ray


@contextlib.contextmanager
def ray_session(address: str | None, *, num_cpus: int | None = None) -> Iterator[ClusterInfo]:
    """Connect to the cluster at ``address`` (or start a private local one) for the ``with`` block.

    An existing connection of this process (``ray.init`` done by the caller) is used as it is and left
    open. ``num_cpus`` sizes a private local Ray only.
    """
    ray = _import_ray(address)
    owned = not ray.is_initialized()
    started_here = owned and address in (None, "local")
    if owned:
        kwargs: dict[str, Any] = {
            "include_dashboard": False,
            "log_to_driver": False,  # worker logs stay in the session's logs folder on each node
            "logging_level": logging.WARNING,
            "ignore_reinit_error": False,
        }
        if started_here:
            kwargs.update(address="local", num_cpus=num_cpus or os.cpu_count() or 1)
        else:
            _check_reachable(str(address))
            kwargs.update(address=address)
        t0 = time.perf_counter()
        try:
            ray.init(**kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = "a local Ray" if started_here else f"the Ray cluster at {address}"
            raise RayEngineError(
                f"cannot start or reach {where}: {exc} (is `ray start --head` running there?)"
            ) from exc
        log.info(
            "ray: %s in %.1f s", "started locally" if started_here else "connected", time.perf_counter() - t0
        )
    try:
        yield _cluster_info(ray, address or "local", started_here)
    finally:
        if owned:
            ray.shutdown()


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail in seconds where nothing listens at HOST:PORT (ray.init would retry for minutes)."""
    if "://" in address or address == "auto":
        return  # Ray Client addresses and "auto" are resolved by Ray itself
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise RayEngineError(f"Ray address {address!r}: expected HOST:PORT (the head's GCS port), or 'auto'")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise RayEngineError(
            f"no Ray head answers at {address}: {exc} (start one with `ray start --head --port {port}`)"
        ) from exc


def _cluster_info(ray: Any, address: str, started_here: bool) -> ClusterInfo:
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    res = ray.cluster_resources()
    return ClusterInfo(
        address=address,
        nodes=len(nodes),
        cpus=float(res.get("CPU", 0.0)),
        memory_mb=float(res.get("memory", 0.0)) / 2**20,
        started_here=started_here,
    )


def _probe_node(paths: list[str], writable: list[str]) -> dict[str, Any]:
    """Runs on one node: can it see the inputs and write the outputs?"""
    missing = [p for p in paths if not os.path.exists(p)]
    unwritable = []
    for folder in writable:
        probe = Path(folder) / f".ciskit-probe-{socket.gethostname()}-{os.getpid()}"
        try:
            Path(folder).mkdir(parents=True, exist_ok=True)
            probe.write_bytes(b"")
            probe.unlink()
        except OSError:
            unwritable.append(folder)
    return {
        "host": socket.gethostname(),
        "ciskit": _ciskit_version(),
        "missing": missing,
        "unwritable": unwritable,
    }


def check_nodes(
    ray: Any, opts: RayOptions, *, read_paths: Sequence[str] = (), write_paths: Sequence[str] = ()
) -> None:
    """Fail early, naming the node and the path, where a node cannot see the inputs or write the outputs,
    or where no node has the resources one unit asks for (Ray would otherwise wait forever).
    """
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    nodes = [n for n in ray.nodes() if n.get("Alive")]
    need_mem = (opts.memory_per_task_mb or 0) * 2**20
    fits = [
        n
        for n in nodes
        if n["Resources"].get("CPU", 0) >= opts.cpus_per_task and n["Resources"].get("memory", 0) >= need_mem
    ]
    if not fits:
        have = ", ".join(
            f"{n['NodeManagerAddress']}: {n['Resources'].get('CPU', 0):g} CPU, "
            f"{n['Resources'].get('memory', 0) / 2**20:.0f} MB"
            for n in nodes
        )
        raise RayEngineError(
            f"no Ray node can run a unit asking for {opts.cpus_per_task:g} CPU and "
            f"{opts.memory_per_task_mb or 0:g} MB (nodes: {have or 'none'})"
        )
    if not read_paths and not write_paths:
        return
    probe = ray.remote(num_cpus=0, max_retries=0)(_probe_node)
    refs = {
        probe.options(
            scheduling_strategy=NodeAffinitySchedulingStrategy(node_id=n["NodeID"], soft=False)
        ).remote(list(read_paths), list(write_paths)): n
        for n in fits
    }
    ready, not_ready = ray.wait(list(refs), num_returns=len(refs), timeout=120)
    for ref in not_ready:
        log.warning("ray node %s did not answer the path check in 120 s", refs[ref]["NodeManagerAddress"])
    mine = _ciskit_version()
    for ref in ready:
        node, got = refs[ref], ray.get(ref)
        where = f"Ray node {node['NodeManagerAddress']} ({got['host']})"
        if got["missing"]:
            raise RayEngineError(
                f"{where} cannot see {', '.join(got['missing'])}: inputs must be on a filesystem every node "
                "mounts at the same path"
            )
        if got["unwritable"]:
            raise RayEngineError(f"{where} cannot write to {', '.join(got['unwritable'])}")
        if got["ciskit"] != mine:
            raise RayEngineError(f"{where} runs ciskit {got['ciskit']}, the driver {mine}: install the same")


def _ciskit_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ciskit")
    except PackageNotFoundError:
        return "not installed"


def _failure_kind(ray: Any, exc: BaseException) -> str:
    """'raised' for the function's own exception, 'lost' for a lost worker, node or object."""
    if isinstance(exc, ray.exceptions.RayTaskError):
        cause = getattr(exc, "cause", None)
        if cause is None or not any(type(cause).__name__ == n for n in _LOST_NAMES):
            return "raised"
    return "lost"


# report(index, value, error, seconds, attempts): the engine turns it into its TaskResult.
Report = Callable[[int, Any, "str | None", float, int], None]


def _timed_call(fn: Callable[[T], R], task: T) -> tuple[R, float]:
    """Runs in the worker: the unit, and how long it took there (queueing excluded)."""
    t0 = time.perf_counter()
    value = fn(task)
    return value, time.perf_counter() - t0


def run_ray(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    report: Report,
    *,
    workers: int | None = None,
    options: RayOptions | None = None,
    read_paths: Sequence[str | os.PathLike[str]] = (),
    write_paths: Sequence[str | os.PathLike[str]] = (),
) -> None:
    """Run ``fn(task)`` for every task on Ray and ``report`` each unit exactly once, as it finishes.

    ``fn`` must be pure and importable by the workers (a module-level function of an installed package).
    ``workers`` sizes a private local Ray (CPUs = workers x cpus per task) or, on a cluster, caps the
    units in flight (default: every slot the cluster has). A unit that raises is reported with the
    remote traceback as its error and not retried; a unit whose worker is lost ``max_retries + 1`` times
    is reported with an error saying so. ``read_paths`` and ``write_paths`` are checked on every node
    before the first unit is sent.
    """
    opts = options or RayOptions()
    tasks = list(tasks)
    reads = [str(worker_path(p)) for p in read_paths]
    writes = [str(worker_path(p)) for p in write_paths]
    if not tasks:
        return
    local_cpus = None
    if opts.address in (None, "local"):
        local_cpus = max(1, math.ceil((workers or os.cpu_count() or 1) * opts.cpus_per_task))
    with ray_session(opts.address, num_cpus=local_cpus) as info:
        import ray

        check_nodes(ray, opts, read_paths=reads, write_paths=writes)
        remote_opts: dict[str, Any] = {
            "num_cpus": opts.cpus_per_task,
            "max_retries": opts.max_retries,  # lost workers and nodes only
            "retry_exceptions": False,  # the unit's own exception is deterministic: no retry storm
        }
        if opts.memory_per_task_mb:
            remote_opts["memory"] = int(opts.memory_per_task_mb * 2**20)
        remote: Any = ray.remote(**remote_opts)(_timed_call)
        slots = max(1, int(info.cpus // opts.cpus_per_task))
        # Enough queued to keep every slot busy while results travel back, few enough that the driver
        # holds a bounded number of references for 46,000 takes.
        cap = min(workers, slots) if workers and not info.started_here else 2 * slots
        log.info(
            "ray at %s: %d node(s), %g CPU, %d slot(s) of %g CPU, up to %d unit(s) in flight",
            info.address,
            info.nodes,
            info.cpus,
            slots,
            opts.cpus_per_task,
            cap,
        )
        _drive(ray, lambda t: remote.remote(fn, t), tasks, cap, report, opts)


def _drive(
    ray: Any, submit: Callable[[Any], Any], tasks: list[Any], cap: int, report: Report, opts: RayOptions
) -> None:
    pending: dict[Any, tuple[int, float]] = {}
    reported: set[int] = set()
    next_i = 0
    try:
        while next_i < len(tasks) or pending:
            while next_i < len(tasks) and len(pending) < cap:
                pending[submit(tasks[next_i])] = (next_i, time.perf_counter())
                next_i += 1
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                i, t0 = pending.pop(ref)
                value, error, attempts = None, None, 1
                try:
                    value, secs = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    secs = time.perf_counter() - t0
                    if _failure_kind(ray, exc) == "lost":
                        attempts = opts.max_retries + 1
                        error = (
                            f"the worker process died while running this task ({attempts} attempts): "
                            f"{_first_line(exc)}"
                        )
                    else:
                        error = str(exc)  # the remote traceback, with the worker's pid and node ip
                    log.warning("unit %d failed: %s", i, error.splitlines()[0])
                if i in reported:  # one reference per unit makes this impossible; keep the promise loud
                    raise RayEngineError(f"unit {i} was reported twice")
                reported.add(i)
                report(i, value, error, secs, attempts)
    except BaseException:
        for ref in pending:  # an interrupted driver takes its units with it; a rerun redoes them
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        raise


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


__all__ = [
    "ClusterInfo",
    "RayEngineError",
    "RayOptions",
    "UnsupportedInputError",
    "check_nodes",
    "is_loopback",
    "ray_session",
    "run_ray",
    "worker_path",
]
