from __future__ import annotations

import json

import pytest

from ciskit.cli import main as cli
from training import evaluate_run, read_predictions
from training.baselines import MODEL_NAMES
from training.columns import TARGETS


@pytest.fixture(scope="module")
def evaluation(trained_run, source):
    return evaluate_run(trained_run, source=source, device="cpu")


def test_evaluation_writes_predictions_metrics_figures_and_report(evaluation, trained_run, source):
    out = trained_run / "eval"
    assert evaluation.out_dir == out
    for name in (
        "predictions.parquet",
        "metrics.json",
        "loffset.png",
        "poffset.png",
        "subjects.png",
        "report.txt",
    ):
        assert (out / name).is_file(), name
    for fig in evaluation.figures:
        assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and fig.stat().st_size > 5000
    table = read_predictions(out / "predictions.parquet")
    assert table.num_rows == source.labels("test").num_rows
    assert {f"pred_{m}_{t}" for m in MODEL_NAMES for t in TARGETS} <= set(table.column_names)
    assert json.loads((out / "metrics.json").read_text())["models"].keys() == set(MODEL_NAMES)
    report = (out / "report.txt").read_text()
    assert "LOffset(i)" in report and "POffset(p)" in report and "spot_ridge" in report


def test_short_training_beats_the_mean_predictor_on_position(evaluation):
    overall = {m: evaluation.metrics["models"][m]["overall"] for m in MODEL_NAMES}
    assert overall["vgg16"]["position_error_m"] < 0.6 * overall["mean"]["position_error_m"]
    # per row too: the mean predictor has no idea which row anyone stands in
    lo = {m: evaluation.metrics["models"][m]["fields"]["D2"]["loffset"] for m in MODEL_NAMES}
    assert [e["row"] for e in lo["vgg16"]] == [1, 2, 3]
    assert sum(e["loffset_m"] for e in lo["vgg16"]) < sum(e["loffset_m"] for e in lo["mean"])
    # and, as in the paper, the farthest row is worse than the nearest (the spot shrinks as 1/z)
    assert lo["vgg16"][-1]["loffset_m"] > lo["vgg16"][0]["loffset_m"]


def test_loffset_grows_with_distance_for_the_spot_regressor(evaluation):
    # The synthetic spot shrinks as 1/z, so the same pixel noise costs more metres far away; the closed-form
    # regressor shows it without training noise.
    lo = evaluation.metrics["models"]["spot_ridge"]["fields"]["D2"]["loffset"]
    assert lo[0]["loffset_m"] < lo[-1]["loffset_m"]


def test_cli_evaluate_without_a_dataset_is_a_clear_error(trained_run, capsys):
    assert cli(["evaluate", str(trained_run)]) == 2
    assert "names no dataset; pass --dataset" in capsys.readouterr().err
    assert cli(["evaluate", str(trained_run / "absent")]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
