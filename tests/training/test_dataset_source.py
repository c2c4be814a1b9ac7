"""Training and evaluation through the real dataset package (dataset.CropStream) and the CLI, in-process."""

from __future__ import annotations

import json

import pyarrow.compute as pc
import pytest
import torch
import yaml

from ciskit.cli import main as cli
from training import DatasetSource, TrainingError, read_predictions
from training.train import CHECKPOINT

dataset = pytest.importorskip("dataset")
write_work_dir = pytest.importorskip("dataset.synthetic").write_work_dir


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ds")
    write_work_dir(tmp / "W", subjects=("S01", "S02", "S03"), frames=4, crop_px=32, seed=1)
    dataset.build_dataset(tmp / "W", tmp / "D")
    dataset.make_split(tmp / "D", "protocol")
    return tmp / "D"


@pytest.fixture
def config_file(tmp_path):
    path = tmp_path / "tiny.yaml"
    settings = {"epochs": 2, "input_px": 32, "width_multiplier": 0.125, "hidden": 32, "pool_px": 1}
    settings |= {"batch_size": 64, "num_workers": 0, "threads": 1, "lr": 1e-3}
    path.write_text(yaml.safe_dump(settings))
    return path


def test_dataset_source_serves_the_split_sides(dataset_root):
    src = DatasetSource(dataset_root, "protocol")
    split = dataset.read_split(dataset_root, "protocol")
    test_uids = set(split.filter(pc.equal(split["side"], "test"))["take_uid"].to_pylist())
    train, test = src.labels("train"), src.labels("test")
    assert train.num_rows > test.num_rows > 0
    crops = dataset.open_dataset(dataset_root).table(columns=["take_uid", "valid"])
    n_test_valid = sum(
        1 for u, v in zip(crops["take_uid"].to_pylist(), crops["valid"].to_pylist()) if v and u in test_uids
    )
    assert test.num_rows == n_test_valid
    assert set(test["take_id"].to_pylist()) <= {u.split("/", 1)[1] for u in test_uids}
    assert src.pose_region == (2, 2)
    rows = list(src.stream("test", shuffle=False, seed=0))
    assert len(rows) == test.num_rows and rows[0]["image"].dtype.name == "uint8"


def test_bad_dataset_or_split_is_named(tmp_path, dataset_root):
    with pytest.raises(TrainingError, match="not a ciskit dataset"):
        DatasetSource(tmp_path, "protocol")
    with pytest.raises(TrainingError, match=r"no split 'nope'; splits are \['protocol'\]"):
        DatasetSource(dataset_root, "nope")


def test_cli_trains_resumes_and_evaluates(tmp_path, dataset_root, config_file, capsys):
    run = tmp_path / "run"
    args = [
        "train",
        str(dataset_root),
        "--split",
        "protocol",
        "--out",
        str(run),
        "--config",
        str(config_file),
    ]
    assert cli([*args, "--epochs", "1"]) == 0
    printed = capsys.readouterr().out
    assert "epoch 1/1: loss" in printed and "trained 1/1 epochs" in printed
    assert cli(args) == 2  # the run exists
    assert "pass --resume" in capsys.readouterr().err
    # resume from the saved config with more epochs
    assert (
        cli(
            [
                "train",
                str(dataset_root),
                "--split",
                "protocol",
                "--out",
                str(run),
                "--resume",
                "--epochs",
                "2",
            ]
        )
        == 0
    )
    assert torch.load(run / CHECKPOINT, weights_only=True)["epoch"] == 2

    assert cli(["evaluate", str(run), "--threads", "1"]) == 0
    out = capsys.readouterr().out
    assert "LOffset(i)" in out and "POffset(p) in deg at R(2, 2)" in out and "spot_ridge" in out
    table = read_predictions(run / "eval" / "predictions.parquet")
    assert table.num_rows == DatasetSource(dataset_root, "protocol").labels("test").num_rows
    metrics = json.loads((run / "eval" / "metrics.json").read_text())
    assert metrics["pose_region"] == [2, 2]
    assert [e["row"] for e in metrics["models"]["vgg16"]["fields"]["D2"]["loffset"]] == [1, 2, 3]
