"""The whole pipeline on a simulated study, through the CLI in-process: simulate -> ingest -> label ->
dataset build -> split -> train -> evaluate (issue 6).

Slow (about 4 min of simulation and ingest on two cores, then 2-3 min of training): run with --runslow.
The study is `make demo`'s (the demo protocol at its own 1920x1080, 2 s takes; 2 subjects, seed 7) and the
training is the `demo` preset, so the test checks what the demo shows. CISKIT_E2E_SEED picks another
simulation seed.

LOffset growth is fragile at this size (docs/training.md, "Measured"): with the demo preset it grew from
row 1 to row 3 in 4 of 6 runs (simulation seeds 7 and 8, training seeds 0 and 1; not on seed 9), so that
test is a non-strict xfail that prints the figures; on this study (seed 7) it held: 0.527 / 0.616 /
0.654 m. Beating the mean predictor, overall and in both edge rows, held in all 6.
"""

from __future__ import annotations

import os

import pytest

from ciskit.cli import main as cli

pytestmark = pytest.mark.slow

SEED = os.environ.get("CISKIT_E2E_SEED", "7")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A built, split dataset of a simulated study; fails naming the stage that let it down."""
    tmp = tmp_path_factory.mktemp("e2e")
    s, w, d = tmp / "S", tmp / "W", tmp / "D"
    assert (
        cli(["simulate", "demo", "--subjects", "2", "--seed", SEED, "--workers", "2", "--out", str(s)]) == 0
    )
    sessions = sorted(str(p) for p in s.iterdir() if (p / "session.yaml").is_file())
    assert len(sessions) == 2
    assert cli(["ingest", *sessions, "--out", str(w), "--workers", "2"]) == 0
    assert cli(["label", str(w)]) == 0
    assert cli(["dataset", "build", str(w), "--out", str(d)]) == 0
    assert cli(["dataset", "split", str(d), "--scheme", "protocol", "--seed", "0"]) == 0
    from training import DatasetSource

    src = DatasetSource(d, "protocol")
    train, test = src.labels("train"), src.labels("test")
    rows = sorted(set(train["region_row"].to_pylist()) & set(test["region_row"].to_pylist()))
    assert rows == [1, 2, 3], (
        f"labelling left valid crops in grid rows {rows} only ({train.num_rows} train, {test.num_rows} test "
        "crops): LOffset needs every row; see `ciskit report` on the work dir"
    )
    return d


@pytest.fixture(scope="module")
def evaluated(study, tmp_path_factory):
    """(run folder, metrics, printed report) of a short CPU training on the study."""
    tmp = tmp_path_factory.mktemp("e2e-run")
    run = tmp / "run"
    train = ["train", str(study), "--split", "protocol", "--out", str(run)]
    assert cli([*train, "--config", "demo", "--device", "cpu"]) == 0
    from training import evaluate_run

    result = evaluate_run(run, device="cpu")
    return run, result.metrics, "\n".join(result.lines)


def _loffset(metrics, model):
    return [e["loffset_m"] for e in metrics["models"][model]["fields"]["D2"]["loffset"]]


def test_short_cpu_training_beats_the_mean_predictor(evaluated):
    _, metrics, _ = evaluated
    vgg, mean = metrics["models"]["vgg16"], metrics["models"]["mean"]
    assert vgg["overall"]["position_error_m"] < mean["overall"]["position_error_m"]
    # not by predicting the middle: the edge rows, where the mean is furthest off, are beaten too
    lo, lo_mean = _loffset(metrics, "vgg16"), _loffset(metrics, "mean")
    assert lo[0] < lo_mean[0] and lo[-1] < lo_mean[-1], f"LOffset vgg16 {lo}, mean {lo_mean}"


@pytest.mark.xfail(strict=False, reason="held in 4 of 6 demo runs, not on study seed 9 (docs/training.md)")
def test_loffset_grows_with_distance(evaluated, study):
    _, metrics, report = evaluated
    from training import DatasetSource

    lo = _loffset(metrics, "vgg16")
    rows = DatasetSource(study, "protocol").labels("train", ("region_row",)).column("region_row")
    per_row = rows.to_pandas().value_counts().sort_index().to_dict()
    assert len(lo) == 3 and lo[-1] > lo[0], f"LOffset by row {lo}; valid training crops by row {per_row}"


def test_evaluation_prints_and_writes_the_figures(evaluated, capsys):
    run, _, _ = evaluated
    assert cli(["evaluate", str(run), "--device", "cpu", "--threads", "1"]) == 0
    printed = capsys.readouterr().out
    assert "LOffset(i)" in printed and "position err m" in printed and "POffset(p)" in printed
    for name in (
        "predictions.parquet",
        "metrics.json",
        "loffset.png",
        "poffset.png",
        "subjects.png",
        "report.txt",
    ):
        assert (run / "eval" / name).is_file()
