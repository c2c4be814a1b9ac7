"""Column names the training stage reads and writes, and numpy views of them (no torch here)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow as pa

from training.errors import TrainingError

# What the model predicts, in this order everywhere (model outputs, normalisation, predictions table).
TARGETS = ("position_x_m", "position_z_m", "height_m", "yaw_deg", "pitch_deg")
# The highlight size, the model's second input beside the eye crop.
AUX = ("highlight_width_m", "highlight_height_m")
# Identify a crop and group it into videos, regions and poses.
KEYS = ("take_id", "video_id", "subject", "field", "kind", "region_row", "region_col", "frame_index", "eye")
# The measured spot, the spot-feature baseline's input (spot_bbox: x0, y0, x1, y1 in crop pixels).
SPOT = ("spot_area_px", "spot_cx_px", "spot_cy_px", "spot_bbox")
LABEL_COLUMNS = (*KEYS, *TARGETS, *AUX, *SPOT)
SIDES = ("train", "test")


def label_matrix(labels: pa.Table, columns: Sequence[str]) -> np.ndarray:
    """(N, len(columns)) float64 from a table's numeric columns."""
    missing = [c for c in columns if c not in labels.column_names]
    if missing:
        raise TrainingError(f"label table lacks columns {missing}")
    return np.stack(
        [labels.column(c).to_numpy(zero_copy_only=False).astype(np.float64) for c in columns], axis=1
    )


def spot_matrix(labels: pa.Table | dict[str, Any]) -> np.ndarray:
    """(N, 5) measured spot features: area, centroid x, y, bbox width, height (crop pixels; NaN if none)."""
    if isinstance(labels, pa.Table):
        return _spot_matrix_arrow(labels)
    area, cx, cy, bbox = (labels[c] for c in SPOT)
    out = np.full((len(area), 5), np.nan)
    for i in range(len(area)):
        out[i, :3] = num(area[i]), num(cx[i]), num(cy[i])
        b = bbox[i]
        if b is not None and len(b) == 4 and all(v is not None for v in b):
            out[i, 3] = float(b[2]) - float(b[0])
            out[i, 4] = float(b[3]) - float(b[1])
    return out


def _spot_matrix_arrow(labels: pa.Table) -> np.ndarray:
    # Vectorised: the baselines fit on millions of rows.
    missing = [c for c in SPOT if c not in labels.column_names]
    if missing:
        raise TrainingError(f"label table lacks columns {missing}")
    n = labels.num_rows
    out = np.full((n, 5), np.nan)
    for i, c in enumerate(SPOT[:3]):
        out[:, i] = labels.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
    bbox = labels.column("spot_bbox").combine_chunks()
    if pa.types.is_fixed_size_list(bbox.type) and bbox.type.list_size == 4:
        vals = bbox.values.slice(bbox.offset * 4, n * 4).to_numpy(zero_copy_only=False).astype(np.float64)
        box = vals.reshape(n, 4)
        if bbox.null_count:
            box[np.asarray(bbox.is_null())] = np.nan
    else:
        box = np.array(
            [b if b is not None and len(b) == 4 else [np.nan] * 4 for b in bbox.to_pylist()], dtype=float
        )
        box = box.reshape(n, 4)
    out[:, 3] = box[:, 2] - box[:, 0]
    out[:, 4] = box[:, 3] - box[:, 1]
    return out


def num(v: Any) -> float:
    return float("nan") if v is None else float(v)
