"""Issue 6 in one command: a short CPU training on a study beats the mean predictor, LOffset grows with
distance, and a run stopped and resumed ends bit-identical to an uninterrupted one.

Default study: training.synthetic (3 subjects, the demo protocol's 3x3 grid and yaws, a spot whose size
falls as 1/distance); or ``--dataset D --split NAME`` for a built ciskit dataset.

    nice .venv/bin/python benchmarks/training_study.py                 # ~2 min on two busy cores
    .venv/bin/python benchmarks/training_study.py --dataset D --split protocol --epochs 8
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import torch  # noqa: E402

from training import DatasetSource, TableSource, evaluate_run, load_config, train_model  # noqa: E402
from training.checkpoint import load_checkpoint  # noqa: E402
from training.synthetic import make_crop_table  # noqa: E402
from training.train import CHECKPOINT  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, default=None)
    ap.add_argument("--split", default="protocol")
    ap.add_argument("--subjects", type=int, default=3)
    ap.add_argument("--frames", type=int, default=4, help="synthetic: frames per take (x2 eyes)")
    ap.add_argument("--config", default="small")
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--input-px", type=int, default=48)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--stop-after", type=int, default=2, help="resume check: stop after this epoch, then resume"
    )
    ap.add_argument("--out", type=Path, default=None, help="keep the runs here (default: a temp folder)")
    args = ap.parse_args()

    if args.dataset:
        source = DatasetSource(args.dataset, args.split)
    else:
        source = TableSource(
            *make_crop_table(subjects=args.subjects, frames=args.frames, px=64), name="synthetic"
        )
    config = load_config(args.config).replace(
        epochs=args.epochs, input_px=args.input_px, threads=args.threads, frame_stride=1, device="cpu"
    )
    print(
        f"study {source.name}: {source.labels('train').num_rows} train / {source.labels('test').num_rows} test crops"
    )
    with tempfile.TemporaryDirectory(prefix="ciskit-study-") as tmp:
        out = args.out or Path(tmp)
        t0 = time.perf_counter()
        run = train_model(config, out / "straight", source=source)
        seconds = time.perf_counter() - t0
        ev = evaluate_run(out / "straight", source=source, device="cpu")
        print(
            f"\ntrained {run.epochs_done} epochs in {seconds:.0f} s "
            f"({sum(h['images'] for h in run.history) / seconds:.0f} training images/s incl. loading)\n"
        )
        print("\n".join(ev.lines))
        models = ev.metrics["models"]
        beats = models["vgg16"]["overall"]["position_error_m"] < models["mean"]["overall"]["position_error_m"]
        print(f"\nvgg16 beats the mean predictor on position: {beats}")
        for field, f in models["vgg16"]["fields"].items():
            lo = [e["loffset_m"] for e in f["loffset"]]
            print(
                f"LOffset grows with distance in {field} (last row > first): {lo[-1] > lo[0]}  {[round(v, 3) for v in lo]}"
            )

        train_model(config, out / "resumed", source=source, stop_after_epoch=args.stop_after)
        train_model(config, out / "resumed", source=source, resume=True)
        a, b = load_checkpoint(out / "straight" / CHECKPOINT), load_checkpoint(out / "resumed" / CHECKPOINT)
        same = all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
        print(
            f"stopped after epoch {args.stop_after} and resumed: bit-identical to the uninterrupted run: {same}"
        )
        print(f"figures: {', '.join(str(p) for p in ev.figures)}" if args.out else "")
    return 0 if beats and same else 1


if __name__ == "__main__":
    sys.exit(main())
