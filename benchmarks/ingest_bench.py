"""Ingest throughput against ffmpeg's own decoder, on simulated 4K/60 takes (H.264 and HEVC Main10).

For each codec: the simulator renders one take (``ciskit simulate paper``, field S2, 4K/60, 15 s: the
protocol's length, with the blinks, occlusions and blurs a real take has; each blink frame costs a face
detection); then, in the same run and on the same cores, alternately

* ``ffmpeg -benchmark -i TAKE -f null -`` (default threads): frames / its own rtime;
* ingest of that take in a fresh process (the pure per-take function; ``capture.ingest_take``, in
  ``--segments`` segments at once, default 1, with the decoder threads ``ciskit ingest`` gives a lone
  take; ``--interpolate-blinks`` as ``ciskit ingest --interpolate-blinks``):
  frames per second of the frame loop (decode, eyes, crops, measurements), of the whole take (with hashing,
  probe, the 12 MP AprilTag photo and writing), and the peak RSS, with the RSS after the first tenth of the
  frames to show memory does not grow with the take.

It prints each run and the medians, and the ratio ingest loop fps / ffmpeg fps (target >= 0.9): per run,
against the mean of the ffmpeg runs just before and just after it, and the median of those. Then, with
``--pool K`` (default: the workers ``ciskit ingest`` runs a study with here, ``capture.ingest_pool``;
skipped where that is one), the same for K copies of the take ingested at once, each in its own
process with ``--pool-threads`` decoder threads (default: the study's), as ``ciskit ingest`` runs a
study: all their frames over the time from the first frame loop's start to the
last one's end. With ``--decode-only`` (default on), each codec also times PyAV's decode of the take
through ingest's own reader (``capture.decode.iter_frames``, the same threads and prefetch) with no work
on the frames, between ffmpeg runs as well: the ceiling the ingest ratio can reach on these cores; and
with ``--stages`` (default on) it prints, from one more run, each stage's CPU a frame (measurements,
JPEG, crop cutting, the eye locator and its limbus fits, MediaPipe). Run it
niced on a quiet machine; it needs a system ffmpeg (``apt-get install ffmpeg``)
and says so if missing.

    nice python benchmarks/ingest_bench.py --out bench-output/ingest [--duration-s 15] [--crf 18] [--repeats 2]
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path
from typing import TypeVar

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from capture.ingest import IngestOptions, ingest_pool  # noqa: E402

T = TypeVar("T")

# What every child script below starts with: the repository on the path (argv[1]) and the process's CPU
# clock (user + system, all threads).
CHILD_HEAD = r"""
import json, resource, sys, time
sys.path.insert(0, sys.argv[1])
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
"""

# Runs in a fresh interpreter so its peak RSS is the take's alone (imports included, ~65 MB of it).
CHILD = (
    CHILD_HEAD
    + r"""
import capture.crops as crops
from capture import IngestOptions, ingest_take, plan_ingest
session, work, chosen, threads = sys.argv[2], sys.argv[3], json.loads(sys.argv[4]), int(sys.argv[5])
opts = IngestOptions(strict=False, decode_threads=threads, **chosen)
(job,) = plan_ingest([session], work, strict=False, options=opts).jobs
for slot in range(opts.segments):  # model loading is a once-per-worker cost, not a per-take one
    crops.shared_locator(None, slot)
if len(sys.argv) > 7:  # concurrent runs start their frame loops together: wait for the others to load
    from pathlib import Path as _P
    barrier, peers = _P(sys.argv[6]), int(sys.argv[7])
    (barrier / _P(work).name).touch()
    while len(list(barrier.iterdir())) < peers:
        time.sleep(0.01)
