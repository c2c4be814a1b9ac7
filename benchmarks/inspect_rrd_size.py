"""Size of a take's Rerun recording per second of video, at the default inspection settings.

Makes a 15 s 4K/60 H.264 clip (the astronaut portrait upscaled, drifting, with sensor noise, so JPEG sizes
are like a real face's, not a flat test card), or takes ``--video``; writes two eye crops per frame as ingest
does (128 px JPEGs, ingest's default, cut from the portrait's eyes); records the take with ``inspection`` and prints the .rrd
size per second of video, split into selfie frames and crops, with the time and peak memory it took.

    nice .venv/bin/python benchmarks/inspect_rrd_size.py [--seconds 15] [--frame-step 3] [--video X.mp4]
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa


def make_clip(path: Path, seconds: float, width: int, height: int, fps: int) -> None:
    import av
    import cv2
    from skimage.data import astronaut

    face = cv2.resize(astronaut(), (width + 64, height + 64), interpolation=cv2.INTER_CUBIC)
    rng = np.random.default_rng(0)
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.options = {"preset": "ultrafast", "crf": "20"}
        noise = rng.normal(0, 3, (height, width, 1)).astype(np.int16)
        for i in range(int(seconds * fps)):
            dx, dy = int(32 + 24 * np.sin(i / 40)), int(32 + 16 * np.cos(i / 55))
            img = face[dy : dy + height, dx : dx + width].astype(np.int16) + np.roll(noise, i * 7, axis=1)
            frame = av.VideoFrame.from_ndarray(np.clip(img, 0, 255).astype(np.uint8), format="rgb24")
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)


def eye_crops(n_frames: int, fps: int, crop_px: int) -> pa.Table:
    """Two crops per frame in CROP_SCHEMA, cut from the portrait's eyes with a little jitter."""
    import cv2
    import simplejpeg
    from skimage.data import astronaut

    from capture.records import CROP_SCHEMA

    face = astronaut()
    rows = []
    rng = np.random.default_rng(1)
    for i in range(n_frames):
        # The portrait's eyes (512 px image): the subject's left eye is on the image's right.
        for eye, (cx, cy) in (("left", (247, 103)), ("right", (204, 100))):
            x, y = cx + int(rng.integers(-2, 3)), cy + int(rng.integers(-2, 3))
            crop = cv2.resize(
                face[y - 10 : y + 10, x - 10 : x + 10], (crop_px, crop_px), interpolation=cv2.INTER_CUBIC
            )
            rows.append(
                {
                    "take_id": "bench",
                    "session_id": "B01-S1",
                    "frame_index": i,
                    "time_s": i / fps,
                    "eye": eye,
                    "face_found": True,
                    "eye_in_frame": True,
                    "tracked": False,
                    "iris_x_px": 1900.0,
                    "iris_y_px": 1000.0,
                    "iris_radius_px": 40.0,
                    "crop_px": crop_px,
                    "crop_jpeg": simplejpeg.encode_jpeg(crop, quality=90, colorspace="RGB"),
                    "spot_present": True,
                    "spot_cx_px": crop_px / 2,
                    "spot_cy_px": crop_px / 2,
                    "spot_bbox": [crop_px / 2 - 5, crop_px / 2 - 4, crop_px / 2 + 5, crop_px / 2 + 4],
                    "sharpness": 0.8,
                    "openness": 0.9,
                    "spot_area_px": 60.0,
                    "mean_luma": 100.0,
                }
            )
    cols = {f.name: [r.get(f.name) for r in rows] for f in CROP_SCHEMA}
    return pa.Table.from_pydict(cols, schema=CROP_SCHEMA)


def record_parts(tmp: Path, video: Path, crops: pa.Table, opts) -> dict[str, tuple[int, float, int]]:  # type: ignore[no-untyped-def]
    """Record frames alone, crops alone, and the whole take; (bytes, seconds, images) of each."""
    import rerun.blueprint as rrb

    from inspection.blueprint import take_views
    from inspection.recording import recording_file
    from inspection.take import log_crops, log_frames

    out: dict[str, tuple[int, float, int]] = {}
    for part in ("selfie frames", "eye crops", "whole take"):
        path = tmp / f"{part.replace(' ', '-')}.rrd"
        t0 = time.perf_counter()
        with recording_file(path, part, rrb.Blueprint(take_views("bench"), auto_views=False)) as rec:
            n = 0
            if part != "eye crops":
                n += log_frames(rec, "bench", video, opts, crops)
            if part != "selfie frames":
                n += sum(log_crops(rec, "bench", crops, opts).values())
        out[part] = (path.stat().st_size, time.perf_counter() - t0, n)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=15)
    ap.add_argument("--width", type=int, default=3840)
    ap.add_argument("--height", type=int, default=2160)
    ap.add_argument("--fps", type=int, default=60)
    ap.add_argument("--crop-px", type=int, default=128, help="ingest's default crop side")
    ap.add_argument("--frame-step", type=int, default=None, help="default: RecordingOptions' default")
    ap.add_argument("--video", type=Path, default=None, help="use this clip instead of making one")
    ap.add_argument("--keep", type=Path, default=None, help="copy the clip and the whole take's .rrd here")
    args = ap.parse_args()

    from inspection import RecordingOptions

    opts = RecordingOptions() if args.frame_step is None else RecordingOptions(frame_step=args.frame_step)
    with tempfile.TemporaryDirectory(prefix="ciskit-bench-") as tmp:
        video = args.video
        if video is None:
            video = Path(tmp) / "take.mp4"
            t0 = time.perf_counter()
            make_clip(video, args.seconds, args.width, args.height, args.fps)
            print(
                f"made a {args.seconds:g} s {args.width}x{args.height}/{args.fps} clip in "
                f"{time.perf_counter() - t0:.0f} s ({video.stat().st_size / 1e6:.1f} MB)"
            )
        import av

        with av.open(str(video)) as c:
            s = c.streams.video[0]
            n_frames = s.frames or int(float(c.duration or 0) / 1e6 * float(s.average_rate or args.fps))
            seconds = float(c.duration or 0) / 1e6 or args.seconds
        crops = eye_crops(n_frames, args.fps, args.crop_px)
        sizes = record_parts(Path(tmp), video, crops, opts)
        if args.keep:
            import shutil

            args.keep.mkdir(parents=True, exist_ok=True)
            shutil.copy(Path(tmp) / "whole-take.rrd", args.keep / "whole-take.rrd")
            if args.video is None:
                shutil.copy(video, args.keep / "take.mp4")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"settings: frame_step={opts.frame_step}, frame_width_px={opts.frame_width_px}, "
        f"jpeg_quality={opts.jpeg_quality}, crops {args.crop_px} px every frame, both eyes"
    )
    for name, (nbytes, secs, count) in sizes.items():
        print(
            f"{name:>14}: {nbytes / 1e6:7.2f} MB, {nbytes / 1e6 / seconds:6.2f} MB per second of video, "
            f"{count} images, written in {secs:.1f} s"
        )
    print(f"peak RSS of this process: {peak_mb:.0f} MB")


if __name__ == "__main__":
    main()
