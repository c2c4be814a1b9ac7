"""The ``ciskit`` command: a thin shell over the stages' library functions.

Each subcommand lives in ``ciskit/commands/<name>.py`` with ``register(subparsers)``; the handler it sets
returns an exit status. Library errors are turned into one-line messages here and nowhere else.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import sys
from collections.abc import Sequence

# Order is the order of the pipeline, which is also the order of `ciskit --help`.
COMMAND_MODULES = [
    "protocol",
    "simulate",
    "calibrate",
    "ingest",
    "label",
    "report",
    "dataset",
    "train",  # train and evaluate
    "inspect",
]

log = logging.getLogger("ciskit")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ciskit", description="Corneal-imaging selfie toolkit.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"ciskit.commands.{name}").register(sub)
    return parser


def known_errors() -> tuple[type[BaseException], ...]:
    """Named library errors that become a message and exit status 2 instead of a traceback."""
    from capture.session import SessionError
    from protocols import ProtocolError

    errors: list[type[BaseException]] = [ProtocolError, SessionError, FileNotFoundError]
    for mod, name in (
        ("capture", "CaptureError"),
        ("labeling", "LabelingError"),
        ("dataset", "DatasetError"),
        ("training", "TrainingError"),
    ):
        with contextlib.suppress(ImportError, AttributeError):
            errors.append(getattr(importlib.import_module(mod), name))
    return tuple(errors)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.handler(args) or 0)
    except known_errors() as exc:
        print(f"ciskit {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ciskit {args.command}: interrupted; finished work is kept, rerun to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
