"""Training and loader throughput: images/s of VGG16 steps and of the crop loader, on this machine.

* training: forward + backward + optimiser step on batches already in memory, per preset (``small``:
  quarter-width VGG16 on 64 px; ``paper``: VGG16 on 224 px), float32 on CPU; on CUDA also bf16/fp16
  autocast with channels_last, so the mixed-precision gain is measured against float32 on the same card.
* loader: ``make_loader`` over the train side of a dataset (``dataset.CropStream``: Parquet row groups,
  JPEG decode, resize, normalise, collate) with 0 and N workers. Without ``--dataset`` a synthetic dataset
  of ``--subjects`` x 132 takes of 128 px crops is built first (dataset.synthetic + build_dataset).

    nice .venv/bin/python benchmarks/training_bench.py                      # CPU here
    .venv/bin/python benchmarks/training_bench.py --dataset D --split protocol --workers 0,4,8
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import torch  # noqa: E402

from training import build_model, load_config, make_loader  # noqa: E402
from training.data import DatasetSource, Normalisation  # noqa: E402
from training.train import Precision, make_criterion, make_optimizer, resolve_device, set_threads  # noqa: E402


def bench_training(preset: str, device: torch.device, precision: Precision, batch: int, steps: int) -> float:
    """images/s of full training steps (after two warm-up steps)."""
    config = load_config(preset).replace(batch_size=batch)
    torch.manual_seed(0)
    model = build_model(config).to(device)
    if precision.channels_last:
        model = model.to(memory_format=torch.channels_last)
    model.train()
    opt = make_optimizer(config, model)
    crit = make_criterion(config)
    scaler = torch.amp.GradScaler("cuda") if precision.amp_dtype == torch.float16 else None
    px = config.input_px
    x = torch.randn(batch, 3, px, px, device=device)
    if precision.channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    aux, y = torch.randn(batch, 2, device=device), torch.randn(batch, 5, device=device)

    def step() -> None:
        with precision.autocast(device):
            out = model(x, aux)
        loss = crit(out.float(), y)
        opt.zero_grad(set_to_none=True)
        if scaler is not None:
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
        else:
            loss.backward()
            opt.step()

    for _ in range(2):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return steps * batch / (time.perf_counter() - t0)


def bench_loader(source: DatasetSource, preset: str, workers: int, max_images: int) -> tuple[float, int]:
    """images/s through make_loader (decode, resize, normalise, collate) and how many were read."""
    config = load_config(preset).replace(num_workers=workers, batch_size=64)
    norm = Normalisation.from_labels(source.labels("train"))
    loader = make_loader(source, "train", config, norm, shuffle=True, epoch=0)
    n, t0 = 0, time.perf_counter()
    for batch in loader:
        n += len(batch["image"])
        if n >= max_images:
            break
    return n / (time.perf_counter() - t0), n


def synthetic_dataset(tmp: Path, subjects: int, crop_px: int, frames: int) -> Path:
    import dataset
    from dataset.synthetic import write_work_dir

    names = tuple(f"S{i + 1:02d}" for i in range(subjects))
    write_work_dir(tmp / "W", subjects=names, frames=frames, crop_px=crop_px, seed=0)
    dataset.build_dataset(tmp / "W", tmp / "D")
    dataset.make_split(tmp / "D", "protocol")
    return tmp / "D"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--dataset", type=Path, default=None, help="a dataset folder (default: build a synthetic one)"
    )
    ap.add_argument("--split", default="protocol")
    ap.add_argument("--subjects", type=int, default=2, help="synthetic dataset: subjects (132 takes each)")
    ap.add_argument("--frames", type=int, default=8, help="synthetic dataset: frames per take (x2 eyes)")
    ap.add_argument("--crop-px", type=int, default=128, help="synthetic dataset: crop side")
    ap.add_argument("--presets", default="small,paper")
    ap.add_argument("--batch", type=int, default=None, help="training batch (default 32 on CPU, 128 on CUDA)")
    ap.add_argument("--steps", type=int, default=None, help="timed training steps (default 5 CPU, 30 CUDA)")
    ap.add_argument("--workers", default="0,2", help="loader worker counts to try")
    ap.add_argument("--max-images", type=int, default=3000, help="loader: stop after this many images")
    ap.add_argument("--device", default="auto", choices=("cpu", "cuda", "auto"))
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    args = ap.parse_args()

    device = resolve_device(args.device)
    set_threads(args.threads)
    cuda = device.type == "cuda"
    name = torch.cuda.get_device_name(0) if cuda else platform.processor() or platform.machine()
    print(
        f"device {device} ({name}); {os.cpu_count()} CPUs, torch {torch.__version__}, {torch.get_num_threads()} threads"
    )
    batch = args.batch or (128 if cuda else 32)
    steps = args.steps or (30 if cuda else 5)

    print(f"\ntraining images/s (batch {batch}, {steps} timed steps):")
    for preset in args.presets.split(","):
        cfg = load_config(preset)
        modes = [("float32", Precision())]
        if cuda:
            modes.append(("amp+channels_last", Precision.for_device(device, cfg)))
        for label, prec in modes:
            ips = bench_training(preset, device, prec, batch, steps)
            what = f"{cfg.input_px}px width {cfg.width_multiplier:g}"
            print(f"  {preset:6s} ({what:18s}) {label:18s} {ips:9.1f} images/s")

    with tempfile.TemporaryDirectory(prefix="ciskit-bench-") as tmp:
        root = args.dataset or synthetic_dataset(Path(tmp), args.subjects, args.crop_px, args.frames)
        source = DatasetSource(root, args.split)
        print(
            f"\nloader images/s ({source.name}, {source.labels('train').num_rows} train crops, make_loader -> tensors):"
        )
        for preset in args.presets.split(","):
            cfg = load_config(preset)
            for w in (int(v) for v in args.workers.split(",")):
                ips, n = bench_loader(source, preset, w, args.max_images)
                print(f"  {preset:6s} (to {cfg.input_px}px) workers {w:2d}: {ips:9.1f} images/s ({n} images)")


if __name__ == "__main__":
    main()
