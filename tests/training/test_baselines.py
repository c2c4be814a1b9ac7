from __future__ import annotations

import numpy as np
import pytest

from training import MeanPredictor, SpotRegressor, TrainingError
from training.baselines import baselines_from_dict, baselines_to_dict, fit_baselines
from training.columns import AUX, TARGETS, label_matrix, spot_matrix


def _rmse(a, b):
    return np.sqrt(np.mean((a - b) ** 2, axis=0))


def test_spot_regressor_recovers_distance_far_better_than_the_mean(source):
    train, test = source.labels("train"), source.labels("test")
    models = fit_baselines(train, ridge_alpha=1.0)
    spot, aux, truth = spot_matrix(test), label_matrix(test, AUX), label_matrix(test, TARGETS)
    mean_err = _rmse(models["mean"].predict(spot, aux), truth)
    ridge_err = _rmse(models["spot_ridge"].predict(spot, aux), truth)
    z = TARGETS.index("position_z_m")
    x = TARGETS.index("position_x_m")
    assert ridge_err[z] < 0.3 * mean_err[z]
    assert ridge_err[x] < 0.8 * mean_err[x]  # x hides behind the unknown eye offset and yaw
    # the mean predictor predicts the training mean, whatever the input
    assert np.allclose(models["mean"].predict(spot, aux), label_matrix(train, TARGETS).mean(axis=0))


def test_baselines_round_trip_through_json_state(source):
    train, test = source.labels("train"), source.labels("test")
    models = fit_baselines(train, ridge_alpha=0.5)
    again = baselines_from_dict(baselines_to_dict(models))
    spot, aux = spot_matrix(test), label_matrix(test, AUX)
    for name in models:
        assert np.array_equal(models[name].predict(spot, aux), again[name].predict(spot, aux))


def test_missing_spot_measurements_do_not_poison_predictions(source):
    train, test = source.labels("train"), source.labels("test")
    model = SpotRegressor().fit(train)
    spot = spot_matrix(test)
    spot[:5] = np.nan
    pred = model.predict(spot, label_matrix(test, AUX))
    assert np.isfinite(pred).all()


def test_unfitted_and_empty_are_errors(source):
    empty = source.labels("train").slice(0, 0)
    with pytest.raises(TrainingError, match="no training rows"):
        MeanPredictor().fit(empty)
    with pytest.raises(TrainingError, match="no training rows"):
        SpotRegressor().fit(empty)
    with pytest.raises(TrainingError, match="before fit"):
        SpotRegressor().predict(np.zeros((1, 5)), np.ones((1, 2)))


def test_spot_matrix_from_arrow_matches_row_by_row(source):
    import pyarrow as pa

    labels = source.labels("test").slice(3, 40)
    rows = {c: labels.column(c).to_pylist() for c in labels.column_names}
    assert np.array_equal(spot_matrix(labels), spot_matrix(rows), equal_nan=True)
    with_null = pa.table(
        {
            "spot_area_px": pa.array([None, 4.0], pa.float32()),
            "spot_cx_px": [1.0, 2.0],
            "spot_cy_px": [3.0, 4.0],
            "spot_bbox": pa.array([None, [1, 1, 3, 2]], pa.list_(pa.float32(), 4)),
        }
    )
    got = spot_matrix(with_null)
    assert np.isnan(got[0, [0, 3, 4]]).all() and got[1].tolist() == [4.0, 2.0, 4.0, 2.0, 1.0]


def test_baselines_fit_on_a_seeded_sample(source):
    from training.train import sample_rows

    train = source.labels("train")
    a, b = sample_rows(train, 100, seed=0), sample_rows(train, 100, seed=0)
    assert a.num_rows == 100 and a.equals(b) and not a.equals(sample_rows(train, 100, seed=1))
    assert sample_rows(train, 10**9, seed=0) is train
