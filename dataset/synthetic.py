"""Synthetic work dirs for tests and benchmarks: rows in ingest's and labelling's exact schemas.

Not a simulator: the crops are small drawn eyes (sclera, iris, pupil, a bright rectangular spot that shrinks
with distance) encoded as real JPEG, and the labels follow the protocol's geometry, so every column the
dataset stores has a plausible, known value. Images are drawn once per (row, yaw, pitch, variant) and
reused, which makes 100k-crop work dirs quick to write.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import simplejpeg

from capture.records import CROP_SCHEMA, ERROR_SCHEMA, TAKE_SCHEMA, planned_take_columns
from labeling import LABEL_SCHEMA, REASONS
from protocols import PlannedTake, Protocol, load_protocol, plan_takes


@dataclass(frozen=True)
class SyntheticWorkDir:
    """What :func:`write_work_dir` wrote: the folder, its sessions and its row counts."""

    root: Path
    protocol: Protocol
    sessions: tuple[str, ...]
    takes: int
    crops: int
    valid: int
    failed_takes: int
    unlabelled_takes: int


def eye_image(px: int, spot_side_px: float, yaw_deg: float, variant: int) -> np.ndarray:
    """A px x px x 3 uint8 eye: skin, sclera, iris, pupil and the highlight's reflection."""
    yy, xx = np.mgrid[0:px, 0:px].astype(np.float32)
    c = (px - 1) / 2
    img = np.empty((px, px, 3), np.float32)
    img[:] = (170, 120, 100)
    sclera = ((xx - c) / (0.48 * px)) ** 2 + ((yy - c) / (0.28 * px)) ** 2 <= 1
    img[sclera] = (225, 222, 215)
    ix = c - yaw_deg / 90 * 0.15 * px + (variant % 3 - 1)
    r = np.hypot(xx - ix, yy - c)
    img[r <= 0.25 * px] = (90, 60, 35)
    img[r <= 0.1 * px] = (15, 12, 10)
    h = max(spot_side_px / 2, 0.5)
    spot = (np.abs(xx - ix + 0.05 * px) <= h) & (np.abs(yy - c + 0.05 * px) <= 0.8 * h)
    img[spot] = (250, 250, 250)
    return img.clip(0, 255).astype(np.uint8)


def _hex(*parts: Any) -> str:
    return hashlib.sha256("/".join(map(str, parts)).encode()).hexdigest()


def write_work_dir(
    root: str | Path,
    *,
    protocol: str = "demo",
    subjects: tuple[str, ...] = ("S01",),
    fields: tuple[str, ...] | None = None,
    frames: int = 4,
    crop_px: int = 32,
    max_takes: int | None = None,
    take_filter: Callable[[PlannedTake], bool] | None = None,
    failed_takes: int = 0,
    unlabelled_takes: int = 0,
    valid_fraction: float = 0.8,
    missing_crop_every: int = 0,
    seed: int = 0,
) -> SyntheticWorkDir:
    """Write ``root/ingest/{takes,crops,errors}/<session>/`` and ``root/labels/<session>/`` for every
    subject x field (session id ``<subject>-<field>``), ``frames`` frames x 2 eyes per take.

    The first ``failed_takes`` takes of each session fail in ingest (an error row, no crops); the next
    ``unlabelled_takes`` have crops but no labels. ``take_filter`` and ``max_takes`` pick planned takes.
    With ``missing_crop_every=k`` every k-th row of a take has no crop (eye out of frame, invalid).
    """
    root = Path(root)
    proto = load_protocol(protocol)
    rng = np.random.default_rng(seed)
    pool: dict[tuple[int, float, float, int], bytes] = {}
    sessions, n_takes, n_crops, n_valid, n_failed, n_unlabelled = [], 0, 0, 0, 0, 0
    for subject in subjects:
        height = float(rng.uniform(*proto.subject_heights_m))
        for fname in fields or tuple(proto.fields):
            sid = f"{subject}-{fname}"
            sessions.append(sid)
            plan = [t for t in plan_takes(proto, fname) if take_filter is None or take_filter(t)]
            if max_takes is not None:
                plan = plan[:max_takes]
            for i, take in enumerate(plan):
                failed = i < failed_takes
                take_row = _take_row(proto, sid, subject, height, take, failed)
                _write(root / "ingest/takes" / sid / f"{take.take_id}.parquet", [take_row], TAKE_SCHEMA)
                n_takes += 1
                if failed:
                    n_failed += 1
                    err = {
                        "session": sid,
                        "take_id": take.take_id,
                        "stage": "decode",
                        "path": take.video_file,
                        "reason": "decode_failed",
                        "message": f"{take.video_file}: synthetic decode failure",
                        "fatal": True,
                        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                    }
                    _write(root / "ingest/errors" / sid / f"{take.take_id}.parquet", [err], ERROR_SCHEMA)
                    continue
                crops, labels = _crop_rows(
                    proto,
                    sid,
                    subject,
                    height,
                    take_row,
                    take,
                    frames,
                    crop_px,
                    valid_fraction,
                    missing_crop_every,
                    rng,
                    pool,
                )
                pq.write_table(
                    pa.table(crops, schema=CROP_SCHEMA),
                    _mk(root / "ingest/crops" / sid / f"{take.take_id}.parquet"),
                )
                n_crops += len(crops["frame_index"])
                if i < failed_takes + unlabelled_takes:
                    n_unlabelled += 1
                    continue
                n_valid += int(np.sum(labels["valid"]))
                pq.write_table(
                    pa.table(labels, schema=LABEL_SCHEMA),
                    _mk(root / "labels" / sid / f"{take.take_id}.parquet"),
                )
    return SyntheticWorkDir(root, proto, tuple(sessions), n_takes, n_crops, n_valid, n_failed, n_unlabelled)


