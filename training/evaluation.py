"""Evaluate a run the paper's way: VGG16 and both baselines on the test side of the run's split.

Writes into ``RUN/eval`` (or ``out``): predictions.parquet, metrics.json, loffset.png (Fig. 9),
poffset.png (Fig. 10), subjects.png and report.txt (the figures :func:`report_lines` prints).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from protocols import write_text_atomic
from training.baselines import MODEL_NAMES, baselines_from_dict
from training.checkpoint import load_checkpoint
from training.config import TrainConfig
from training.data import CropSource, DatasetSource, Normalisation, count_rows, make_loader
from training.errors import TrainingError
from training.metrics import evaluate_predictions
from training.model import build_model
from training.plots import plot_loffset, plot_poffset, plot_subjects
from training.predictions import build_predictions, write_predictions
from training.train import CHECKPOINT, Precision, evaluate, make_criterion, resolve_device, set_threads

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvaluationResult:
    out_dir: Path
    metrics: dict[str, Any]
    predictions: Path
    figures: tuple[Path, ...]
    lines: tuple[str, ...]


def evaluate_run(
    run: Path,
    *,
    dataset: str | Path | None = None,
    source: CropSource | None = None,
    device: str = "auto",
    out: Path | None = None,
    progress: bool = False,
    threads: int | None = None,
) -> EvaluationResult:
    """Predict the test side with the run's last checkpoint and both baselines; write and return figures."""
    run = Path(run)
    ckpt_path = run / CHECKPOINT
    state = load_checkpoint(ckpt_path)
    config = TrainConfig.from_dict(state["config"], source=str(ckpt_path))
    if int(state["epoch"]) < config.epochs:
        log.warning(
            "%s stopped at epoch %d of %d: evaluating it as it is", run, state["epoch"], config.epochs
        )
    if source is None:
        root = dataset or config.dataset
        if not root:
            raise TrainingError(f"{run}: the run names no dataset; pass --dataset")
        source = DatasetSource(root, config.split)
    norm = Normalisation.from_dict(state["normalisation"])
    baselines = baselines_from_dict(state["baselines"])
    dev = resolve_device(device)
    set_threads(config.threads if threads is None else threads)
    precision = Precision.for_device(dev, config)
    model = build_model(config.replace(weights_path=None))
    model.load_state_dict(state["model"])
    model.to(dev)

    test_labels = source.labels("test", ("frame_index",))
    if test_labels.num_rows == 0:
        raise TrainingError(f"{source.name}: the split's test side has no valid crops")
    loader = make_loader(source, "test", config, norm, shuffle=False, pin_memory=dev.type == "cuda")
    frames = evaluate(
        model,
        loader,
        dev,
        norm,
        criterion=make_criterion(config),
        precision=precision,
        progress=progress,
        total_batches=-(-count_rows(test_labels, 1) // config.batch_size),
    )
    if len(frames) == 0:
        raise TrainingError(f"{source.name}: the test loader yielded no crops")
    preds = {"vgg16": frames.pred}
    for name in MODEL_NAMES[1:]:
        preds[name] = baselines[name].predict(frames.spot, frames.highlight)
    table = build_predictions(frames.keys, frames.truth, preds)

    out_dir = Path(out) if out else run / "eval"
    out_dir.mkdir(parents=True, exist_ok=True)
    pred_path = out_dir / "predictions.parquet"
    write_predictions(table, pred_path)
    metrics = evaluate_predictions(table.to_pandas(), list(preds), pose_region=source.pose_region)
    metrics["run"] = {
        "run": str(run),
        "source": source.name,
        "split": config.split,
        "epoch": int(state["epoch"]),
        "epochs": config.epochs,
        "test_loss": frames.loss,
        "config": config.to_dict(),
    }
    write_text_atomic(out_dir / "metrics.json", json.dumps(metrics, indent=1) + "\n")
    figures = (
        plot_loffset(metrics, out_dir / "loffset.png"),
        plot_poffset(metrics, out_dir / "poffset.png"),
        plot_subjects(metrics, out_dir / "subjects.png"),
    )
    lines = tuple(report_lines(metrics))
    write_text_atomic(out_dir / "report.txt", "\n".join(lines) + "\n")
    return EvaluationResult(out_dir, metrics, pred_path, figures, lines)


def report_lines(metrics: dict[str, Any]) -> list[str]:
    """The evaluation's figures as text: overall errors, LOffset by row and POffset by pose, per field."""
    models = list(metrics["models"])
    r = metrics.get("run", {})
    first = metrics["models"][models[0]]["overall"]
    lines = [
        f"run {r.get('run', '?')}: epoch {r.get('epoch', '?')}/{r.get('epochs', '?')}, {r.get('source', '?')}, "
        f"test: {first['n_frames']} crops in {first['n_videos']} videos",
        "",
        _table(
            ["model", "position err m", "height err m", "pose err deg", "frame pos err m"],
            [
                [
                    m,
                    *(
                        metrics["models"][m]["overall"][k]
                        for k in (
                            "position_error_m",
                            "height_error_m",
                            "pose_error_deg",
                            "frame_position_error_m",
                        )
                    ),
                ]
                for m in models
            ],
        ),
    ]
    fields = sorted({f for m in models for f in metrics["models"][m]["fields"]})
    for field in fields:
        per = {m: metrics["models"][m]["fields"].get(field, {}) for m in models}
        rows = per[models[0]].get("loffset", [])
        lines += ["", f"LOffset(i) in m (floor plane, paper's Pred vs GT), field {field}:"]
        lines.append(
            _table(
                ["row", "z m", *models, f"height off m ({models[0]})"],
                [
                    [
                        e["row"],
                        e["distance_m"],
                        *(_at(per[m].get("loffset", []), k) for m in models),
                        e["height_offset_m"],
                    ]
                    for k, e in enumerate(rows)
                ],
            )
        )
        poses = per[models[0]].get("poffset", [])
        if poses:
            region = metrics.get("pose_region") or ("?", "?")
            lines += ["", f"POffset(p) in deg at R({region[0]}, {region[1]}), field {field}:"]
            lines.append(
                _table(
                    ["yaw", "pitch", "angle", *models, f"|dyaw| {models[0]}", f"|dpitch| {models[0]}"],
                    [
                        [
                            p["yaw_deg"],
                            p["pitch_deg"],
                            p["orientation_angle_deg"],
                            *(_at(per[m]["poffset"], k, "poffset_deg") for m in models),
                            p["yaw_offset_deg"],
                            p["pitch_offset_deg"],
                        ]
                        for k, p in enumerate(poses)
                    ],
                )
            )
    return lines


def _at(entries: list[dict[str, Any]], k: int, key: str = "loffset_m") -> Any:
    return entries[k][key] if k < len(entries) else None


def _table(header: list[str], rows: list[list[Any]]) -> str:
    def fmt(v: Any) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.3f}"
        return str(v)

    cells = [header, *[[fmt(v) for v in row] for row in rows]]
    widths = [max(len(c[i]) for c in cells) for i in range(len(header))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in cells)


def load_metrics(path: Path) -> dict[str, Any]:
    """Read a metrics.json written by :func:`evaluate_run`."""
    return json.loads(Path(path).read_text(encoding="utf-8"))


def predictions_frame(path: Path) -> pd.DataFrame:
    from training.predictions import read_predictions

    return read_predictions(path).to_pandas()
