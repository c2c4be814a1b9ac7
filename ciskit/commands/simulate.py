"""``ciskit simulate``: synthetic session folders with ground truth, and spot-size sweeps."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

_EXAMPLES = """examples:
  ciskit simulate demo --subjects 2 --seed 7 --out demo-output/sessions
  ciskit simulate paper --field S2 --kinds pose --max-takes 4 --codec hevc --rotation 90 --vfr --out sim
  ciskit simulate sweep demo D2 --out demo-output/sweep
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="synthetic capture sessions (videos, tag photos, calibration) with a ground-truth sidecar",
        description="Simulate subjects taking the protocol's selfie videos: writes OUT/<subject>-<field>/ "
        "session folders in the real layout and OUT/truth/<session>/ ground truth. "
        "'ciskit simulate sweep PROTOCOL FIELD --out DIR' instead writes a spot-size sweep.",
        epilog=_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("protocol", help="a shipped protocol name (paper, demo) or YAML file; or 'sweep'")
    p.add_argument("sweep_args", nargs="*", metavar="ARG", help="for 'sweep': PROTOCOL FIELD")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--subjects", type=int, default=1, help="number of subjects S01..SNN (default 1)")
    p.add_argument("--field", default=None, help="only this field (default: every field)")
    p.add_argument("--kinds", default="position,pose", help="take kinds, comma-separated (default both)")
    p.add_argument(
        "--max-takes", type=int, default=None, help="at most K takes per session, spread over the plan"
    )
    p.add_argument(
        "--takes",
        default=None,
        metavar="GLOB",
        help="only the planned takes whose id matches GLOB (fnmatch, e.g. '*-r4c4-t1-*')",
    )
    p.add_argument(
        "--codec", choices=("h264", "hevc"), default="h264", help="h264 (8-bit) or hevc (Main10, HLG)"
    )
    p.add_argument("--width", type=int, default=None, help="stored frame width (default: the protocol's)")
    p.add_argument("--height", type=int, default=None, help="stored frame height (default: the protocol's)")
    p.add_argument("--fps", type=float, default=None, help="frame rate (default: the protocol's)")
    p.add_argument(
        "--duration-s", type=float, default=None, help="take length (default: the protocol's minimum)"
    )
    p.add_argument(
        "--rotation",
        type=int,
        choices=(0, 90, -90, 180),
        default=0,
        help="display rotation metadata (portrait: 90)",
    )
    p.add_argument(
        "--mirrored",
        action="store_true",
        help="a display matrix that also flips the picture left to right (the stored pixels are mirrored)",
    )
    p.add_argument("--vfr", action="store_true", help="variable frame rate (jittered timestamps)")
    p.add_argument("--crf", type=int, default=None, help="encoder quality (default 23)")
    p.add_argument("--seed", type=int, default=0, help="random seed: same seed, same files")
    p.add_argument(
        "--blur-rate", type=float, default=0.2, help="injected motion blurs per second (default 0.2)"
    )
    p.add_argument("--blink-rate", type=float, default=0.3, help="injected blinks per second (default 0.3)")
    p.add_argument(
        "--occlusion-rate", type=float, default=0.1, help="injected spot occlusions per second (default 0.1)"
    )
    p.add_argument(
        "--face", type=Path, default=None, help="a frontal face photo (default: scikit-image's astronaut)"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=min(4, os.cpu_count() or 1),
        help="processes (default: CPU cores, at most 4)",
    )
    p.add_argument(
        "--calibration-views", type=int, default=14, help="ChArUco photos per session (default 14)"
    )
    p.add_argument("--progress", action="store_true", help="show a progress bar")
    p.set_defaults(handler=_simulate)


def _simulate(args: argparse.Namespace) -> int:
    from capture.simulate.face import FaceError
    from capture.simulate.geometry import GeometryError
    from capture.simulate.rig import SimulationError
    from capture.simulate.tagphoto import RenderError
    from capture.simulate.video import VideoSpecError

    try:
        if args.protocol == "sweep":
            return _sweep(args)
        if args.sweep_args:
            raise SimulationError(
                f"unexpected arguments {args.sweep_args}; only 'sweep' takes PROTOCOL FIELD"
            )
        return _study(args)
    except (SimulationError, FaceError, GeometryError, RenderError, VideoSpecError) as exc:
        print(f"ciskit simulate: error: {exc}", file=sys.stderr)
        return 2


def _study(args: argparse.Namespace) -> int:
    from capture.simulate.face import EventRates
    from capture.simulate.rig import default_video_spec, simulate_study
    from protocols import load_protocol

    proto = load_protocol(args.protocol)
    spec = default_video_spec(
        proto,
        codec=args.codec,
        width=args.width,
        height=args.height,
        fps=args.fps,
        duration_s=args.duration_s,
        rotation_deg=args.rotation,
        mirrored=args.mirrored or None,
        vfr=args.vfr,
        crf=args.crf,
    )
    rates = EventRates(args.blur_rate, args.blink_rate, args.occlusion_rate)
    result = simulate_study(
        proto,
        args.out,
        subjects=args.subjects,
        fields=[args.field] if args.field else None,
        kinds=[k.strip() for k in args.kinds.split(",") if k.strip()],
        max_takes=args.max_takes,
        take_glob=args.takes,
        video=spec,
        events=rates,
        seed=args.seed,
        face=args.face,
        workers=args.workers,
        progress=args.progress,
        calibration_views=args.calibration_views,
    )
    print(
        f"{proto.ref}: {len(result.sessions)} sessions, {result.takes_rendered} takes rendered, "
        f"{result.takes_resumed} resumed, in {result.seconds:.1f} s -> {result.out_dir}"
    )
    print(f"ground truth (read by no pipeline stage): {result.truth_dir}")
    for sid, tid, msg in result.failures:
        print(f"  FAILED {sid} {tid}: {msg}", file=sys.stderr)
    return 0 if result.ok else 1


def _sweep(args: argparse.Namespace) -> int:
    from capture.simulate.rig import SimulationError
    from capture.simulate.sweep import write_sweep
    from protocols import load_protocol

    if len(args.sweep_args) != 2:
        raise SimulationError("usage: ciskit simulate sweep PROTOCOL FIELD --out DIR")
    proto_name, field_name = args.sweep_args
    proto = load_protocol(proto_name)
    if field_name not in proto.fields:
        raise SimulationError(
            f"protocol {proto.ref} has no field {field_name!r}; fields are {sorted(proto.fields)}"
        )
    paths = write_sweep(proto, field_name, args.out, progress=args.progress)
    for name, path in paths.items():
        print(f"{name}: {path}")
    return 0