marks = {}
real_iter = crops.iter_frames
def counting_iter(*a, **k):
    t0 = None
    for i, f in enumerate(real_iter(*a, **k)):
        if t0 is None:
            t0 = marks["loop_start"] = time.perf_counter()
            marks["cpu_start"] = cpu()
            marks["loop_start_epoch"] = time.time()
        if i == 60:
            marks["rss_60_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        yield f
    marks["loop_end"] = time.perf_counter()
    marks["cpu_end"] = cpu()
    marks["loop_end_epoch"] = time.time()
crops.iter_frames = counting_iter
t0 = time.perf_counter()
out = ingest_take(job)
t1 = time.perf_counter()
import pyarrow.parquet as pq
from pathlib import Path
shard = next(Path(work).glob("ingest/crops/*/*.parquet"))
found = pq.read_table(shard, columns=["face_found", "tracked", "crop_jpeg"])
with_crop = sum(1 for c in found.column("crop_jpeg").to_pylist() if c is not None)
detected = sum(1 for t in found.column("tracked").to_pylist() if not t) // 2  # two rows a frame
print(json.dumps({
    "status": out.status, "frames": out.frames, "reason": out.reason, "take_s": t1 - t0,
    "crop_share": with_crop / max(1, 2 * out.frames), "detected_share": detected / max(1, out.frames),
    "loop_s": marks["loop_end"] - marks["loop_start"], "loop_cpu_s": marks["cpu_end"] - marks["cpu_start"],
    "loop_start_epoch": marks["loop_start_epoch"], "loop_end_epoch": marks["loop_end_epoch"],
    "rss_60_mb": marks.get("rss_60_mb"), "rss_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
}))
"""
)


# Ingest's reader with nothing done to the frames: what decoding alone costs in-process (fresh interpreter,
# as CHILD).
DECODE_CHILD = (
    CHILD_HEAD
    + r"""
from capture.crops import DECODE_PREFETCH
from capture.decode import iter_frames
frames, t0, c0 = 0, None, None
for frame in iter_frames(sys.argv[2], threads=0, prefetch=DECODE_PREFETCH):
    if t0 is None:
        t0, c0 = time.perf_counter(), cpu()
    frames += 1
print(json.dumps({"frames": frames, "loop_s": time.perf_counter() - t0, "loop_cpu_s": cpu() - c0}))
"""
)


# Where ingest's CPU goes, stage by stage: capture.crops.crop_video on the take with its stages wrapped in
# per-thread CPU clocks (time.thread_time: the stage's own thread only, so the decoder's threads and
# MediaPipe's are not in it; MediaPipe's inference is counted as the main thread's wall time while it
# waits in FaceLocator.detect). The wrappers change no result; they add ~1 us a call.
STAGES_CHILD = (
    CHILD_HEAD
    + r"""
import collections
import capture.crops as crops
import capture.eyes as eyes
cpu_s = collections.defaultdict(float)
def timed(clock, name, fn):
    def wrapper(*a, **k):
        t = clock()
        try:
            return fn(*a, **k)
        finally:
            cpu_s[name] += clock() - t
    return wrapper
on_cpu, wall = time.thread_time, time.perf_counter
crops.measure_crop = timed(on_cpu, "measure_crop (2 crops)", crops.measure_crop)
crops.encode_crop = timed(on_cpu, "JPEG (2 crops)", crops.encode_crop)
crops.cut_crop = timed(on_cpu, "cut_crop (2 crops)", crops.cut_crop)
eyes.fit_limbus_once = timed(on_cpu, "limbus fit passes", eyes.fit_limbus_once)
eyes.EyeFinder.locate = timed(on_cpu, "eye locator, main thread (fits included)", eyes.EyeFinder.locate)
eyes.FaceLocator.detect = timed(wall, "MediaPipe + BlazeFace (wall, main thread waits)", eyes.FaceLocator.detect)
crops.shared_locator(None)
t0, c0 = time.perf_counter(), cpu()
chosen = json.loads(sys.argv[3])
rows = crops.crop_video(
    sys.argv[2], "take", "session", every_n=chosen["every_n"], interpolate_blinks=chosen["interpolate_blinks"]
)
wall, cpu_total = time.perf_counter() - t0, cpu() - c0
print(json.dumps({"frames": rows.frames, "wall_s": wall, "cpu_s": cpu_total, "stages_s": cpu_s,
                  "detections": rows.finder_stats.detections, "interpolated": rows.finder_stats.interpolated}))
"""
)


# A take whose face the selfie camera sees from ~10 degrees, as in most of a study: in the grid's corner
# column the simulator's flat face is seen from ~45 degrees and the locator finds no face at all, which
# would time decoding alone (docs/ingest.md, eye centres)
BENCH_TAKE = "S2-r5c4-t1-y+00-p+00"


def simulate(out: Path, codec: str, duration_s: float, crf: int) -> Path:
    """Render one 4K/60 take of field S2 with the simulator; returns its session folder."""
    if not out.is_dir() or not any(out.glob("*/videos/*.mp4")):
        cmd = [
            sys.executable, "-m", "ciskit.cli", "simulate", "paper", "--field", "S2", "--kinds", "position",
            "--subjects", "1", "--takes", BENCH_TAKE, "--seed", "11", "--duration-s", str(duration_s),
            "--codec", codec, "--crf", str(crf), "--out", str(out),
        ]  # fmt: skip
        print(f"simulating a {duration_s:g} s 4K/60 {codec} take (crf {crf}) ...", flush=True)
        subprocess.run(cmd, cwd=REPO, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return next(p for p in out.iterdir() if (p / "session.yaml").is_file())


def transcode_hevc(h264_session: Path, out: Path, bitrate: str) -> Path:
    """A copy of the simulated H.264 session whose video is re-encoded to HEVC Main10, HLG-tagged, at a
    phone-like bitrate (the simulator's own HEVC at a given CRF comes out far below a phone's)."""
    if out.is_dir() and any(out.glob("videos/*.mp4")):
        return out
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(h264_session, out)
    for video in (out / "videos").glob("*.mp4"):
        tmp = video.with_name(".hevc.mp4")
        cmd = [
            "ffmpeg", "-v", "error", "-y", "-i", str(video), "-c:v", "libx265", "-preset", "ultrafast",
            "-b:v", bitrate, "-pix_fmt", "yuv420p10le", "-x265-params",
            "log-level=error:colorprim=bt2020:transfer=arib-std-b67:colormatrix=bt2020nc:range=limited",
            "-color_primaries", "bt2020", "-color_trc", "arib-std-b67", "-colorspace", "bt2020nc", str(tmp),
        ]  # fmt: skip
        print(f"transcoding {video.name} to HEVC Main10 HLG at {bitrate} ...", flush=True)
        subprocess.run(cmd, check=True)
        tmp.replace(video)
    return out


def ffmpeg_fps(video: Path, frames: int) -> tuple[float, float]:
    """(fps from ffmpeg's own rtime, CPU ms per frame from its utime + stime)."""
    res = subprocess.run(
        ["ffmpeg", "-hide_banner", "-nostdin", "-benchmark", "-i", str(video), "-f", "null", "-"],
        capture_output=True,
        text=True,
        check=True,
    )
    m = re.search(r"utime=([0-9.]+)s stime=([0-9.]+)s rtime=([0-9.]+)s", res.stderr)
    if not m:
        raise RuntimeError(f"ffmpeg printed no benchmark line:\n{res.stderr[-2000:]}")
    return frames / float(m.group(3)), 1000 * (float(m.group(1)) + float(m.group(2))) / frames


def between_ffmpeg_runs(
    video: Path, frames: int, repeats: int, run: Callable[[], T]
) -> Iterator[tuple[T, float, float]]:
    """``run()`` ``repeats`` times, each between two ffmpeg runs: (its result, the mean of those two runs'
    fps and CPU ms per frame). On a shared machine the load drifts within seconds, and a run compared with
    a reference taken earlier or later moves the ratio by +-30 %."""
    before = ffmpeg_fps(video, frames)
    for _ in range(repeats):
        result = run()
        after = ffmpeg_fps(video, frames)
        yield result, (before[0] + after[0]) / 2, (before[1] + after[1]) / 2
        before = after


def child_result(what: str, returncode: int, stdout: str, stderr: str) -> dict:
    """The JSON line a child script printed last; raises, with the tail of its stderr, if it failed."""
    lines = [ln for ln in stdout.splitlines() if ln.startswith("{")]
    if returncode or not lines:
        raise RuntimeError(f"{what} failed ({returncode}):\n{stderr[-3000:]}")
    return json.loads(lines[-1])


def run_child(what: str, script: str, *args: object) -> dict:
    """``script`` in a fresh interpreter with the repository and ``args`` as its arguments: its result."""
    res = subprocess.run(
        [sys.executable, "-c", script, str(REPO), *map(str, args)], capture_output=True, text=True
    )
    return child_result(what, res.returncode, res.stdout, res.stderr)


def decode_once(video: Path) -> dict:
    """Ingest's reader over ``video`` in a fresh process, nothing done to the frames."""
    return run_child(f"decoding {video}", DECODE_CHILD, video)


def decode_ceiling(video: Path, frames: int, repeats: int, codec: str) -> tuple:
    """PyAV's decode alone against ffmpeg's: the ratio ingest would reach if its own work were free."""
    ff, loop, ratios, ff_cpu, cpu = [], [], [], [], []
    for i, (r, f, f_cpu) in enumerate(
        between_ffmpeg_runs(video, frames, repeats, partial(decode_once, video))
    ):
        ff.append(f)
        ff_cpu.append(f_cpu)
        loop.append(r["frames"] / r["loop_s"])
        cpu.append(1000 * r["loop_cpu_s"] / r["frames"])
        ratios.append(loop[-1] / f)
        print(
            f"  decode only, run {i + 1}: ffmpeg {f:6.1f} fps | ingest's reader, no work {loop[-1]:6.1f} fps | "
            f"ratio {ratios[-1]:.3f} | CPU per frame: ffmpeg {f_cpu:.1f} ms, reader {cpu[-1]:.1f} ms",
            flush=True,
        )
    med = statistics.median
    return (
        f"{codec} decode",
        med(ff),
        med(loop),
        float("nan"),
        med(ratios),
        med(ff_cpu) / med(cpu),
        float("nan"),
    )


def stage_profile(video: Path, options: dict) -> None:
    """Print where one ingest of ``video`` spends its CPU, per frame (:data:`STAGES_CHILD`); ``options``:
    IngestOptions fields (every_n, interpolate_blinks; segments is not used here)."""
    r = run_child(f"stage profile of {video}", STAGES_CHILD, video, json.dumps(options))
    n = r["frames"]
    print(
        f"  stages, ms of CPU a frame ({n} frames, {r['detections']} detections, {r['interpolated']} blink "
        f"frames interpolated; process "
        f"{1000 * r['cpu_s'] / n:.1f} ms CPU, {1000 * r['wall_s'] / n:.1f} ms wall a frame):"
    )
    for name, sec in sorted(r["stages_s"].items(), key=lambda kv: -kv[1]):
        print(f"    {name:48s} {1000 * sec / n:6.2f}")


def ingest_once(session: Path, work: Path, options: dict) -> dict:
    """One take alone, with the decoder threads ``ciskit ingest`` gives a lone take (capture.ingest_pool)."""
    (out,) = ingest_concurrently(session, [work], options, ingest_pool(1, segments=options["segments"])[1])
    return out


def ingest_concurrently(session: Path, works: list[Path], options: dict, threads: int) -> list[dict]:
    """Ingest the take once per work dir, all at the same time, each in a fresh process (as the pool's
    workers do); ``options``: IngestOptions fields (every_n, segments, interpolate_blinks); ``threads`` is
    each decoder's thread count (0: FFmpeg's AUTO)."""
    for work in works:
        shutil.rmtree(work, ignore_errors=True)
    barrier = works[0].parent / ".barrier"
    shutil.rmtree(barrier, ignore_errors=True)
    barrier.mkdir(parents=True)
    sync = [str(barrier), str(len(works))] if len(works) > 1 else []
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-c",
                CHILD,
                str(REPO),
                str(session),
                str(work),
                json.dumps(options),
                str(threads),
            ]
            + sync,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for work in works
    ]
    outs = []
    for proc in procs:
        stdout, stderr = proc.communicate()
        out = child_result("ingest", proc.returncode, stdout, stderr)
        if out["status"] != "ok":
            raise RuntimeError(f"ingest of {session} failed: {out}")
        outs.append(out)
    shutil.rmtree(barrier, ignore_errors=True)
    return outs


