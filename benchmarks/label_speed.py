"""How fast ``ciskit label`` re-applies thresholds: rows per second, first run, current rerun, new thresholds.

Writes a work dir of ``--takes`` synthetic takes in capture's exact schemas (TAKE_SCHEMA, CROP_SCHEMA), each
``--frames`` frames x 2 eyes with ``--jpeg-kb`` of JPEG bytes per crop (so the shard has the paper's
weight on disk and the test is that labelling does not read it), then times three runs.

    nice -n 10 .venv/bin/python benchmarks/label_speed.py --takes 40 --frames 900
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from capture.records import CROP_SCHEMA, TAKE_SCHEMA, planned_take_columns  # noqa: E402
from labeling import label_work_dir  # noqa: E402
from protocols import load_protocol, plan_takes  # noqa: E402


def write_work_dir(work: Path, takes: int, frames: int, jpeg_kb: float, seed: int = 0) -> int:
    rng = np.random.default_rng(seed)
    proto = load_protocol("demo")
    plan = plan_takes(proto)
    session = "S01-D2"
    n = frames * 2
    for i in range(takes):
        t = plan[i % len(plan)]
        take_id = t.take_id
        sess = session if i < len(plan) else f"S{1 + i // len(plan):02d}-D2"
        take = {f.name: None for f in TAKE_SCHEMA}
        take |= planned_take_columns(proto, t, sess, sess.split("-")[0], 1.7)
        take |= {
            "video_sha256": f"{i:064x}",
            "phone_pose_ok": True,
            "status": "ok",
            "ingest_version": "bench",
        }
        (work / "ingest" / "takes" / sess).mkdir(parents=True, exist_ok=True)
        pq.write_table(
            pa.Table.from_pylist([take], schema=TAKE_SCHEMA),
            work / "ingest" / "takes" / sess / f"{take_id}.parquet",
        )
        frame = np.repeat(np.arange(frames, dtype=np.int32), 2)
        size = int(jpeg_kb * 1024)
        pool = rng.bytes(size * 64)  # distinct bytes per crop, so Parquet cannot fold them away
        blobs = [pool[(j % 63) * size + j % size :][:size] for j in range(n)]
        cols = {
            "take_id": pa.array([take_id] * n),
            "session_id": pa.array([sess] * n),
            "frame_index": pa.array(frame),
            "time_s": pa.array(frame / 60.0),
            "eye": pa.array(["left", "right"] * frames),
            "face_found": pa.array(rng.random(n) > 0.01),
            "face_score": pa.array(rng.uniform(0.4, 1, n), pa.float32()),
            "eye_in_frame": pa.array(rng.random(n) > 0.01),
            "tracked": pa.array(np.zeros(n, bool)),
            "openness": pa.array(rng.uniform(0, 1.2, n), pa.float32()),
            "crop_jpeg": pa.array(blobs, pa.binary()),
            "crop_px": pa.array(np.full(n, 128, np.int16)),
            "sharpness": pa.array(rng.uniform(0, 1, n), pa.float32()),
            "motion_blur": pa.array(rng.uniform(0, 1, n), pa.float32()),
            "exposure_over": pa.array(rng.uniform(0, 0.3, n), pa.float32()),
            "exposure_under": pa.array(rng.uniform(0, 0.7, n), pa.float32()),
            "spot_present": pa.array(rng.random(n) > 0.05),
            "spot_area_px": pa.array(rng.uniform(0, 400, n), pa.float32()),
            "spot_under_lid": pa.array(rng.uniform(0, 0.4, n), pa.float32()),
            "spot_edge_cut": pa.array(rng.uniform(0, 0.4, n), pa.float32()),
            "spot_hidden": pa.array(rng.uniform(0, 0.8, n), pa.float32()),
            # four directional steepnesses per crop: labelling compares them with the take's medians
            "edge_steepness": pa.FixedSizeListArray.from_arrays(
                pa.array(rng.uniform(1, 6, 4 * n), pa.float32()), 4
            ),
        }
        arrays = [cols[f.name] if f.name in cols else pa.nulls(n, f.type) for f in CROP_SCHEMA]
        (work / "ingest" / "crops" / sess).mkdir(parents=True, exist_ok=True)
        pq.write_table(
            pa.Table.from_arrays(arrays, schema=CROP_SCHEMA),
            work / "ingest" / "crops" / sess / f"{take_id}.parquet",
        )
    return takes * n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--takes", type=int, default=40)
    p.add_argument("--frames", type=int, default=900, help="frames per take (15 s at 60 fps = 900)")
    p.add_argument("--jpeg-kb", type=float, default=6.0)
    p.add_argument("--workers", type=int, default=1)
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="label-speed-") as tmp:
        work = Path(tmp)
        rows = write_work_dir(work, args.takes, args.frames, args.jpeg_kb)
        size_mb = sum(f.stat().st_size for f in (work / "ingest").rglob("*.parquet")) / 1e6
        print(f"{args.takes} takes, {rows:,} crops, {size_mb:.0f} MB of crop shards")
        for name, kwargs in (
            ("first run", {}),
            ("rerun, all current", {}),
            ("new thresholds (--set sharpness_min=0.3)", {"overrides": {"sharpness_min": 0.3}}),
        ):
            t0 = time.perf_counter()
            s = label_work_dir(work, workers=args.workers, **kwargs)
            dt = time.perf_counter() - t0
            print(
                f"  {name:<42} {dt:6.2f} s  labelled {s.labelled:>4} skipped {s.skipped:>4}  "
                f"{s.rows / dt if s.rows else 0:>12,.0f} rows/s  ({dt / args.takes * 1e3:.1f} ms per take)"
            )
        per_take_ms = dt / args.takes * 1e3
        print(f"  at this rate the paper's 46,000 takes relabel in {46000 * per_take_ms / 1e3 / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