def _mk(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _write(path: Path, rows: list[dict[str, Any]], schema: pa.Schema) -> None:
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), _mk(path))


def _take_row(
    proto: Protocol, sid: str, subject: str, height: float, take: PlannedTake, failed: bool
) -> dict[str, Any]:
    row: dict[str, Any] = {f.name: None for f in TAKE_SCHEMA}
    row.update(planned_take_columns(proto, take, sid, subject, height))
    row.update(
        video_sha256=_hex("video", sid, take.take_id),
        apriltag_sha256=_hex("tag", sid, take.take_id),
        phone_pose_ok=not failed,
        status="failed" if failed else "ok",
        error="synthetic decode failure" if failed else None,
        ingest_version="synthetic",
    )
    if not failed:
        row.update(codec="h264", bit_depth=8, width=640, height=360, fps=proto.take.fps)
        row.update(variable_frame_rate=False, duration_s=proto.take.min_duration_s, rotation_deg=0)
        row.update(mirrored=False)
        row.update(frame_count=int(proto.take.fps * proto.take.min_duration_s))
    return row


def _crop_rows(
    proto: Protocol,
    sid: str,
    subject: str,
    height: float,
    take_row: dict[str, Any],
    take: PlannedTake,
    frames: int,
    crop_px: int,
    valid_fraction: float,
    missing_crop_every: int,
    rng: np.random.Generator,
    pool: dict[tuple[int, float, float, int], bytes],
) -> tuple[dict[str, Any], dict[str, Any]]:
    fspec = proto.field_spec(take.field)
    x_m, z_m = fspec.position_m(take.region_row, take.region_col, take.position, proto.grid, proto.positions)
    cx_m, cz_m = fspec.region_centre_m(take.region_row, take.region_col, proto.grid)
    n = frames * 2
    frame = np.repeat(np.arange(frames, dtype=np.int32), 2)
    eye = np.tile(np.array(["left", "right"], dtype=object), frames)
    # the spot's side falls roughly as distance^-0.9 (area as D^-1.8: NOTES)
    side = 0.3 * crop_px * (z_m / fspec.grid_near_m) ** -0.9 * np.cos(np.radians(take.yaw_deg))
    images: list[bytes | None] = []
    for f in frame:
        key = (take.region_row, take.yaw_deg, take.pitch_deg, int(f) % 4)
        if key not in pool:
            pool[key] = simplejpeg.encode_jpeg(eye_image(crop_px, side, take.yaw_deg, key[3]), quality=85)
        images.append(pool[key])
    valid = rng.random(n) < valid_fraction
    reason_pick = rng.integers(0, 4, n)
    reasons = [[] if v else [REASONS[k]] for v, k in zip(valid, reason_pick)]
    missing = np.zeros(n, bool)
    if missing_crop_every:
        missing = np.arange(n) % missing_crop_every == missing_crop_every - 1
        valid &= ~missing
        reasons = [["eye_out_of_frame"] if m else r for m, r in zip(missing, reasons)]
        images = [None if m else b for m, b in zip(missing, images)]
    area = np.float32(side * side * 0.8) + rng.normal(0, 0.5, n).astype(np.float32)
    time_s = frame / proto.take.fps
    crops: dict[str, Any] = {
        "take_id": [take.take_id] * n,
        "session_id": [sid] * n,
        "frame_index": frame,
        "time_s": time_s,
        "eye": eye,
        "face_found": np.ones(n, bool),
        "face_score": np.full(n, 0.95, np.float32),
        "eye_in_frame": ~missing,
        "tracked": frame % 5 != 0,
        "iris_x_px": np.where(eye == "left", 380.0, 260.0).astype(np.float32),
        "iris_y_px": np.full(n, 170.0, np.float32),
        "iris_radius_px": np.full(n, 6.0, np.float32),
        "inter_ocular_px": np.full(n, 120.0, np.float32),
        "openness": rng.uniform(0.6, 1.0, n).astype(np.float32),
        "blink_score": rng.uniform(0, 0.2, n).astype(np.float32),
        "iris_fitted": [None] * n,  # a 6 px iris is too small for the limbus fit (capture.eyes)
        "crop_jpeg": images,
        "crop_px": np.full(n, crop_px, np.int16),
        "crop_px_per_mm": np.full(n, crop_px / (2 * 2.6 * 5.5), np.float32),
        "sharpness": rng.uniform(0.4, 1, n).astype(np.float32),
        "motion_blur": rng.uniform(0, 0.5, n).astype(np.float32),
        "exposure_over": np.zeros(n, np.float32),
        "exposure_under": np.zeros(n, np.float32),
        "mean_luma": np.full(n, 120.0, np.float32),
        "spot_present": np.ones(n, bool),
        "spot_area_px": area,
        "spot_cx_px": np.full(n, crop_px / 2, np.float32),
        "spot_cy_px": np.full(n, crop_px / 2, np.float32),
        "spot_bbox": [[0.0, 0.0, float(side), float(side)]] * n,
        "spot_under_lid": np.zeros(n, np.float32),
        "spot_edge_cut": np.zeros(n, np.float32),
        "spot_hidden": np.zeros(n, np.float32),
        "edge_steepness": [[4.0, 4.0, 4.0, 4.0]] * n,
    }
    hl = fspec.highlight
    labels: dict[str, Any] = {
        "take_id": [take.take_id] * n,
        "frame_index": frame,
        "eye": eye,
        "crop_id": [f"{sid}/{take.take_id}/{f}/{e}" for f, e in zip(frame, eye)],
        "session_id": [sid] * n,
        "video_id": [take_row["video_sha256"][:16]] * n,
        "subject": [subject] * n,
        "height_m": np.full(n, height, np.float32),
        "field": [take.field] * n,
        "highlight_width_m": np.full(n, hl.width_m, np.float32),
        "highlight_height_m": np.full(n, hl.height_m, np.float32),
        "highlight_area_m2": np.full(n, hl.area_m2, np.float32),
        "kind": [take.kind] * n,
        "region_row": np.full(n, take.region_row, np.int16),
        "region_col": np.full(n, take.region_col, np.int16),
        "region_centre_x_m": np.full(n, cx_m, np.float32),
        "region_centre_z_m": np.full(n, cz_m, np.float32),
        "position": [take.position] * n,
        "position_x_m": np.full(n, x_m, np.float32),
        "position_z_m": np.full(n, z_m, np.float32),
        "yaw_deg": np.full(n, take.yaw_deg, np.float32),
        "pitch_deg": np.full(n, take.pitch_deg, np.float32),
        "roll_deg": np.full(n, proto.poses.roll_deg, np.float32),
        "time_s": time_s,
        "split_role": [proto.positions.split_role(take.position)] * n,
        "valid": valid,
        "reasons": reasons,
        **{f"score_{r}": np.where([r in rs for rs in reasons], 0.9, 0.1).astype(np.float32) for r in REASONS},
        "thresholds_sha256": [_hex("thresholds", proto.ref)[:64]] * n,
    }
    return crops, labels
