"""The whole pipeline on a simulated study, through the CLI in-process: simulate -> ingest -> label ->
dataset build -> split -> train -> evaluate (issue 6).

Slow (simulation and ingest take minutes on two cores): run with --runslow. The study is the brief's:
the demo protocol (one field D2, 3x3 grid, yaw -30/0/30), 3 subjects, 1 s takes at 640x360.
"""

from __future__ import annotations

import json
import os

import pytest
import yaml

from ciskit.cli import main as cli

pytestmark = pytest.mark.slow

WIDTH, HEIGHT = os.environ.get("CISKIT_E2E_SIZE", "640x360").split("x")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A built, split dataset of a simulated study; fails naming the stage that let it down."""
    tmp = tmp_path_factory.mktemp("e2e")
    s, w, d = tmp / "S", tmp / "W", tmp / "D"
    sim = ["simulate", "demo", "--subjects", "3", "--seed", "1", "--width", WIDTH, "--height", HEIGHT]
    assert cli([*sim, "--duration-s", "1", "--out", str(s)]) == 0
    sessions = sorted(str(p) for p in s.iterdir() if (p / "session.yaml").is_file())
    assert len(sessions) == 3
    # --lenient: 1 s takes at 640x360 break the protocol's 2 s at 1080p on purpose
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


def test_short_cpu_training_beats_the_mean_and_loffset_grows_with_distance(study, tmp_path, capsys):
    config = tmp_path / "e2e.yaml"
    from training import PRESETS

    config.write_text(yaml.safe_dump(PRESETS["small"] | {"epochs": 8, "threads": 1, "frame_stride": 1}))
    run = tmp_path / "run"
    train = ["train", str(study), "--split", "protocol", "--out", str(run)]
    assert cli([*train, "--config", str(config), "--device", "cpu"]) == 0
    assert cli(["evaluate", str(run), "--device", "cpu"]) == 0
    printed = capsys.readouterr().out
    assert "LOffset(i)" in printed and "position err m" in printed
    metrics = json.loads((run / "eval" / "metrics.json").read_text())
    vgg, mean = metrics["models"]["vgg16"], metrics["models"]["mean"]
    assert vgg["overall"]["position_error_m"] < mean["overall"]["position_error_m"]
    lo = [e["loffset_m"] for e in vgg["fields"]["D2"]["loffset"]]
    assert len(lo) == 3 and lo[-1] > lo[0], lo
    for name in ("predictions.parquet", "loffset.png", "poffset.png", "subjects.png", "report.txt"):
        assert (run / "eval" / name).is_file()
