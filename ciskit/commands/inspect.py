"""``ciskit inspect TARGET [--out FILE.rrd | --serve | --spawn]``: look at it in the Rerun viewer."""

from __future__ import annotations

import argparse
import sys
import tempfile
import urllib.parse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the stages load only when the command runs, so `ciskit --help` stays quick
    from inspection import RecordingOptions, RecordSummary, Target


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "inspect",
        help="a session, a take, the dataset or a run's predictions in the Rerun viewer",
        description=(
            "TARGET is detected: a session folder (session.yaml), a work dir (ingest/), a dataset "
            "(meta/info.json) or a run folder (eval/predictions.parquet). Writes a recording with a default "
            "layout (--out), or serves it to the web viewer on 127.0.0.1 (--serve), or opens the viewer (--spawn)."
        ),
    )
    p.add_argument("target", type=Path, help="session folder, work dir, dataset folder or run folder")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--out", type=Path, help="write the recording here (.rrd; default ./<target>.rrd)")
    mode.add_argument(
        "--serve", action="store_true", help="serve it to the web viewer (127.0.0.1 unless --bind)"
    )
    mode.add_argument("--spawn", action="store_true", help="open it in the native viewer")
    p.add_argument(
        "--take",
        action="append",
        default=None,
        metavar="TAKE_ID",
        help="show this take in full (repeatable; default: the session's first take)",
    )
    p.add_argument("--all-takes", action="store_true", help="show every take of the session in full (large)")
    p.add_argument("--session", default=None, help="which session of a work dir (default: the first)")
    p.add_argument(
        "--work",
        type=Path,
        default=None,
        help="work dir with ingest and labels, for a session folder (phone poses, crops, validity)",
    )
    p.add_argument(
        "--sessions",
        type=Path,
        action="append",
        default=None,
        metavar="DIR",
        help="where a work dir's session folders are (for the selfie frames; repeatable)",
    )
    p.add_argument("--frame-step", type=int, default=None, help="log every Nth selfie frame (default 3)")
    p.add_argument(
        "--frame-width", type=int, default=None, help="width of logged selfie frames, px (default 960)"
    )
    p.add_argument(
        "--jpeg-quality", type=int, default=None, help="JPEG quality of logged frames (default 70)"
    )
    p.add_argument("--max-frames", type=int, default=None, help="stop each take after this many video frames")
    p.add_argument("--no-frames", action="store_true", help="leave the selfie frames out (crops only)")
    p.add_argument("--samples", type=int, default=4, help="dataset: sample mosaics per region and pose")
    p.add_argument(
        "--protocol", default=None, help="run: the protocol of the run's field (default: detected)"
    )
    p.add_argument("--bind", default=None, help="--serve: address to bind (default 127.0.0.1)")
    p.add_argument("--web-port", type=int, default=9090, help="--serve: web viewer port")
    p.add_argument("--grpc-port", type=int, default=9876, help="--serve: gRPC port")
    p.add_argument("--progress", action="store_true", help="show a progress bar while frames are encoded")
    p.add_argument(
        "--verify", action="store_true", help="check the written recording with `rerun rrd verify`"
    )
    p.set_defaults(handler=_inspect)


def _options(args: argparse.Namespace) -> RecordingOptions:
    from dataclasses import replace

    from inspection import RecordingOptions

    opts = RecordingOptions()
    changes = {
        k: v
        for k, v in (
            ("frame_step", args.frame_step),
            ("frame_width_px", args.frame_width),
            ("jpeg_quality", args.jpeg_quality),
            ("max_frames", args.max_frames),
        )
        if v is not None
    }
    if args.no_frames:
        changes["log_frames"] = False
    if args.progress:
        changes["progress"] = True
    return replace(opts, **changes)


def _write(args: argparse.Namespace, out: Path) -> RecordSummary:
    import inspection

    target = inspection.detect_target(args.target)
    if target.kind in ("session", "work"):
        take_ids = args.take
        if args.all_takes:
            take_ids = _all_take_ids(target, args)
        return inspection.record(
            target,
            out,
            take_ids=take_ids,
            session_id=args.session,
            work_dir=args.work,
            session_dirs=args.sessions,
            options=_options(args),
        )
    if target.kind == "dataset":
        return inspection.record_dataset(target.path, out, samples=args.samples)
    return inspection.record_run(target.path, out, protocol=args.protocol)


def _all_take_ids(target: Target, args: argparse.Namespace) -> list[str]:
    if target.kind == "session":
        from capture.session import load_session

        return [t.take_id for t in load_session(target.path).takes]
    from inspection.sources import take_rows

    rows = take_rows(target.path)
    sid = args.session or (rows[0]["session_id"] if rows else None)
    return [r["take_id"] for r in rows if r["session_id"] == sid]


def _inspect(args: argparse.Namespace) -> int:
    import inspection

    try:
        if args.serve or args.spawn:
            return _view(args)
        out = args.out or Path(f"{args.target.resolve().name}.rrd")
        summary = _write(args, out)
        if args.verify:
            inspection.verify_rrd(out)
        _report(summary)
        return 0
    except inspection.InspectionError as exc:
        print(f"ciskit inspect: error: {exc}", file=sys.stderr)
        return 2


def _report(summary: RecordSummary) -> None:
    size = summary.size_bytes / 1e6
    print(f"wrote {summary.path} ({size:.2f} MB): {summary.kind}")
    for tid in summary.takes[:20]:
        if tid in summary.frames:
            print(f"  {tid}: {summary.frames[tid]} selfie frames, {summary.crops.get(tid, 0)} eye crops")
    for note in summary.notes:
        print(f"  note: {note}")


def _view(args: argparse.Namespace) -> int:
    import inspection

    if args.spawn:
        # The detached viewer reads the file after this process is gone: keep it (the OS cleans /tmp).
        out = Path(tempfile.mkdtemp(prefix="ciskit-inspect-")) / f"{args.target.resolve().name}.rrd"
        _report(_write(args, out))
        inspection.spawn_viewer(out)
        return 0
    with tempfile.TemporaryDirectory(prefix="ciskit-inspect-") as tmp:
        out = Path(tmp) / f"{args.target.resolve().name}.rrd"
        summary = _write(args, out)
        _report(summary)
        bind = args.bind or inspection.DEFAULT_BIND
        proc = inspection.serve_rrd(out, bind=bind, web_port=args.web_port, grpc_port=args.grpc_port)
        host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
        grpc = urllib.parse.quote(f"rerun+http://{host}:{args.grpc_port}/proxy", safe="")
        print(f"serving on http://{host}:{args.web_port}/?url={grpc}  (Ctrl-C to stop)")
        try:
            return proc.wait()
        except KeyboardInterrupt:
            proc.terminate()
            proc.wait(timeout=10)
            return 0
