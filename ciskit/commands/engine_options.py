"""The scale-out options every engine-backed command shares (``--engine``, ``--address``, resources).

One place, so ``ciskit ingest`` and ``ciskit dataset build`` spell and mean them the same way; only the
unit's name differs (``--cpus-per-take`` vs ``--cpus-per-session``).
"""

from __future__ import annotations

import argparse
from typing import Any


def add_engine_options(
    p: argparse.ArgumentParser, *, unit: str, memory_hint: str, retries_default: int = 1
) -> None:
    """Add ``--engine``, ``--address``, ``--cpus-per-UNIT``, ``--memory-per-UNIT-mb``, ``--max-retries``."""
    p.add_argument(
        "--engine",
        choices=("local", "ray"),
        default="local",
        help="local: a process pool on this machine (default); ray: a Ray cluster (docs/scale-out.md)",
    )
    ray = p.add_argument_group("scale-out (--engine ray)")
    ray.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="Ray head HOST:PORT, or 'auto' for the one started on this machine (default: a private local Ray)",
    )
    ray.add_argument(
        f"--cpus-per-{unit}",
        dest="cpus_per_task",
        type=float,
        default=1.0,
        metavar="N",
        help=f"CPUs one {unit} reserves (default 1)",
    )
    ray.add_argument(
        f"--memory-per-{unit}-mb",
        dest="memory_per_task_mb",
        type=float,
        default=None,
        metavar="MB",
        help=f"memory one {unit} reserves ({memory_hint})",
    )
    p.add_argument(
        "--max-retries",
        type=int,
        default=retries_default,
        metavar="K",
        help=f"reruns of a {unit} whose worker process died (killed, out of memory, node lost); "
        f"default {retries_default}",
    )


def engine_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The ``ciskit.engine.run_tasks`` keywords the options above select."""
    return {
        "engine": args.engine,
        "address": args.address,
        "cpus_per_task": args.cpus_per_task,
        "memory_per_task_mb": args.memory_per_task_mb,
        "max_retries": args.max_retries,
    }