def probe(video: Path) -> tuple[int, float, str]:
    from capture.probe import probe_video

    p = probe_video(video)
    mbps = video.stat().st_size * 8 / p.duration_s / 1e6
    return p.frame_count, mbps, f"{p.codec} {p.profile} {p.pix_fmt} {p.width}x{p.height} {p.fps:.0f} fps"


def ingest_options(args: argparse.Namespace) -> dict:
    """The IngestOptions fields the bench's ingests take from its arguments (the rest as ciskit ingest's)."""
    return {"every_n": args.every_n, "segments": args.segments, "interpolate_blinks": args.interpolate_blinks}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=REPO / "bench-output" / "ingest")
    # the protocol's take length: a take this long has the simulator's blinks, occlusions and blurs at their
    # real rates, and every blink frame is a face detection (capture.eyes); a 3 s take has none of them
    ap.add_argument("--duration-s", type=float, default=15.0)
    ap.add_argument("--crf", type=int, default=18, help="simulator encoder quality (18: ~phone bitrates)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--every-n", type=int, default=30)
    ap.add_argument("--codecs", default="h264,hevc")
    ap.add_argument(
        "--long-hevc-s",
        type=float,
        default=15.0,
        help="peak RSS of a take this long, the HEVC take repeated (0 or no longer than --duration-s: skip)",
    )
    ap.add_argument(
        "--hevc-bitrate",
        default="50M",
        help="also measure the H.264 take re-encoded to HEVC Main10 HLG at this bitrate ('' to skip)",
    )
    ap.add_argument(
        "--decode-only",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also time ingest's reader with no work on the frames: the ratio's ceiling on these cores",
    )
    ap.add_argument(
        "--stages",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also print where ingest's CPU goes, stage by stage, on one more run of the take",
    )
    ap.add_argument(
        "--pool",
        type=int,
        default=None,
        help="also ingest this many copies of the take at once, as ciskit ingest's pool does (default: its "
        "workers for a study on these cores with --segments; 0/1: skip)",
    )
    ap.add_argument(
        "--segments",
        type=int,
        default=IngestOptions().segments,
        help="segments each take is decoded in at once (IngestOptions.segments, default 1: one decoder a "
        "take; 2: a lone take on two threads, as ciskit ingest --segments 2)",
    )
    ap.add_argument(
        "--pool-threads",
        type=int,
        default=None,
        help="decoder threads of each pooled ingest (default: the study's; 0: FFmpeg's AUTO)",
    )
    ap.add_argument(
        "--interpolate-blinks",
        action=argparse.BooleanOptionalAction,
        default=IngestOptions().interpolate_blinks,
        help="every other frame of a blink interpolated, not detected (IngestOptions.interpolate_blinks)",
    )
    args = ap.parse_args()
    options = ingest_options(args)
    # how ``ciskit ingest`` runs a study here with these segments: workers, and decoder threads each
    study_workers, study_threads = ingest_pool(1 << 20, segments=args.segments)
    args.pool = study_workers if args.pool is None else args.pool
    args.pool_threads = study_threads if args.pool_threads is None else args.pool_threads
    if shutil.which("ffmpeg") is None:
        print(
            "ingest_bench: ffmpeg is not installed; it is the null-decode reference.\n"
            "  Debian/Ubuntu: apt-get update && apt-get install -y ffmpeg",
            file=sys.stderr,
        )
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    summary = []
    codecs = [c for c in args.codecs.split(",") if c] + (
        [f"hevc@{args.hevc_bitrate}"] if args.hevc_bitrate else []
    )
    for codec in codecs:
        if codec.startswith("hevc@"):
            base = simulate(args.out / "sim-h264", "h264", args.duration_s, args.crf)
            session = transcode_hevc(
                base, args.out / f"sim-{codec.replace('@', '-')}" / base.name, args.hevc_bitrate
            )
        else:
            session = simulate(args.out / f"sim-{codec}", codec, args.duration_s, args.crf)
        video = next((session / "videos").glob("*.mp4"))
        frames, mbps, desc = probe(video)
        print(f"\n{codec}: {video.name}: {desc}, {frames} frames, {mbps:.0f} Mbit/s")
        ff, loop, take, rss, rss60, ff_cpu, in_cpu, ratios = [], [], [], [], [], [], [], []
        work = args.out / f"work-{codec.replace('@', '-')}"
        runs = between_ffmpeg_runs(video, frames, args.repeats, partial(ingest_once, session, work, options))
        for i, (r, f, f_cpu) in enumerate(runs):
            ff.append(f)
            ff_cpu.append(f_cpu)
            in_cpu.append(1000 * r["loop_cpu_s"] / r["frames"])
            loop.append(r["frames"] / r["loop_s"])
            take.append(r["frames"] / r["take_s"])
            rss.append(r["rss_peak_mb"])
            rss60.append(r["rss_60_mb"] or 0.0)
            ratios.append(loop[-1] / f)
            print(
                f"  run {i + 1}: ffmpeg {f:6.1f} fps | ingest loop {loop[-1]:6.1f} fps, whole take "
                f"{take[-1]:6.1f} fps | ratio {ratios[-1]:.3f} | CPU per frame: ffmpeg {f_cpu:.1f} ms, "
                f"ingest {in_cpu[-1]:.1f} ms | RSS {rss60[-1]:.0f} MB at frame 60, peak {rss[-1]:.0f} MB | "
                f"eye crops in {100 * r['crop_share']:.0f} % of eye-frames, face detections on "
                f"{100 * r['detected_share']:.0f} % of frames",
                flush=True,
            )
            if r["crop_share"] < 0.5:
                print(
                    "  warning: the eye locator found few eyes in this take, so this times decoding more than"
                    " ingest",
                    flush=True,
                )
        med = statistics.median
        summary.append(
            (codec, med(ff), med(loop), med(take), med(ratios), med(ff_cpu) / med(in_cpu), max(rss))
        )
        if args.decode_only:
            summary.append(decode_ceiling(video, frames, args.repeats, codec))
        if args.stages:
            stage_profile(video, options)
        if args.pool > 1:
            summary.append(pooled(args, codec, session, video, frames))
        time.sleep(1)
    if args.long_hevc_s > args.duration_s and args.hevc_bitrate:
        summary.append(long_take_rss(args, f"hevc@{args.hevc_bitrate}"))
    print(
        "\ncodec       ffmpeg_fps  ingest_loop_fps  ingest_take_fps  ratio  cpu_ratio  peak_rss_mb"
        "   (medians; ratio: of the per-run ratios, target >= 0.9; cpu_ratio = ffmpeg CPU / ingest CPU per frame;"
        " 'decode': ingest's reader alone, the ceiling)"
    )
    for codec, f, lp, tk, ratio, cpu_ratio, rss_mb in summary:
        print(
            f"{codec:10s}  {f:10.1f}  {lp:15.1f}  {tk:15.1f}  {ratio:5.3f}  {cpu_ratio:9.3f}  {rss_mb:11.0f}"
        )
    return 0


