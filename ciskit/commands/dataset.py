"""``ciskit dataset build|info|query|split|verify|erase``."""

from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

from ciskit.commands.engine_options import add_engine_options, engine_kwargs


def _region(text: str) -> tuple[int, int]:
    try:
        row, col = (int(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected ROW,COL like 4,4, found {text!r}") from exc
    return row, col


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset", help="the versioned Parquet dataset: build, query, split, verify, erase")
    dsub = p.add_subparsers(dest="dataset_command", required=True, metavar="ACTION")

    b = dsub.add_parser("build", help="build or update a dataset from a labelled work dir (incremental)")
    # str, not Path: Path("s3://b/w") would become "s3:/b/w" and slip past worker_path's check
    b.add_argument("work_dir", help="the work dir that `ciskit ingest` and `ciskit label` wrote")
    b.add_argument("--out", required=True, help="the dataset folder (created or updated)")
    b.add_argument("--protocol", default=None, help="protocol YAML, when the takes' protocol is not shipped")
    b.add_argument(
        "--workers",
        type=int,
        default=1,
        help="sessions built in parallel (processes; 0: in this process); with --engine ray see docs/scale-out.md",
    )
    b.add_argument("--rebuild", action="store_true", help="rewrite every session, changed or not")
    b.add_argument("--row-group-rows", type=int, default=None, help="rows per row group (default 1024)")
    b.add_argument("--progress", action="store_true", help="show a progress bar")
    add_engine_options(b, unit="session", memory_hint="one take's crops at a time; e.g. 1000")
    b.set_defaults(handler=_build)

    i = dsub.add_parser("info", help="summary of a dataset: protocol, counts, splits, path templates")
    i.add_argument("dataset", type=Path)
    i.set_defaults(handler=_info)

    q = dsub.add_parser("query", help="count (and export) the crops of a slice; prints the bytes it read")
    q.add_argument("dataset", type=Path)
    q.add_argument("--region", type=_region, default=None, help="ROW,COL, e.g. 4,4")
    q.add_argument("--yaw", type=float, default=None, help="head yaw in degrees")
    q.add_argument("--pitch", type=float, default=None, help="head pitch in degrees")
    q.add_argument("--position", action="append", default=None, help="t1.. or centre (repeatable)")
    q.add_argument("--kind", choices=("position", "pose"), default=None)
    q.add_argument("--subject", action="append", default=None, help="a pseudonym (repeatable)")
    q.add_argument("--field", action="append", default=None, help="a field name (repeatable)")
    v = q.add_mutually_exclusive_group()
    v.add_argument("--valid", dest="valid", action="store_const", const=True, default=None)
    v.add_argument("--invalid", dest="valid", action="store_const", const=False)
    q.add_argument("--export", type=Path, default=None, help="write the crops as JPEG files + index.csv here")
    q.set_defaults(handler=_query)

    s = dsub.add_parser("split", help="make and store a seeded, leakage-checked train/test split")
    s.add_argument("dataset", type=Path)
    s.add_argument("--scheme", choices=("protocol", "subject", "field"), required=True)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--name", default=None, help="split name (default from scheme and parameters)")
    s.add_argument(
        "--exclude-indistinguishable", action="store_true", help="drop the protocol's indistinguishable rows"
    )
    g = s.add_mutually_exclusive_group()
    g.add_argument("--test-subjects", type=int, default=None, help="subject scheme: how many subjects test")
    g.add_argument("--test-field", default=None, help="field scheme: the field left out for testing")
    s.set_defaults(handler=_split)

    c = dsub.add_parser(
        "verify", help="check schemas, counts, checksums, orphans and splits; exit 1 if unsound"
    )
    c.add_argument("dataset", type=Path)
    c.add_argument("--no-checksums", action="store_true", help="skip hashing every file")
    c.add_argument("--deep", action="store_true", help="also decode every JPEG")
    c.set_defaults(handler=_verify)

    e = dsub.add_parser("erase", help="remove every trace of one subject and log the erasure")
    e.add_argument("dataset", type=Path)
    e.add_argument("--subject", required=True, help="the subject's pseudonym")
    e.set_defaults(handler=_erase)


def _build(args: argparse.Namespace) -> int:
    from ciskit.engine import EngineError, run_tasks
    from ciskit.ray_engine import worker_path
    from dataset import build_dataset
    from dataset.layout import ROW_GROUP_ROWS

    try:  # workers open files by path: refuse s3:// and friends before anything is written
        work_dir, out = worker_path(args.work_dir), worker_path(args.out)
    except EngineError as exc:
        print(f"ciskit dataset build: error: {exc}", file=sys.stderr)
        return 2
    # The stage schedules nothing itself here: the engine runs its per-session function, this process
    # commits each session as it comes back.
    run = functools.partial(
        run_tasks,
        workers=args.workers,
        units=lambda outcome: outcome.rows,
        unit_name="rows",
        read_paths=[work_dir],
        write_paths=[out],
        **engine_kwargs(args),
    )
    try:
        rep = build_dataset(
            work_dir,
            out,
            protocol=args.protocol,
            rebuild=args.rebuild,
            row_group_rows=args.row_group_rows or ROW_GROUP_ROWS,
            progress=args.progress,
            run=run,
        )
    except EngineError as exc:  # no cluster, a node without the files: what was committed stays
        print(f"ciskit dataset build: error: {exc}; rerun to resume", file=sys.stderr)
        return 2
    c = rep.counts
    print(
        f"{rep.root}: built {len(rep.built)} session(s), kept {len(rep.skipped)} unchanged; "
        f"{rep.rows_written} crop rows written in {rep.seconds:.1f} s ({rep.rows_per_s:,.0f} rows/s)"
    )
    if c:
        print(
            f"dataset: {c['subjects']} subjects, {c['sessions']} sessions, {c['takes_included']}/{c['takes']} takes "
            f"included, {c['crops']} crops ({c['valid']} valid), {c['errors']} error rows, {c['bytes']:,} bytes"
        )
    for sid in rep.refused:
        print(f"refused {sid}: its subject was erased from this dataset (erase it from the work dir too)")
    for sid, why in rep.failed:
        print(f"failed {sid}: {why}")
    return 1 if rep.failed else 0


def _info(args: argparse.Namespace) -> int:
    from dataset import open_dataset

    ds = open_dataset(args.dataset)
    info = ds.info
    c = info["counts"]
    proto = info.get("protocol") or {}
    print(
        f"{ds.root}: {info['layout']} v{info['layout_version']}, written by ciskit {info['toolkit_version']}"
    )
    print(
        f"  protocol {proto.get('ref')} (sha256 {str(proto.get('sha256'))[:12]}), fields {sorted(proto.get('fields', {}))}"
    )
    print(
        f"  {c['subjects']} subjects, {c['sessions']} sessions, {c['takes_included']}/{c['takes']} takes included, "
        f"{c['crops']} crops ({c['valid']} valid, {c['images']} with an image), {c['errors']} error rows, "
        f"{c['bytes']:,} bytes"
    )
    for f, fc in c["by_field"].items():
        print(f"  field {f}: {fc['takes_included']} takes, {fc['crops']} crops, {fc['valid']} valid")
    for name, sp in info.get("splits", {}).items():
        tr, te = sp["counts"]["train"], sp["counts"]["test"]
        print(
            f"  split {name}: {sp['scheme']} seed {sp['seed']}; train {tr['takes']} takes / {tr['valid']} valid, "
            f"test {te['takes']} takes / {te['valid']} valid"
        )
    print(f"  row groups of ~{info['row_group_rows']} rows sorted by {', '.join(info['sort_order'])}")
    for name, tpl in info["path_templates"].items():
        print(f"  {name}: {tpl}")
    return 0


def _query(args: argparse.Namespace) -> int:
    from dataset import export_jpegs, query

    columns = None if args.export else ["take_uid", "subject", "valid"]
    res = query(
        args.dataset,
        region=args.region,
        yaw=args.yaw,
        pitch=args.pitch,
        position=args.position,
        kind=args.kind,
        subject=args.subject,
        field=args.field,
        valid=args.valid,
        columns=columns,
    )
    print(res.summary())
    if args.export:
        n = export_jpegs(res.table, args.export)
        print(f"exported {n} JPEG crops and index.csv to {args.export}")
    return 0


def _split(args: argparse.Namespace) -> int:
    from dataset import make_split

    rep = make_split(
        args.dataset,
        args.scheme,
        seed=args.seed,
        name=args.name,
        exclude_indistinguishable=args.exclude_indistinguishable,
        test_subjects=args.test_subjects,
        test_field=args.test_field,
    )
    print("\n".join(rep.lines()))
    return 0


def _verify(args: argparse.Namespace) -> int:
    from dataset import verify

    rep = verify(args.dataset, checksums=not args.no_checksums, deep=args.deep)
    print("\n".join(rep.lines()))
    return 0 if rep.ok else 1


def _erase(args: argparse.Namespace) -> int:
    from dataset import erase_subject

    rep = erase_subject(args.dataset, args.subject)
    print("\n".join(rep.lines()))
    return 0
