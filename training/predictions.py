"""The predictions table: one row per test crop, its keys, truth, and every model's prediction.

Written as Parquet beside each evaluation (``eval/predictions.parquet``) for the inspection stage.
Columns: take_id, video_id, subject, field, kind, region_row, region_col, frame_index, eye,
``truth_<target>`` and ``pred_<model>_<target>`` for target in training.data.TARGETS (metres, degrees).
The schema metadata holds the format version and the model names.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from protocols import atomic_path
from training.columns import KEYS, TARGETS
from training.errors import TrainingError
from training.metrics import pred_col, truth_col

PREDICTIONS_VERSION = 1
_KEY_TYPES = {
    "take_id": pa.string(),
    "video_id": pa.string(),
    "subject": pa.string(),
    "field": pa.string(),
    "kind": pa.string(),
    "region_row": pa.int16(),
    "region_col": pa.int16(),
    "frame_index": pa.int32(),
    "eye": pa.string(),
}


def predictions_schema(models: Sequence[str]) -> pa.Schema:
    """The table's schema for these model names (in this order)."""
    fields = [pa.field(k, _KEY_TYPES[k], nullable=False) for k in KEYS]
    fields += [pa.field(truth_col(t), pa.float32(), nullable=False) for t in TARGETS]
    fields += [pa.field(pred_col(m, t), pa.float32(), nullable=False) for m in models for t in TARGETS]
    meta = {
        "ciskit.predictions.version": str(PREDICTIONS_VERSION),
        "ciskit.predictions.models": ",".join(models),
    }
    return pa.schema(fields, metadata=meta)


def build_predictions(
    keys: Mapping[str, Sequence[Any]], truth: np.ndarray, preds: Mapping[str, np.ndarray]
) -> pa.Table:
    """keys: column -> N values; truth (N, 5); preds: model -> (N, 5), all in TARGETS order."""
    n = len(truth)
    for name, p in preds.items():
        if p.shape != (n, len(TARGETS)):
            raise TrainingError(f"predictions of {name}: shape {p.shape}, expected {(n, len(TARGETS))}")
    schema = predictions_schema(list(preds))
    cols: dict[str, Any] = {k: keys[k] for k in KEYS}
    cols |= {truth_col(t): truth[:, i] for i, t in enumerate(TARGETS)}
    cols |= {pred_col(m, t): p[:, i] for m, p in preds.items() for i, t in enumerate(TARGETS)}
    arrays = [pa.array(cols[f.name], type=f.type) for f in schema]
    return pa.Table.from_arrays(arrays, schema=schema)


def write_predictions(table: pa.Table, path: Path) -> None:
    """Parquet, written atomically."""
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, row_group_size=64_000)


def read_predictions(path: Path) -> pa.Table:
    """Read and check a predictions file; errors name the file and what is wrong."""
    if not Path(path).is_file():
        raise TrainingError(f"{path}: predictions file not found")
    table = pq.read_table(path)
    meta = table.schema.metadata or {}
    version = meta.get(b"ciskit.predictions.version")
    if version is None:
        raise TrainingError(f"{path}: not a ciskit predictions table (no version in its schema metadata)")
    if int(version) > PREDICTIONS_VERSION:
        raise TrainingError(f"{path}: predictions version {int(version)} is newer than {PREDICTIONS_VERSION}")
    expected = predictions_schema(prediction_models(table))
    if not table.schema.equals(expected, check_metadata=False):
        raise TrainingError(f"{path}: columns differ from the predictions schema: {table.schema.names}")
    return table


def prediction_models(table: pa.Table) -> list[str]:
    """Model names of a predictions table, in column order."""
    raw = (table.schema.metadata or {}).get(b"ciskit.predictions.models", b"")
    return [m for m in raw.decode().split(",") if m]
