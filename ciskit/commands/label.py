"""``ciskit label WORK_DIR``: validity and labels for every crop ingest wrote, re-applied in seconds."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "label",
        help="validity (scores + reasons) and labels for every ingested crop",
        description="Write WORK_DIR/labels/<session>/<take>.parquet for every ingested ok take. Takes whose "
        "labels are current (same thresholds, same ingest output) are skipped; crops are never decoded.",
    )
    p.add_argument("work_dir", type=Path, help="the work dir `ciskit ingest` wrote")
    p.add_argument(
        "--protocol",
        default=None,
        help="protocol name or file (default: the one each take was ingested with)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a validity threshold, e.g. --set motion_blur_max=0.5 (repeatable)",
    )
    p.add_argument(
        "--calibrate",
        type=Path,
        default=None,
        metavar="HAND.csv",
        help="fit thresholds to hand labels (crop_id,verdict) first, print precision/recall, then label",
    )
    p.add_argument("--force", action="store_true", help="relabel every take, current or not")
    p.add_argument("--workers", type=int, default=1, help="label takes in this many processes (default 1)")
    p.add_argument("--progress", action="store_true", help="show a progress bar")
    p.set_defaults(handler=_label)


def _label(args: argparse.Namespace) -> int:
    from labeling import calibrate, label_work_dir, parse_overrides
    from labeling.store import labels_root
    from protocols import load_protocol, write_text_atomic

    proto = load_protocol(args.protocol) if args.protocol else None
    overrides = parse_overrides(args.overrides)
    if args.calibrate is not None:
        cal = calibrate(args.work_dir, args.calibrate, proto, overrides)
        print("\n".join(cal.lines()))
        overrides = {**overrides, **cal.overrides}
        out = labels_root(args.work_dir) / "_calibration.json"
        doc = {"hand_labels": str(args.calibrate), "overrides": overrides, "crops": cal.crops}
        write_text_atomic(out, json.dumps(doc, indent=2, sort_keys=True))
    summary = label_work_dir(
        args.work_dir, proto, overrides, force=args.force, progress=args.progress, workers=args.workers
    )
    print("\n".join(summary.lines()))
    return 1 if summary.failed else 0
