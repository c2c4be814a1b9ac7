"""``ciskit train DATASET --split NAME --out RUN`` and ``ciskit evaluate RUN``."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser(
        "train",
        help="train the VGG16 baseline (and fit the mean and spot-feature baselines) on a dataset split",
        description="Train into RUN: config.yaml, baselines.json, history.json, checkpoints/last.pt (after "
        "every epoch). --resume continues a stopped run; on CPU it ends bit-identical to an uninterrupted one.",
    )
    t.add_argument("dataset", type=Path, help="a dataset folder (`ciskit dataset build`)")
    t.add_argument("--split", required=True, help="split name (`ciskit dataset split`)")
    t.add_argument("--out", type=Path, required=True, help="the run folder")
    t.add_argument(
        "--config",
        default=None,
        help="a YAML/JSON config file or a preset: paper (VGG16, 224 px; default) or small (CPU-sized)",
    )
    t.add_argument("--epochs", type=int, default=None, help="override the config's epochs")
    t.add_argument(
        "--device", choices=("cpu", "cuda", "auto"), default=None, help="default: the config's (auto)"
    )
    t.add_argument("--workers", type=int, default=None, help="DataLoader workers (default: the config's)")
    t.add_argument(
        "--threads", type=int, default=None, help="torch CPU threads (1 is far faster on a crowded machine)"
    )
    t.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    t.add_argument("--progress", action="store_true", help="show progress bars")
    t.set_defaults(handler=_train)

    e = sub.add_parser(
        "evaluate",
        help="the paper's evaluation of a run: LOffset, POffset, per-subject errors, for VGG16 and baselines",
        description="Predict the test side of the run's split with VGG16, the mean predictor and the spot "
        "regressor; write RUN/eval/{predictions.parquet, metrics.json, loffset.png, poffset.png, subjects.png, "
        "report.txt} and print the figures.",
    )
    e.add_argument("run", type=Path, help="a run folder written by `ciskit train`")
    e.add_argument("--dataset", type=Path, default=None, help="default: the dataset the run was trained on")
    e.add_argument("--device", choices=("cpu", "cuda", "auto"), default="auto")
    e.add_argument("--out", type=Path, default=None, help="default: RUN/eval")
    e.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: the run's)")
    e.add_argument("--progress", action="store_true", help="show a progress bar")
    e.set_defaults(handler=_evaluate)


def _train(args: argparse.Namespace) -> int:
    from training import TrainingError, load_config, train_model

    saved = args.out / "config.yaml"
    if args.resume and args.config is None:
        if not saved.is_file():
            raise TrainingError(f"{args.out}: no run to resume ({saved} not found)")
        config = load_config(saved)
    else:
        config = load_config(args.config)
    changes: dict[str, object] = {"dataset": str(args.dataset), "split": args.split}
    if args.epochs is not None:
        changes["epochs"] = args.epochs
    if args.device is not None:
        changes["device"] = args.device
    if args.workers is not None:
        changes["num_workers"] = args.workers
    if args.threads is not None:
        changes["threads"] = args.threads
    if args.progress:
        changes["progress"] = True
    config = config.replace(**changes)
    config.validate()

    def report(h: dict[str, float]) -> None:
        print(
            f"epoch {h['epoch']}/{config.epochs}: loss {h['loss']:.4f}, {h['images']} crops, "
            f"{h['images_per_s']:.0f} images/s, {h['seconds']:.0f} s",
            flush=True,
        )

    result = train_model(config, args.out, resume=args.resume, on_epoch=report)
    print(
        f"trained {result.epochs_done}/{config.epochs} epochs into {args.out}; next: ciskit evaluate {args.out}"
    )
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from training import evaluate_run

    result = evaluate_run(
        args.run,
        dataset=args.dataset,
        device=args.device,
        out=args.out,
        progress=args.progress,
        threads=args.threads,
    )
    print("\n".join(result.lines))
    print(
        f"\nwrote {result.predictions}, {result.out_dir / 'metrics.json'}, "
        + ", ".join(str(p) for p in result.figures)
    )
    return 0