def pooled(args: argparse.Namespace, codec: str, session: Path, video: Path, frames: int) -> tuple:
    """``--pool`` copies of the take ingested at once, each its own process with ``--pool-threads``
    decoder threads: the study's throughput (46,000 takes keep every worker busy) against ffmpeg's
    null decode of one copy with all its threads. Frames per second of all of them together: their frames
    over the time from the first frame loop's start to the last one's end."""
    options = ingest_options(args)
    label = f"{codec} x{args.pool}"
    print(
        f"\n{label}: {args.pool} ingests of the take at once, {args.pool_threads or 'AUTO'} decoder thread(s) each"
    )
    works = [args.out / f"work-pool-{codec.replace('@', '-')}-{i}" for i in range(args.pool)]
    agg, ratios, ff, cpu, ff_cpu, rss = [], [], [], [], [], []
    runs = between_ffmpeg_runs(
        video,
        frames,
        args.repeats,
        partial(ingest_concurrently, session, works, options, args.pool_threads),
    )
    for i, (outs, f, f_cpu) in enumerate(runs):
        span = max(o["loop_end_epoch"] for o in outs) - min(o["loop_start_epoch"] for o in outs)
        agg.append(sum(o["frames"] for o in outs) / span)
        ff.append(f)
        ff_cpu.append(f_cpu)
        cpu.append(1000 * sum(o["loop_cpu_s"] for o in outs) / sum(o["frames"] for o in outs))
        rss.append(max(o["rss_peak_mb"] for o in outs))
        ratios.append(agg[-1] / f)
        print(
            f"  run {i + 1}: ffmpeg {f:6.1f} fps | ingest, all {args.pool} together {agg[-1]:6.1f} fps | ratio "
            f"{ratios[-1]:.3f} | CPU per frame: ffmpeg {f_cpu:.1f} ms, ingest {cpu[-1]:.1f} ms | peak RSS "
            f"{rss[-1]:.0f} MB per process",
            flush=True,
        )
    for work in works:
        shutil.rmtree(work, ignore_errors=True)
    med = statistics.median
    return (label, med(ff), med(agg), float("nan"), med(ratios), med(ff_cpu) / med(cpu), max(rss))


