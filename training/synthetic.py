"""Synthetic crop tables for tests and benchmarks: a bright rectangle whose size and place are known
functions of where the subject stands, how tall they are and how they hold their head.

The spot's side shrinks as 1 / distance (a convex mirror), so, as in the paper, far rows are harder to
tell apart than near ones. Frames of one video jitter the spot (free eye rotation); two eyes per frame.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pyarrow as pa
import simplejpeg

from protocols import make_take_id

GRID = (3, 3)
REGION_SIDE_M = 0.9
GRID_NEAR_M = 0.6
POSITIONS = {"t1": (-0.25, -0.25), "t2": (0.25, -0.25), "t3": (0.0, 0.25), "centre": (0.0, 0.0)}
POSE_REGION = (2, 2)
POSE_YAWS = (-30.0, 30.0)
HIGHLIGHT_M = (1.30, 1.20)


def spot_geometry(
    x_m: float, z_m: float, height_m: float, yaw_deg: float, pitch_deg: float, px: int
) -> tuple[float, float, float, float]:
    """(cx, cy, w, h) of the spot in crop pixels: the known answer the models have to invert."""
    scale = px / 4.0
    w = scale * HIGHLIGHT_M[0] / z_m
    h = scale * HIGHLIGHT_M[1] / z_m
    cx = px / 2 + px * 0.18 * x_m / z_m + px * 0.004 * yaw_deg
    cy = px / 2 + px * 0.25 * (height_m - 1.5) / z_m - px * 0.004 * pitch_deg
    return cx, cy, w, h


def render(cx: float, cy: float, w: float, h: float, px: int, rng: np.random.Generator) -> np.ndarray:
    """A dark iris with a bright anti-aliased rectangle, uint8 px x px x 3."""
    ss = 4
    yy, xx = np.mgrid[0 : px * ss, 0 : px * ss] / ss
    inside = (np.abs(xx - cx) <= w / 2) & (np.abs(yy - cy) <= h / 2)
    grey = inside.reshape(px, ss, px, ss).mean(axis=(1, 3))
    img = 50 + 190 * grey + rng.normal(0, 4, (px, px))
    img = np.clip(img, 0, 255).astype(np.uint8)
    return np.repeat(img[:, :, None], 3, axis=2)


def make_crop_table(
    subjects: int = 3, frames: int = 4, px: int = 48, seed: int = 0, invalid_share: float = 0.05
) -> tuple[pa.Table, pa.Table]:
    """(crops, split): crops with an 'image' JPEG column and every label column; split (take_id, side)."""
    rng = np.random.default_rng(seed)
    takes = []
    for row in range(1, GRID[0] + 1):
        for col in range(1, GRID[1] + 1):
            for pos in POSITIONS:
                takes.append(("position", row, col, pos, 0.0, 0.0))
    for yaw in POSE_YAWS:
        for pos in POSITIONS:
            takes.append(("pose", *POSE_REGION, pos, yaw, 0.0))
    rows: dict[str, list] = {k: [] for k in COLUMNS}
    for s in range(subjects):
        subject = f"S{s + 1:02d}"
        height = 1.55 + 0.35 * s / max(1, subjects - 1)
        for kind, row, col, pos, yaw, pitch in takes:
            take_id = make_take_id("D2", row, col, pos, yaw, pitch)
            fx, fz = POSITIONS[pos]
            x = -GRID[1] * REGION_SIDE_M / 2 + (col - 0.5 + fx) * REGION_SIDE_M
            z = GRID_NEAR_M + (row - 0.5 + fz) * REGION_SIDE_M
            video_id = hashlib.sha256(f"{subject}/{take_id}".encode()).hexdigest()[:16]
            for frame in range(frames):
                for eye in ("left", "right"):
                    cx, cy, w, h = spot_geometry(x, z, height, yaw, pitch, px)
                    cx += rng.normal(0, 0.8) + (1.5 if eye == "left" else -1.5)
                    cy += rng.normal(0, 0.8)
                    img = render(cx, cy, w, h, px, rng)
                    vals = {
                        "image": simplejpeg.encode_jpeg(img, quality=92, colorspace="RGB"),
                        "take_id": take_id,
                        "video_id": video_id,
                        "subject": subject,
                        "field": "D2",
                        "kind": kind,
                        "region_row": row,
                        "region_col": col,
                        "frame_index": frame,
                        "eye": eye,
                        "position_x_m": x,
                        "position_z_m": z,
                        "height_m": height,
                        "yaw_deg": yaw,
                        "pitch_deg": pitch,
                        "highlight_width_m": HIGHLIGHT_M[0],
                        "highlight_height_m": HIGHLIGHT_M[1],
                        "highlight_area_m2": HIGHLIGHT_M[0] * HIGHLIGHT_M[1],
                        "spot_area_px": w * h * (1 + rng.normal(0, 0.03)),
                        "spot_cx_px": cx,
                        "spot_cy_px": cy,
                        "spot_bbox": [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2],
                        "split_role": "test" if pos == "centre" else "train",
                        "valid": bool(rng.random() >= invalid_share),
                    }
                    for k in COLUMNS:
                        rows[k].append(vals[k])
    crops = pa.table({k: pa.array(v, type=COLUMNS[k]) for k, v in rows.items()})
    ids = sorted({t for t in rows["take_id"]})
    split = pa.table({"take_id": ids, "side": ["test" if "-centre-" in t else "train" for t in ids]})
    return crops, split


COLUMNS = {
    "image": pa.binary(),
    "take_id": pa.string(),
    "video_id": pa.string(),
    "subject": pa.string(),
    "field": pa.string(),
    "kind": pa.string(),
    "region_row": pa.int16(),
    "region_col": pa.int16(),
    "frame_index": pa.int32(),
    "eye": pa.string(),
    "position_x_m": pa.float32(),
    "position_z_m": pa.float32(),
    "height_m": pa.float32(),
    "yaw_deg": pa.float32(),
    "pitch_deg": pa.float32(),
    "highlight_width_m": pa.float32(),
    "highlight_height_m": pa.float32(),
    "highlight_area_m2": pa.float32(),
    "spot_area_px": pa.float32(),
    "spot_cx_px": pa.float32(),
    "spot_cy_px": pa.float32(),
    "spot_bbox": pa.list_(pa.float32(), 4),
    "split_role": pa.string(),
    "valid": pa.bool_(),
}
