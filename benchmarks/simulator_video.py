"""Figures of the synthetic capture rig: cost of a take, and how well MediaPipe finds the simulated irises.

    nice .venv/bin/python benchmarks/simulator_video.py take --width 3840 --height 2160 --fps 60 --duration-s 15
    nice .venv/bin/python benchmarks/simulator_video.py iris --takes 6
    nice .venv/bin/python benchmarks/simulator_video.py demo

``take`` simulates one take of the demo protocol per codec (in a child process, so peak memory is the
take's own) and prints wall and CPU seconds, ms per frame, file size and peak RSS. ``iris`` simulates
takes spread over the demo plan at 1080p and prints MediaPipe FaceLandmarker's iris-centre error against
the ground truth, in % of the inter-ocular distance, over frames with open eyes and no motion blur.
``demo`` times what ``make demo`` runs (``ciskit simulate demo --subjects 2 --seed 7``).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _take(args: argparse.Namespace) -> None:
    for codec in args.codecs.split(","):
        code = (
            "import json, resource, sys, time\n"
            "from capture.simulate import EventRates, VideoSpec, simulate_study\n"
            f"spec = VideoSpec(codec={codec!r}, width={args.width}, height={args.height}, fps={args.fps}, "
            f"duration_s={args.duration_s})\n"
            "t0, c0 = time.perf_counter(), time.process_time()\n"
            f"r = simulate_study('demo', sys.argv[1], max_takes=1, video=spec, seed=1, calibration_views=1)\n"
            "print(json.dumps({'wall_s': time.perf_counter() - t0, 'cpu_s': time.process_time() - c0,\n"
            "    'rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 'ok': r.ok}))\n"
        )
        with tempfile.TemporaryDirectory() as tmp:
            out = (
                subprocess.run([sys.executable, "-c", code, tmp], capture_output=True, text=True, check=True)
                .stdout.strip()
                .splitlines()[-1]
            )
            res = json.loads(out)
            video = next(Path(tmp).glob("S01-D2/videos/*.mp4"))
            size_mb = video.stat().st_size / 1e6
        n = int(round(args.duration_s * args.fps))
        print(
            f"{codec} {args.width}x{args.height} {args.fps:g} fps {args.duration_s:g} s ({n} frames): "
            f"wall {res['wall_s']:.1f} s, cpu {res['cpu_s']:.1f} s ({1000 * res['cpu_s'] / n:.0f} ms/frame), "
            f"file {size_mb:.1f} MB, peak RSS {res['rss_mb']:.0f} MB, ok={res['ok']}"
        )


def _iris(args: argparse.Namespace) -> None:
    import av
    import pyarrow.parquet as pq

    from capture.simulate import EventRates, FaceLandmarks, VideoSpec, simulate_study
    from capture.simulate.face import IRIS_CENTRE

    spec = VideoSpec(width=args.width, height=args.height, fps=30, duration_s=args.duration_s)
    errors: dict[str, list[float]] = {"left": [], "right": []}
    missed = frames = 0
    with tempfile.TemporaryDirectory() as tmp, FaceLandmarks() as lm:
        simulate_study(
            "demo",
            tmp,
            max_takes=args.takes,
            video=spec,
            seed=args.seed,
            calibration_views=1,
            events=EventRates(0.3, 0.3, 0.1),
        )
        root = Path(tmp)
        truth = json.loads((root / "truth" / "S01-D2" / "truth.json").read_text())
        for take in truth["takes"]:
            df = pq.read_table(root / "truth" / "S01-D2" / f"{take['take_id']}.parquet").to_pandas()
            with av.open(str(root / "S01-D2" / take["video"]["file"])) as c:
                for i, f in enumerate(c.decode(video=0)):
                    frames += 1
                    pts = lm.detect(np.ascontiguousarray(f.to_ndarray(format="rgb24")))
                    if pts is None:
                        missed += 1
                        continue
                    for eye in ("left", "right"):
                        row = df[(df.frame_index == i) & (df.eye == eye)].iloc[0]
                        if row.openness < 0.95 or row.motion_blur:
                            continue
                        err = np.hypot(
                            pts[IRIS_CENTRE[eye], 0] - row.iris_x_px, pts[IRIS_CENTRE[eye], 1] - row.iris_y_px
                        )
                        errors[eye].append(100 * err / row.inter_ocular_px)
    both = np.array(errors["left"] + errors["right"])
    print(
        f"MediaPipe FaceLandmarker on {frames} simulated {args.width}x{args.height} frames "
        f"({args.takes} demo takes): face missed in {missed}"
    )
    for eye, e in (("left", np.array(errors["left"])), ("right", np.array(errors["right"])), ("both", both)):
        print(
            f"  iris-centre error {eye:5s}: median {np.median(e):.2f} %, p95 {np.percentile(e, 95):.2f} %, "
            f"max {e.max():.2f} % of the inter-ocular distance (n={len(e)})"
        )


def _demo(args: argparse.Namespace) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run(
            [
                sys.executable,
                "-m",
                "ciskit.cli",
                "simulate",
                "demo",
                "--subjects",
                "2",
                "--seed",
                "7",
                "--out",
                f"{tmp}/sessions",
            ],
            check=True,
            capture_output=True,
        )
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        check = subprocess.run(
            [sys.executable, "-m", "ciskit.cli", "protocol", "check", f"{tmp}/sessions/S01-D2"],
            capture_output=True,
            text=True,
        )
        size = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file()) / 1e6
    print(
        f"ciskit simulate demo --subjects 2 --seed 7: wall {wall:.0f} s, cpu {cpu:.0f} s, {size:.0f} MB written; "
        f"protocol check: {check.stdout.strip().splitlines()[-1].strip()}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    t = sub.add_parser("take")
    t.add_argument("--codecs", default="h264,hevc")
    t.add_argument("--width", type=int, default=3840)
    t.add_argument("--height", type=int, default=2160)
    t.add_argument("--fps", type=float, default=60)
    t.add_argument("--duration-s", type=float, default=15)
    t.set_defaults(fn=_take)
    i = sub.add_parser("iris")
    i.add_argument("--takes", type=int, default=6)
    i.add_argument("--width", type=int, default=1920)
    i.add_argument("--height", type=int, default=1080)
    i.add_argument("--duration-s", type=float, default=1.0)
    i.add_argument("--seed", type=int, default=3)
    i.set_defaults(fn=_iris)
    d = sub.add_parser("demo")
    d.set_defaults(fn=_demo)
    args = ap.parse_args()
    args.fn(args)


if __name__ == "__main__":
    main()
