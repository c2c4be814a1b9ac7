"""Dataset figures: build rows/s, a (region, pose) query against a full scan, training loader crops/s.

    .venv/bin/python benchmarks/dataset_bench.py [--subjects 2] [--frames 70] [--crop-px 128] [--out DIR]

A synthetic work dir in ingest's and labelling's schemas (paper protocol, field S2: 360 takes a subject,
``frames`` x 2 eyes each, real JPEG crops) is built into a dataset, then queried and streamed. Bytes read
are measured by the counting filesystem; times are wall-clock medians of ``--repeat`` runs.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path


def _median_s(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subjects", type=int, default=2)
    ap.add_argument("--frames", type=int, default=70, help="frames per take (x 2 eyes)")
    ap.add_argument("--crop-px", type=int, default=128)
    ap.add_argument("--workers", type=int, default=2, help="DataLoader workers")
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None, help="keep the work dir and dataset here")
    args = ap.parse_args()

    import pyarrow.compute as pc

    from dataset import CropStream, build_dataset, make_split, open_dataset, query
    from dataset.synthetic import write_work_dir

    base = args.out or Path(tempfile.mkdtemp(prefix="ciskit-dataset-bench-"))
    base.mkdir(parents=True, exist_ok=True)
    try:
        work, root = base / "work", base / "dataset"
        shutil.rmtree(work, ignore_errors=True)
        shutil.rmtree(root, ignore_errors=True)
        t0 = time.perf_counter()
        subjects = tuple(f"S{i + 1:02d}" for i in range(args.subjects))
        w = write_work_dir(
            work,
            protocol="paper",
            subjects=subjects,
            fields=("S2",),
            frames=args.frames,
            crop_px=args.crop_px,
        )
        print(
            f"work dir: {w.takes} takes, {w.crops} crops of {args.crop_px} px in {time.perf_counter() - t0:.1f} s"
        )

        rep = build_dataset(work, root)
        c = rep.counts
        print(
            f"build: {rep.rows_written} rows, {rep.bytes_written / 1e6:.1f} MB in {rep.seconds:.2f} s = "
            f"{rep.rows_per_s:,.0f} rows/s ({rep.bytes_written / 1e6 / rep.seconds:.1f} MB/s), 1 process"
        )
        again = build_dataset(work, root)
        print(f"rebuild with nothing changed: {again.seconds:.2f} s ({len(again.skipped)} sessions kept)")

        ds = open_dataset(root)
        sl = {"region": (4, 4), "yaw": 0, "pitch": 0}
        measured = query(ds, **sl)
        t_slice = _median_s(lambda: query(ds, **sl, count_bytes=False), args.repeat)
        t_full = _median_s(lambda: ds.table(), args.repeat)
        t_full_filter = _median_s(
            lambda: ds.table().filter((pc.field("region_row") == 4) & (pc.field("region_col") == 4)), 1
        )
        print(
            f"query R(4,4) yaw 0 pitch 0: {measured.rows} of {c['crops']} rows, {measured.row_groups_read}/"
            f"{measured.row_groups_total} row groups, {measured.bytes_read / 1e6:.2f} of "
            f"{measured.bytes_total / 1e6:.1f} MB read ({100 * measured.fraction_read:.2f} %)"
        )
        print(
            f"  slice {t_slice * 1000:.0f} ms vs full scan {t_full * 1000:.0f} ms "
            f"(x{t_full / t_slice:.0f}); full scan + filter {t_full_filter * 1000:.0f} ms"
        )
        pose = query(ds, region=(4, 4), yaw=30, pitch=-30)
        print(
            f"query R(4,4) yaw 30 pitch -30: {pose.rows} rows, {100 * pose.fraction_read:.2f} % of bytes read"
        )

        import torch

        make_split(root, "protocol")
        torch.set_num_threads(1)
        for label, stream, bs in (
            ("samples + default collate", CropStream(root, split="protocol", side="train"), args.batch_size),
            (
                "batch_rows mode",
                CropStream(root, split="protocol", side="train", batch_rows=args.batch_size),
                None,
            ),
        ):
            loader = torch.utils.data.DataLoader(stream, batch_size=bs, num_workers=args.workers)
            t0 = time.perf_counter()
            n = 0
            for batch in loader:
                n += batch["image"].shape[0]
            dt = time.perf_counter() - t0
            print(
                f"loader ({label}, {args.workers} workers): {n} crops in {dt:.1f} s = {n / dt:,.0f} crops/s"
            )
    finally:
        if args.out is None:
            shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
