"""training: the paper's VGG16 baseline, two simple baselines, the paper's metrics and figures.

Public face (torch is imported only when a name that needs it is first used, so ``import training`` stays
cheap for the CLI's error table):

* :class:`TrainConfig`, :func:`load_config`, :func:`save_config`, ``PRESETS`` (paper, small)
* :func:`train_model` (``training.train.main``; the submodule ``training.train`` keeps its name), :func:`train_one_epoch`, :func:`evaluate`, :func:`evaluate_run`
* :class:`CropSource`, :class:`DatasetSource`, :class:`TableSource`, :func:`make_loader`, :class:`Normalisation`
* :class:`CornealNet`, :func:`build_model`, :class:`MeanPredictor`, :class:`SpotRegressor`
* :func:`evaluate_predictions` and the predictions table (:func:`read_predictions`, :func:`predictions_schema`)
* :class:`TrainingError`
"""

from __future__ import annotations

import importlib
from typing import Any

from training.errors import TrainingError

_LAZY = {
    "TrainConfig": "training.config",
    "load_config": "training.config",
    "save_config": "training.config",
    "PRESETS": "training.config",
    "TARGETS": "training.columns",
    "LABEL_COLUMNS": "training.columns",
    "train_one_epoch": "training.train",
    "evaluate": "training.train",
    "TrainResult": "training.train",
    "FramePredictions": "training.train",
    "evaluate_run": "training.evaluation",
    "EvaluationResult": "training.evaluation",
    "report_lines": "training.evaluation",
    "CropSource": "training.data",
    "DatasetSource": "training.data",
    "TableSource": "training.data",
    "make_loader": "training.data",
    "Normalisation": "training.data",
    "CornealNet": "training.model",
    "build_model": "training.model",
    "MeanPredictor": "training.baselines",
    "SpotRegressor": "training.baselines",
    "MODEL_NAMES": "training.baselines",
    "evaluate_predictions": "training.metrics",
    "read_predictions": "training.predictions",
    "write_predictions": "training.predictions",
    "predictions_schema": "training.predictions",
}

__all__ = ["TrainingError", "train_model", *_LAZY]


def __getattr__(name: str) -> Any:
    if name == "train_model":
        return importlib.import_module("training.train").main
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'training' has no attribute {name!r}")
