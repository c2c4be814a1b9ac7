"""Factory fixtures: work dirs written in capture's exact Arrow schemas (TAKE_SCHEMA, CROP_SCHEMA).

They test labelling's logic on rows whose measurements are set by the test; the end-to-end tests use real
simulated sessions through real ingest.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from capture.records import CROP_SCHEMA, TAKE_SCHEMA, planned_take_columns
from protocols import load_protocol, plan_takes

# Measurements of a clean crop: every reason well clear of the demo thresholds.
GOOD = {
    "face_found": True,
    "face_score": 0.95,
    "eye_in_frame": True,
    "tracked": False,
    "openness": 0.9,
    "blink_score": 0.05,
    "sharpness": 4.0,  # edge steepness of a sharp crop (demo sharpness_min 1.5)
    "motion_blur": 0.1,
    "exposure_over": 0.01,
    "exposure_under": 0.05,
    "mean_luma": 110.0,
    "spot_present": True,
    "spot_area_px": 60.0,
    "spot_cx_px": 60.0,
    "spot_cy_px": 60.0,
    "spot_bbox": [55.0, 55.0, 65.0, 65.0],
    "spot_under_lid": 0.0,
    "spot_edge_cut": 0.0,
    "spot_hidden": 0.0,
    "edge_steepness": [4.0, 4.4, 4.2, 4.6],
}


def crop_jpeg(value: int = 128, px: int = 64) -> bytes:
    img = np.full((px, px), value, np.uint8)
    cv2.circle(img, (px // 2, px // 2), px // 6, 255, -1)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def take_row(session_id: str, take_id: str, protocol: str = "demo", **over: Any) -> dict[str, Any]:
    proto = load_protocol(protocol)
    planned = {t.take_id: t for t in plan_takes(proto)}[take_id]
    row = planned_take_columns(proto, planned, session_id, session_id.split("-")[0], 1.72) | {
        "video_sha256": "ab" * 32,
        "apriltag_sha256": "cd" * 32,
        "codec": "h264",
        "bit_depth": 8,
        "width": 640,
        "height": 360,
        "fps": 30.0,
        "variable_frame_rate": False,
        "duration_s": 1.0,
        "rotation_deg": 0,
        "mirrored": False,
        "frame_count": 30,
        "phone_pose_ok": True,
        "phone_pose_reason": None,
        "phone_R_world": [1.0, 0, 0, 0, -1.0, 0, 0, 0, -1.0],
        "phone_C_world_m": [0.0, 1.3, 2.0],
        "phone_reprojection_px": 0.4,
        "phone_ambiguity_ratio": 8.0,
        "status": "ok",
        "error": None,
        "ingest_version": "test",
    }
    row.update(over)
    return row


def crop_rows(
    session_id: str, take_id: str, measurements: list[Mapping[str, Any]], fps: float = 30.0
) -> list[dict[str, Any]]:
    """One row per entry of ``measurements`` (overrides of GOOD), frames 0.. for the left eye then right."""
    rows = []
    for i, over in enumerate(measurements):
        m = {**GOOD, **over}
        frame = int(over.get("frame_index", i // 2))
        rows.append(
            {
                "take_id": take_id,
                "session_id": session_id,
                "frame_index": frame,
                "time_s": frame / fps,
                "eye": over.get("eye", ("left", "right")[i % 2]),
                "iris_x_px": 300.0,
                "iris_y_px": 180.0,
                "iris_radius_px": 12.0,
                "inter_ocular_px": 60.0,
                "crop_jpeg": crop_jpeg(int(40 + 4 * (i % 50))),
                "crop_px": 64,
                "crop_px_per_mm": 64 / (2 * 2.6 * 5.5),
                **{k: v for k, v in m.items() if k not in ("frame_index", "eye")},
            }
        )
    return rows


def write_rows(path: Path, rows: list[dict[str, Any]], schema: pa.Schema) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), path)


WorkDirFactory = Callable[..., Path]


@pytest.fixture
def make_work_dir(tmp_path: Path) -> WorkDirFactory:
    """``make_work_dir({take_id: [measurement overrides per crop]}, session_id=..., take_over=...)``."""

    def make(
        takes: Mapping[str, list[Mapping[str, Any]]],
        session_id: str = "S01-D2",
        take_over: Mapping[str, Mapping[str, Any]] | None = None,
        work: Path | None = None,
    ) -> Path:
        work = work or tmp_path / "work"
        for take_id, meas in takes.items():
            over = dict((take_over or {}).get(take_id, {}))
            write_rows(
                work / "ingest" / "takes" / session_id / f"{take_id}.parquet",
                [take_row(session_id, take_id, **over)],
                TAKE_SCHEMA,
            )
            if over.get("status", "ok") == "ok":
                write_rows(
                    work / "ingest" / "crops" / session_id / f"{take_id}.parquet",
                    crop_rows(session_id, take_id, meas),
                    CROP_SCHEMA,
                )
        return work

    return make


BAD = [
    {"sharpness": 0.1},
    {"openness": 0.1},
    {"spot_area_px": 2.0},
    {"spot_under_lid": 0.6},
    {"exposure_over": 0.5},
    {"exposure_under": 0.9},
    {"face_found": False, "face_score": None},
    {"eye_in_frame": False},
]


def phone_rotation(yaw_deg: float, pitch_deg: float) -> list[float]:
    """World-from-rear-camera R (row-major) of a phone whose camera axis points at the wall, turned a bit."""
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    axis = np.array([np.sin(y) * np.cos(p), np.sin(p), -np.cos(y) * np.cos(p)])
    x = np.cross([0.0, 1.0, 0.0], axis)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(axis, x), axis], axis=1).reshape(-1).tolist()


@pytest.fixture
def study_work_dir(tmp_path: Path) -> Path:
    return build_study(tmp_path / "study")


def build_study(work: Path) -> Path:
    """Two subjects of the demo protocol, all but the last 6 planned takes, 20 crops each; problems grow
    with the row (distance), spots shrink with it; one take in 20 without a phone pose."""
    rng = np.random.default_rng(0)
    proto = load_protocol("demo")
    for subj, height in (("S01", 1.62), ("S02", 1.81)):
        sess = f"{subj}-D2"
        for t in plan_takes(proto)[:-6]:
            meas = [
                dict(BAD[int(rng.integers(len(BAD)))])
                if rng.random() < 0.1 + 0.05 * t.region_row
                else {"spot_area_px": float(200 / t.region_row**2 * rng.uniform(0.8, 1.2))}
                for _ in range(20)
            ]
            over = {
                "height_m": height,
                "phone_R_world": phone_rotation(rng.normal(0, 4), rng.normal(0, 4)),
                "phone_pose_ok": bool(rng.random() > 0.05),
            }
            write_rows(
                work / "ingest" / "takes" / sess / f"{t.take_id}.parquet",
                [take_row(sess, t.take_id, **over)],
                TAKE_SCHEMA,
            )
            write_rows(
                work / "ingest" / "crops" / sess / f"{t.take_id}.parquet",
                crop_rows(sess, t.take_id, meas),
                CROP_SCHEMA,
            )
    return work
