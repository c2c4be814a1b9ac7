from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from training import TrainingError, read_predictions, write_predictions
from training.predictions import build_predictions, prediction_models


def _keys(n):
    return {
        "take_id": [f"D2-r1c{i % 3 + 1}-centre-y+00-p+00" for i in range(n)],
        "video_id": ["v"] * n,
        "subject": ["S01"] * n,
        "field": ["D2"] * n,
        "kind": ["position"] * n,
        "region_row": [1] * n,
        "region_col": [i % 3 + 1 for i in range(n)],
        "frame_index": list(range(n)),
        "eye": ["left"] * n,
    }


@pytest.mark.parametrize("n", [0, 1, 7])
def test_predictions_round_trip(tmp_path, n):
    rng = np.random.default_rng(0)
    truth = rng.normal(size=(n, 5))
    preds = {"vgg16": rng.normal(size=(n, 5)), "mean": np.zeros((n, 5))}
    table = build_predictions(_keys(n), truth, preds)
    path = tmp_path / "p.parquet"
    write_predictions(table, path)
    back = read_predictions(path)
    assert back.equals(table)
    assert prediction_models(back) == ["vgg16", "mean"]
    assert back.column("pred_vgg16_yaw_deg").to_numpy() == pytest.approx(
        preds["vgg16"][:, 3].astype(np.float32)
    )
    assert not list(tmp_path.glob(".*"))  # no temporary left beside it


def test_shape_mismatch_and_foreign_files_are_refused(tmp_path):
    with pytest.raises(TrainingError, match="shape"):
        build_predictions(_keys(3), np.zeros((3, 5)), {"vgg16": np.zeros((2, 5))})
    pq.write_table(pa.table({"a": [1]}), tmp_path / "other.parquet")
    with pytest.raises(TrainingError, match="not a ciskit predictions table"):
        read_predictions(tmp_path / "other.parquet")
    with pytest.raises(TrainingError, match="not found"):
        read_predictions(tmp_path / "absent.parquet")
