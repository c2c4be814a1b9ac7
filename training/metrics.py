"""The paper's evaluation (section 4) on a predictions table, per model and per field.

* Est: frame predictions averaged per video, over its valid frames (both eyes).
* Pred(i, j, p): Est averaged over the videos (subjects) of region R(i, j) at pose p; GT likewise.
* LOffset(i): mean over the regions of grid row i (distance index to the highlight plane) of the floor-plane
  distance |GT - Pred| at the position pose; height offsets are reported beside it, not inside it.
* POffset(p): at the pose region, the angle between the orientation vectors of Pred and GT, with per-axis
  yaw and pitch offsets, against the paper's orientation angle of p.

Besides the paper's aggregate-then-compare figures, per-video errors (mean and std: the dispersion the
paper talks about) and per-subject errors are reported. Everything returned is plain JSON.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from protocols import pose_orientation_angle_deg
from training.columns import TARGETS

VIDEO_KEYS = ["field", "subject", "video_id", "take_id", "kind", "region_row", "region_col"]


def truth_col(target: str) -> str:
    return f"truth_{target}"


def pred_col(model: str, target: str) -> str:
    return f"pred_{model}_{target}"


def orientation_vectors(yaw_deg: np.ndarray, pitch_deg: np.ndarray) -> np.ndarray:
    """(N,) yaw, pitch -> (N, 3) unit forward vectors, R_y(yaw) R_x(pitch) (0, 0, -1) (protocols.schema)."""
    y, p = np.radians(np.asarray(yaw_deg, float)), np.radians(np.asarray(pitch_deg, float))
    return np.stack([-np.sin(y) * np.cos(p), np.sin(p), -np.cos(y) * np.cos(p)], axis=-1)


def angle_between_deg(
    yaw_a: np.ndarray, pitch_a: np.ndarray, yaw_b: np.ndarray, pitch_b: np.ndarray
) -> np.ndarray:
    """Angle in degrees between the orientation vectors of two poses, elementwise."""
    dot = np.sum(orientation_vectors(yaw_a, pitch_a) * orientation_vectors(yaw_b, pitch_b), axis=-1)
    return np.degrees(np.arccos(np.clip(dot, -1.0, 1.0)))


def video_estimates(pred: pd.DataFrame, model: str) -> pd.DataFrame:
    """Est: one row per video with mean truth, mean prediction and frame count."""
    cols = {truth_col(t): t for t in TARGETS} | {pred_col(model, t): f"pred_{t}" for t in TARGETS}
    missing = [c for c in cols if c not in pred.columns]
    if missing:
        raise KeyError(f"predictions lack columns {missing}")
    g = pred.groupby(VIDEO_KEYS, sort=True, observed=True)
    est = g[list(cols)].mean().rename(columns=cols)
    est["n_frames"] = g.size()
    est = est.reset_index()
    # Truth is one pose per take; rounding makes the group key exact whatever float32 did to it.
    est["pose_yaw_deg"] = est["yaw_deg"].round(3)
    est["pose_pitch_deg"] = est["pitch_deg"].round(3)
    est["position_error_m"] = np.hypot(
        est["pred_position_x_m"] - est["position_x_m"], est["pred_position_z_m"] - est["position_z_m"]
    )
    est["height_error_m"] = (est["pred_height_m"] - est["height_m"]).abs()
    est["pose_error_deg"] = angle_between_deg(
        est["pred_yaw_deg"], est["pred_pitch_deg"], est["yaw_deg"], est["pitch_deg"]
    )
    return est


def region_predictions(est: pd.DataFrame) -> pd.DataFrame:
    """Pred(i, j, p) and GT(i, j, p): video estimates averaged per field, region and pose."""
    keys = ["field", "region_row", "region_col", "pose_yaw_deg", "pose_pitch_deg"]
    values = [
        *TARGETS,
        *(f"pred_{t}" for t in TARGETS),
        "position_error_m",
        "height_error_m",
        "pose_error_deg",
    ]
    g = est.groupby(keys, sort=True, observed=True)
    reg = g[values].mean()
    reg["video_position_error_m_std"] = g["position_error_m"].std(ddof=0)
    reg["n_videos"] = g.size()
    reg = reg.reset_index()
    reg["offset_xz_m"] = np.hypot(
        reg["pred_position_x_m"] - reg["position_x_m"], reg["pred_position_z_m"] - reg["position_z_m"]
    )
    reg["offset_height_m"] = (reg["pred_height_m"] - reg["height_m"]).abs()
    reg["offset_pose_deg"] = angle_between_deg(
        reg["pred_yaw_deg"], reg["pred_pitch_deg"], reg["yaw_deg"], reg["pitch_deg"]
    )
    reg["offset_yaw_deg"] = (reg["pred_yaw_deg"] - reg["yaw_deg"]).abs()
    reg["offset_pitch_deg"] = (reg["pred_pitch_deg"] - reg["pitch_deg"]).abs()
    return reg


def find_pose_region(pred: pd.DataFrame) -> tuple[int, int] | None:
    """The region of the pose runs (protocol.runs.pose_region), read off the data; None without pose runs."""
    pose = pred[pred["kind"] == "pose"]
    if pose.empty:
        return None
    counts = pose.groupby(["region_row", "region_col"]).size()
    r, c = counts.idxmax()
    return int(r), int(c)


def loffset(
    reg: pd.DataFrame, est: pd.DataFrame, position_pose: tuple[float, float] = (0.0, 0.0)
) -> list[dict[str, Any]]:
    """LOffset(i) of one field: one entry per grid row, nearest the highlight first."""
    at = reg[(reg["pose_yaw_deg"] == position_pose[0]) & (reg["pose_pitch_deg"] == position_pose[1])]
    vids = est[est["kind"] == "position"]
    out = []
    for row, grp in at.groupby("region_row", sort=True):
        v = vids[vids["region_row"] == row]
        out.append(
            {
                "row": int(row),
                "distance_m": _f(grp["position_z_m"].mean()),
                "loffset_m": _f(grp["offset_xz_m"].mean()),
                "height_offset_m": _f(grp["offset_height_m"].mean()),
                "video_position_error_m_mean": _f(v["position_error_m"].mean()),
                "video_position_error_m_std": _f(v["position_error_m"].std(ddof=0)),
                "video_height_error_m_mean": _f(v["height_error_m"].mean()),
                "n_regions": int(len(grp)),
                "n_videos": int(len(v)),
            }
        )
    return out


def poffset(
    reg: pd.DataFrame, est: pd.DataFrame, pose_region: tuple[int, int] | None
) -> list[dict[str, Any]]:
    """POffset(p) of one field at the pose region, one entry per pose, by orientation angle."""
    if pose_region is None:
        return []
    r, c = pose_region
    at = reg[(reg["region_row"] == r) & (reg["region_col"] == c)]
    vids = est[(est["region_row"] == r) & (est["region_col"] == c)]
    out = []
    for _, row in at.iterrows():
        yaw, pitch = float(row["pose_yaw_deg"]), float(row["pose_pitch_deg"])
        v = vids[(vids["pose_yaw_deg"] == yaw) & (vids["pose_pitch_deg"] == pitch)]
        out.append(
            {
                "yaw_deg": yaw,
                "pitch_deg": pitch,
                "orientation_angle_deg": round(pose_orientation_angle_deg(yaw, pitch), 3),
                "poffset_deg": _f(row["offset_pose_deg"]),
                "yaw_offset_deg": _f(row["offset_yaw_deg"]),
                "pitch_offset_deg": _f(row["offset_pitch_deg"]),
                "video_pose_error_deg_mean": _f(v["pose_error_deg"].mean()),
                "video_pose_error_deg_std": _f(v["pose_error_deg"].std(ddof=0)),
                "n_videos": int(len(v)),
            }
        )
    return sorted(out, key=lambda e: (e["orientation_angle_deg"], e["yaw_deg"], e["pitch_deg"]))


def per_subject(est: pd.DataFrame) -> list[dict[str, Any]]:
    """Per-subject mean errors: position and height over position runs, pose over every video."""
    out = []
    for subject, grp in est.groupby("subject", sort=True):
        pos = grp[grp["kind"] == "position"]
        out.append(
            {
                "subject": str(subject),
                "position_error_m": _f(pos["position_error_m"].mean()),
                "height_error_m": _f(pos["height_error_m"].mean()),
                "pose_error_deg": _f(grp["pose_error_deg"].mean()),
                "n_videos": int(len(grp)),
            }
        )
    return out


def overall(pred: pd.DataFrame, est: pd.DataFrame, model: str) -> dict[str, Any]:
    """Whole-test-set figures: per-video means (position runs for position), and per-frame position error."""
    pos = est[est["kind"] == "position"]
    frame_pos = pred[pred["kind"] == "position"]
    frame_err = np.hypot(
        frame_pos[pred_col(model, "position_x_m")] - frame_pos[truth_col("position_x_m")],
        frame_pos[pred_col(model, "position_z_m")] - frame_pos[truth_col("position_z_m")],
    )
    return {
        "position_error_m": _f(pos["position_error_m"].mean()),
        "height_error_m": _f(pos["height_error_m"].mean()),
        "pose_error_deg": _f(est["pose_error_deg"].mean()),
        "frame_position_error_m": _f(frame_err.mean()),
        "n_videos": int(len(est)),
        "n_frames": int(len(pred)),
    }


def evaluate_predictions(
    pred: pd.DataFrame, models: list[str], pose_region: tuple[int, int] | None = None
) -> dict[str, Any]:
    """Every figure for every model, per field: {"pose_region", "models": {model: {"overall", "fields"}}}."""
    if pose_region is None:
        pose_region = find_pose_region(pred)
    result: dict[str, Any] = {"pose_region": list(pose_region) if pose_region else None, "models": {}}
    for model in models:
        est = video_estimates(pred, model)
        reg = region_predictions(est)
        fields = {}
        for fname in sorted(est["field"].unique()):
            e, r = est[est["field"] == fname], reg[reg["field"] == fname]
            fields[str(fname)] = {
                "loffset": loffset(r, e),
                "poffset": poffset(r, e, pose_region),
                "subjects": per_subject(e),
                "overall": overall(pred[pred["field"] == fname], e, model),
            }
        result["models"][model] = {"overall": overall(pred, est, model), "fields": fields}
    return result


def _f(x: Any) -> float | None:
    """JSON-safe float: NaN (an empty group) becomes null."""
    v = float(x)
    return None if math.isnan(v) else v
