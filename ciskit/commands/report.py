"""``ciskit report WORK_DIR --out DIR``: the validity report, one self-contained HTML file."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="validity report of a labelled work dir: self-contained HTML with figures",
        description="Valid share overall, per field, subject, reason and region (heatmap), example crops "
        "per reason, phone orientation, subject heights, protocol coverage, spot area against distance. "
        "One HTML file with embedded images; opens offline.",
    )
    p.add_argument("work_dir", type=Path, help="a work dir labelled by `ciskit label`")
    p.add_argument("--out", type=Path, required=True, help="folder for report.html")
    p.add_argument(
        "--protocol",
        default=None,
        help="protocol name or file (default: the one each take was ingested with)",
    )
    p.add_argument("--examples", type=int, default=6, help="example crops per reason (default 6)")
    p.set_defaults(handler=_report)


def _report(args: argparse.Namespace) -> int:
    from labeling import write_report
    from protocols import load_protocol

    proto = load_protocol(args.protocol) if args.protocol else None
    path = write_report(args.work_dir, args.out, protocol=proto, examples_per_reason=args.examples)
    print(f"wrote {path}")
    return 0