def long_take_rss(args: argparse.Namespace, codec: str) -> tuple:
    """Peak RSS of a long take: the HEVC take repeated (stream copy) to ``--long-hevc-s`` seconds."""
    options = ingest_options(args)
    src = next((args.out / f"sim-{codec.replace('@', '-')}").glob("*/session.yaml")).parent
    dst = args.out / f"sim-{codec.replace('@', '-')}-long" / src.name
    video = next((src / "videos").glob("*.mp4"))
    if not dst.is_dir():
        shutil.copytree(src, dst)
        reps = max(1, round(args.long_hevc_s / args.duration_s))
        listing = dst / ".concat.txt"
        listing.write_text("".join(f"file '{video}'\n" for _ in range(reps)))
        out = dst / "videos" / video.name
        cmd = [
            "ffmpeg",
            "-v",
            "error",
            "-y",
            "-f",
            "concat",
            "-safe",
            "0",
            "-i",
            str(listing),
            "-c",
            "copy",
            str(out),
        ]
        subprocess.run(cmd, check=True)
        listing.unlink()
    long_video = dst / "videos" / video.name
    frames, mbps, desc = probe(long_video)
    print(f"\n{codec} long: {desc}, {frames} frames, {mbps:.0f} Mbit/s (the take repeated)")
    f, f_cpu = ffmpeg_fps(long_video, frames)
    r = ingest_once(dst, args.out / "work-long", options)
    loop = r["frames"] / r["loop_s"]
    print(
        f"  ffmpeg {f:6.1f} fps | ingest loop {loop:6.1f} fps | RSS {r['rss_60_mb']:.0f} MB at frame 60, "
        f"peak {r['rss_peak_mb']:.0f} MB",
        flush=True,
    )
    in_cpu = 1000 * r["loop_cpu_s"] / r["frames"]
    return (
        f"{codec}x{frames}",
        f,
        loop,
        r["frames"] / r["take_s"],
        loop / f,
        f_cpu / in_cpu,
        r["rss_peak_mb"],
    )


if __name__ == "__main__":
    sys.exit(main())
