"""Issue 6 in one command: a short CPU training on a study beats the mean predictor, LOffset grows with
distance, and a run stopped and resumed ends bit-identical to an uninterrupted one.

Default study: training.synthetic (3 subjects, the demo protocol's 3x3 grid and yaws, a spot whose size
falls as 1/distance); or ``--dataset D [D ...] --split NAME`` for built ciskit datasets (one training per
dataset and per ``--train-seeds`` seed), each printed as LOffset by row for vgg16, mean and spot_ridge.

    nice .venv/bin/python benchmarks/training_study.py                 # ~2 min on two busy cores
    .venv/bin/python benchmarks/training_study.py --dataset D7 D8 --config demo --epochs 8 --input-px 64 \
        --frame-stride 3 --no-resume-check                              # the demo preset on two studies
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


def study(source, config, run_dir: Path) -> tuple[bool, bool, list[tuple]]:
    """Train and evaluate once; print the evaluation; return (beats mean, LOffset grows, rows per model)."""
    print(
        f"\nstudy {source.name}, training seed {config.seed}: {source.labels('train').num_rows} train / "
        f"{source.labels('test').num_rows} test crops"
    )
    t0 = time.perf_counter()
    run = train_model(config, run_dir, source=source)
    seconds = time.perf_counter() - t0
    ev = evaluate_run(run_dir, source=source, device="cpu")
    print(
        f"trained {run.epochs_done} epochs in {seconds:.0f} s "
        f"({sum(h['images'] for h in run.history) / seconds:.0f} training images/s incl. loading)\n"
    )
    print("\n".join(ev.lines))
    print(f"figures: {', '.join(str(p) for p in ev.figures)}")
    models = ev.metrics["models"]
    beats = models["vgg16"]["overall"]["position_error_m"] < models["mean"]["overall"]["position_error_m"]
    rows, grows_all = [], True
    for name in ("vgg16", "mean", "spot_ridge"):
        for field, f in models[name]["fields"].items():
            lo = [e["loffset_m"] for e in f["loffset"]]
            grows = lo[-1] > lo[0]
            if name == "vgg16":
                grows_all &= grows
            rows.append((f"{name} {field}", models[name]["overall"]["position_error_m"], lo, grows))
    return beats, grows_all, rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, nargs="+", default=None, help="built ciskit dataset(s)")
    ap.add_argument("--split", default="protocol")
    ap.add_argument("--subjects", type=int, default=3)
    ap.add_argument("--frames", type=int, default=4, help="synthetic: frames per take (x2 eyes)")
    ap.add_argument("--config", default="small")
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--input-px", type=int, default=48)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--frame-stride", type=int, default=1)
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[0], help="training seeds (config.seed)")
    ap.add_argument("--no-resume-check", action="store_true", help="skip the stop-and-resume training")
    ap.add_argument(
        "--stop-after", type=int, default=2, help="resume check: stop after this epoch, then resume"
    )
    ap.add_argument("--out", type=Path, default=None, help="keep the runs here (default: a temp folder)")
    args = ap.parse_args()

    if args.dataset:
        sources = [DatasetSource(d, args.split) for d in args.dataset]
        for d, src in zip(args.dataset, sources):
            src.name = str(d)  # the folder, not just its last part: studies are often all called "dataset"
    else:
        sources = [
            TableSource(*make_crop_table(subjects=args.subjects, frames=args.frames, px=64), name="synthetic")
        ]
    config = load_config(args.config).replace(
        epochs=args.epochs,
        input_px=args.input_px,
        threads=args.threads,
        frame_stride=args.frame_stride,
        device="cpu",
    )
    all_beat, all_grow, summary = True, True, []
    with tempfile.TemporaryDirectory(prefix="ciskit-study-") as tmp:
        out = args.out or Path(tmp)
        for k, source in enumerate(sources):
            for seed in args.train_seeds:
                run_dir = out / f"straight-{k}-seed{seed}"
                beats, grows, rows = study(source, config.replace(seed=seed), run_dir)
                all_beat &= beats
                all_grow &= grows
                summary += [(source.name, seed, *r) for r in rows]
        print("\nLOffset by row (m), every study and training seed:")
        print(f"{'study':28s} {'seed':>4s} {'model':16s} {'pos err':>7s}  LOffset row 1..n   grows")
        for name, seed, model, pos, lo, grows in summary:
            lo_s = " / ".join(f"{v:.3f}" for v in lo)
            print(f"{name:28s} {seed:4d} {model:16s} {pos:7.3f}  {lo_s}   {grows}")
        print(
            f"\nvgg16 beats the mean predictor everywhere: {all_beat}; its LOffset grows everywhere: {all_grow}"
        )
        same = True
        if not args.no_resume_check:
            source = sources[0]
            cfg = config.replace(seed=args.train_seeds[0])
            straight = out / f"straight-0-seed{args.train_seeds[0]}"
            train_model(cfg, out / "resumed", source=source, stop_after_epoch=args.stop_after)
            train_model(cfg, out / "resumed", source=source, resume=True)
            a, b = load_checkpoint(straight / CHECKPOINT), load_checkpoint(out / "resumed" / CHECKPOINT)
            same = all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
            print(
                f"stopped after epoch {args.stop_after} and resumed: bit-identical to the uninterrupted run: {same}"
            )
    return 0 if all_beat and same else 1


if __name__ == "__main__":
    sys.exit(main())
