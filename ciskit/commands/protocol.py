"""``ciskit protocol plan|check|show``."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("protocol", help="capture protocols: plans and coverage checks")
    psub = p.add_subparsers(dest="protocol_command", required=True, metavar="ACTION")

    plan = psub.add_parser(
        "plan", help="the capture plan of one subject: a CSV of takes and an HTML checklist"
    )
    plan.add_argument("protocol", help="a shipped protocol name (paper, demo) or a protocol YAML file")
    plan.add_argument("--subject", required=True, help="the subject's pseudonym, e.g. S01")
    plan.add_argument("--field", default=None, help="only this field (default: every field)")
    plan.add_argument("--out", type=Path, required=True, help="folder for plan-<subject>.csv and .html")
    plan.set_defaults(handler=_plan)

    check = psub.add_parser("check", help="coverage of a session folder against its plan")
    check.add_argument("session", type=Path, help="a session folder")
    check.set_defaults(handler=_check)

    show = psub.add_parser("show", help="validate a protocol and summarise it")
    show.add_argument("protocol")
    show.set_defaults(handler=_show)


def _plan(args: argparse.Namespace) -> int:
    from capture.session import PSEUDONYM
    from protocols import load_protocol, plan_takes, write_plan

    if not PSEUDONYM.match(args.subject):
        print(f"ciskit protocol plan: error: --subject {args.subject!r} is not a pseudonym code like S01")
        return 2
    proto = load_protocol(args.protocol)
    csv_path, html_path = write_plan(proto, args.subject, args.out, args.field)
    takes = plan_takes(proto, args.field)
    by_kind: dict[str, int] = {}
    for t in takes:
        key = f"{t.field} {t.kind}"
        by_kind[key] = by_kind.get(key, 0) + 1
    print(
        f"{proto.ref}: {len(takes)} takes for {args.subject} ("
        + ", ".join(f"{k}: {v}" for k, v in sorted(by_kind.items()))
        + ")"
    )
    print(f"wrote {csv_path} and {html_path}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from capture.coverage import check_coverage

    report = check_coverage(args.session)
    print("\n".join(report.lines()))
    return 0 if report.complete else 1


def _show(args: argparse.Namespace) -> int:
    from protocols import load_protocol, plan_takes

    proto = load_protocol(args.protocol)
    print(f"{proto.ref} ({proto.source}, sha256 {proto.sha256[:12]})")
    print(
        f"  grid {proto.grid.rows}x{proto.grid.cols}; {len(proto.poses.all_poses())} poses; "
        f"positions {proto.positions.names()}"
    )
    t = proto.take
    print(f"  takes >= {t.min_duration_s:g} s at {t.fps:g} fps, {t.width}x{t.height}")
    for f in proto.fields.values():
        h = f.highlight
        print(
            f"  field {f.name}: {h.kind} {h.width_m * 100:.0f}x{h.height_m * 100:.0f} cm at {h.centre_height_m} m, "
            f"regions {f.region_side_m * 100:.0f} cm from z={f.grid_near_m} m; {len(plan_takes(proto, f.name))} takes"
        )
    return 0
