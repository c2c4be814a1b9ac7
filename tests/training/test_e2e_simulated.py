"""The whole pipeline on a simulated study, through the CLI in-process: simulate -> ingest -> label ->
dataset build -> split -> train -> evaluate (issue 6).

Slow (about 4 min of simulation and ingest on two cores, then training): run with --runslow. The study:
the demo protocol (one field D2, 3x3 grid, yaw -30/0/30), 3 subjects, 1 s takes at 1280x720. At the
brief's 640x360 labelling kept 4 % of the crops (the spot is a few pixels; spot_missing on 79 %), too few to
train on; CISKIT_E2E_SIZE=640x360 runs it that way.
"""

from __future__ import annotations

import os

import pytest
import yaml

from ciskit.cli import main as cli

pytestmark = pytest.mark.slow

WIDTH, HEIGHT = os.environ.get("CISKIT_E2E_SIZE", "1280x720").split("x")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A built, split dataset of a simulated study; fails naming the stage that let it down."""
    tmp = tmp_path_factory.mktemp("e2e")
    s, w, d = tmp / "S", tmp / "W", tmp / "D"
    sim = ["simulate", "demo", "--subjects", "3", "--seed", "1", "--width", WIDTH, "--height", HEIGHT]
    assert cli([*sim, "--duration-s", "1", "--workers", "2", "--out", str(s)]) == 0
    sessions = sorted(str(p) for p in s.iterdir() if (p / "session.yaml").is_file())
    assert len(sessions) == 3
    # --lenient: 1 s takes below 1080p break the protocol's 2 s at 1920x1080 on purpose
    assert cli(["ingest", *sessions, "--out", str(w), "--lenient", "--workers", "2"]) == 0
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
    from training import PRESETS

    tmp = tmp_path_factory.mktemp("e2e-run")
    config = tmp / "e2e.yaml"
    config.write_text(yaml.safe_dump(PRESETS["small"] | {"epochs": 8, "threads": 1, "frame_stride": 1}))
    run = tmp / "run"
    train = ["train", str(study), "--split", "protocol", "--out", str(run)]
    assert cli([*train, "--config", str(config), "--device", "cpu"]) == 0
    from training import evaluate_run

    result = evaluate_run(run, device="cpu")
    return run, result.metrics, "\n".join(result.lines)


def test_short_cpu_training_beats_the_mean_predictor(evaluated):
    _, metrics, _ = evaluated
    vgg, mean = metrics["models"]["vgg16"], metrics["models"]["mean"]
    assert vgg["overall"]["position_error_m"] < mean["overall"]["position_error_m"]


def test_loffset_grows_with_distance(evaluated, study):
    _, metrics, report = evaluated
    from training import DatasetSource

    lo = [e["loffset_m"] for e in metrics["models"]["vgg16"]["fields"]["D2"]["loffset"]]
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
