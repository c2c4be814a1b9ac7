"""Two baselines every evaluation reports beside VGG16.

* :class:`MeanPredictor`: the training side's mean of every target, whatever the input. A model that does
  not beat it has learnt nothing from the eye.
* :class:`SpotRegressor`: ridge regression on the measured spot (area, centroid, bounding-box shape) and the
  highlight size, with second-order terms, so ``log area ~ -1.8 log distance`` is within its reach. It tells
  how much of what VGG16 learns is already in a handful of spot measurements.

Both fit in closed form with numpy in well under a second and serialise to plain JSON.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa

from training.columns import AUX, TARGETS, label_matrix, spot_matrix
from training.errors import TrainingError

MODEL_NAMES = ("vgg16", "mean", "spot_ridge")


class MeanPredictor:
    """Predicts the training mean of each target."""

    name = "mean"

    def __init__(self, mean: np.ndarray | None = None):
        self.mean = None if mean is None else np.asarray(mean, dtype=np.float64)

    def fit(self, labels: pa.Table) -> MeanPredictor:
        if labels.num_rows == 0:
            raise TrainingError("mean predictor: no training rows")
        self.mean = label_matrix(labels, TARGETS).mean(axis=0)
        return self

    def predict(self, spot: np.ndarray, aux: np.ndarray) -> np.ndarray:
        """(N, 5) spot features, (N, 2) highlight size -> (N, 5) predictions."""
        if self.mean is None:
            raise TrainingError("mean predictor used before fit")
        return np.tile(self.mean, (len(spot), 1))

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "mean": [] if self.mean is None else self.mean.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MeanPredictor:
        return cls(np.asarray(d["mean"]))


def spot_features(spot: np.ndarray, aux: np.ndarray) -> np.ndarray:
    """(N, 5) spot [area, cx, cy, w, h] and (N, 2) highlight size -> (N, 9) raw features (NaN kept)."""
    area, cx, cy, w, h = (spot[:, i] for i in range(5))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.stack(
            [
                np.log1p(area),
                cx,
                cy,
                np.log1p(w),
                np.log1p(h),
                w / np.maximum(h, 1e-6),
                np.log(np.maximum(aux[:, 0], 1e-6)),
                np.log(np.maximum(aux[:, 1], 1e-6)),
                np.isnan(area).astype(np.float64),
            ],
            axis=1,
        )


class SpotRegressor:
    """Ridge regression on standardised spot features and their pairwise products."""

    name = "spot_ridge"

    def __init__(self, alpha: float = 1.0):
        self.alpha = float(alpha)
        self.feat_mean: np.ndarray | None = None
        self.feat_std: np.ndarray | None = None
        self.coef: np.ndarray | None = None  # (F, 5)
        self.intercept: np.ndarray | None = None  # (5,)

    def _design(self, spot: np.ndarray, aux: np.ndarray) -> np.ndarray:
        assert self.feat_mean is not None and self.feat_std is not None
        z = (spot_features(spot, aux) - self.feat_mean) / self.feat_std
        z = np.where(np.isfinite(z), z, 0.0)  # a missing measurement sits at the training mean
        iu = np.triu_indices(z.shape[1])
        quad = (z[:, :, None] * z[:, None, :])[:, iu[0], iu[1]]
        return np.concatenate([z, quad], axis=1)

    def fit(self, labels: pa.Table) -> SpotRegressor:
        if labels.num_rows == 0:
            raise TrainingError("spot regressor: no training rows")
        spot, aux = spot_matrix(labels), label_matrix(labels, AUX)
        y = label_matrix(labels, TARGETS)
        f = spot_features(spot, aux)
        self.feat_mean = np.nanmean(np.where(np.isfinite(f), f, np.nan), axis=0)
        self.feat_mean = np.where(np.isfinite(self.feat_mean), self.feat_mean, 0.0)
        std = np.nanstd(np.where(np.isfinite(f), f, np.nan), axis=0)
        self.feat_std = np.where(np.isfinite(std) & (std > 1e-9), std, 1.0)
        x = self._design(spot, aux)
        x_mean, y_mean = x.mean(axis=0), y.mean(axis=0)
        xc, yc = x - x_mean, y - y_mean
        gram = xc.T @ xc + self.alpha * np.eye(x.shape[1])
        self.coef = np.linalg.solve(gram, xc.T @ yc)
        self.intercept = y_mean - x_mean @ self.coef
        return self

    def predict(self, spot: np.ndarray, aux: np.ndarray) -> np.ndarray:
        """(N, 5) spot features, (N, 2) highlight size -> (N, 5) predictions."""
        if self.coef is None or self.intercept is None:
            raise TrainingError("spot regressor used before fit")
        return self._design(spot, aux) @ self.coef + self.intercept

    def to_dict(self) -> dict[str, Any]:
        def lst(a: np.ndarray | None) -> list[Any]:
            return [] if a is None else a.tolist()

        return {
            "name": self.name,
            "alpha": self.alpha,
            "feat_mean": lst(self.feat_mean),
            "feat_std": lst(self.feat_std),
            "coef": lst(self.coef),
            "intercept": lst(self.intercept),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SpotRegressor:
        r = cls(d["alpha"])
        r.feat_mean, r.feat_std = np.asarray(d["feat_mean"]), np.asarray(d["feat_std"])
        r.coef, r.intercept = np.asarray(d["coef"]), np.asarray(d["intercept"])
        return r


def fit_baselines(labels: pa.Table, ridge_alpha: float) -> dict[str, MeanPredictor | SpotRegressor]:
    """Both baselines fitted on the training side's labels."""
    return {"mean": MeanPredictor().fit(labels), "spot_ridge": SpotRegressor(ridge_alpha).fit(labels)}


def baselines_to_dict(models: dict[str, MeanPredictor | SpotRegressor]) -> dict[str, Any]:
    return {name: m.to_dict() for name, m in models.items()}


def baselines_from_dict(d: dict[str, Any]) -> dict[str, MeanPredictor | SpotRegressor]:
    out: dict[str, MeanPredictor | SpotRegressor] = {}
    for name, state in d.items():
        out[name] = (
            MeanPredictor.from_dict(state) if state["name"] == "mean" else SpotRegressor.from_dict(state)
        )
    return out
