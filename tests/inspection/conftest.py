"""Factory fixtures: a tiny real session folder (real H.264 videos) and a work dir beside it, written in
capture's exact Arrow schemas, labelled by labelling's real ``label_work_dir``.

The end-to-end test (test_pipeline.py) uses a simulated session through real ingest instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import simplejpeg

from capture.records import CROP_SCHEMA, TAKE_SCHEMA, planned_take_columns
from capture.session import Consent, SessionInfo, write_session_info, write_takes_table
from protocols import load_protocol, plan_takes

SESSION_ID = "S07-D2"
SUBJECT = "S07"
HEIGHT_M = 1.74
FRAMES = 12
W, H = 320, 180
CROP_PX = 64


def write_video(path: Path, frames: int = FRAMES, width: int = W, height: int = H, fps: int = 30) -> None:
    """A real H.264 clip: a grey gradient that moves a little with each frame."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.options = {"preset": "ultrafast"}
        yy, xx = np.mgrid[0:height, 0:width]
        for i in range(frames):
            # Grey only: the colours in a screenshot then come from the overlays, not the video.
            grey = (xx * 200 // width + yy * 40 // height + 3 * i) % 256
            img = np.stack([grey, grey, grey], -1)
            frame = av.VideoFrame.from_ndarray(img.astype(np.uint8), format="rgb24")
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)


def crop_jpeg(i: int, px: int = CROP_PX) -> bytes:
    img = np.full((px, px, 3), 60 + 10 * (i % 10), np.uint8)
    img[px // 2 - 3 : px // 2 + 3, px // 2 - 3 : px // 2 + 3] = 255
    return simplejpeg.encode_jpeg(img, quality=90, colorspace="RGB")


def rot_y(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


@dataclass(frozen=True)
class Fixture:
    session_dir: Path
    work_dir: Path
    take_ids: tuple[str, ...]
    take_rows: dict[str, dict[str, Any]]
    crops: dict[str, pa.Table]


def _fill(schema: pa.Schema, rows: list[dict[str, Any]]) -> pa.Table:
    cols = {f.name: [r.get(f.name) for r in rows] for f in schema}
    return pa.Table.from_pydict(cols, schema=schema)


def make_fixture(root: Path, n_takes: int = 2, frames: int = FRAMES, label: bool = True) -> Fixture:
    proto = load_protocol("demo")
    planned = plan_takes(proto, "D2")[:n_takes]
    session_dir = root / "sessions" / SESSION_ID
    work_dir = root / "work"
    info = SessionInfo(
        session_id=SESSION_ID,
        subject=SUBJECT,
        height_m=HEIGHT_M,
        field="D2",
        protocol_name="demo",
        protocol_version=proto.version,
        phone_model="test",
        calibration="calibration/camera.yaml",
        consent=Consent(True, "F-1", "2026-12-01"),
    )
    session_dir.mkdir(parents=True)
    write_session_info(session_dir, info)
    write_takes_table(session_dir, [(t.take_id, t.video_file, t.apriltag_file) for t in planned])
    rows: dict[str, dict[str, Any]] = {}
    crops: dict[str, pa.Table] = {}
    for k, t in enumerate(planned):
        write_video(session_dir / t.video_file, frames=frames)
        (session_dir / t.apriltag_file).parent.mkdir(parents=True, exist_ok=True)
        (session_dir / t.apriltag_file).write_bytes(crop_jpeg(k))
        x, z = proto.field_spec("D2").position_m(
            t.region_row, t.region_col, t.position, proto.grid, proto.positions
        )
        # The rear camera looks at the wall (-z in the world): camera z = world -z, y down = world -y.
        r_world = rot_y(10.0 * k) @ np.diag([1.0, -1.0, -1.0])
        row = planned_take_columns(proto, t, SESSION_ID, SUBJECT, HEIGHT_M) | {
            "video_sha256": "ab" * 32,
            "apriltag_sha256": "cd" * 32,
            "codec": "h264",
            "bit_depth": 8,
            "width": W,
            "height": H,
            "fps": 30.0,
            "variable_frame_rate": False,
            "duration_s": frames / 30,
            "rotation_deg": 0,
            "mirrored": False,
            "frame_count": frames,
            "phone_pose_ok": True,
            "phone_R_world": r_world.reshape(-1).tolist(),
            "phone_C_world_m": [x + 0.05, 1.45, z - 0.3],
            "phone_reprojection_px": 0.4,
            "phone_ambiguity_ratio": 9.0,
            "status": "ok",
            "ingest_version": "test",
        }
        rows[t.take_id] = row
        path = work_dir / "ingest" / "takes" / SESSION_ID / f"{t.take_id}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_fill(TAKE_SCHEMA, [row]), path)
        crop_rows = []
        for i in range(frames):
            for e, eye in enumerate(("left", "right")):
                blink = eye == "left" and i in (3, 4)
                crop_rows.append(
                    {
                        "take_id": t.take_id,
                        "session_id": SESSION_ID,
                        "frame_index": i,
                        "time_s": i / 30,
                        "eye": eye,
                        "face_found": True,
                        "face_score": 0.95,
                        "eye_in_frame": True,
                        "tracked": i % 2 == 1,
                        "iris_x_px": 130.0 + 60 * e + i,
                        "iris_y_px": 80.0,
                        "iris_radius_px": 9.0,
                        "inter_ocular_px": 60.0,
                        "openness": 0.1 if blink else 0.9,
                        "blink_score": 0.9 if blink else 0.05,
                        "crop_jpeg": crop_jpeg(i),
                        "crop_px": CROP_PX,
                        "crop_px_per_mm": 4.0,
                        "sharpness": 6.0,  # edge steepness in limbus radii (capture.measure): a sharp crop
                        "motion_blur": 0.1,
                        "exposure_over": 0.01,
                        "exposure_under": 0.05,
                        "mean_luma": 110.0 + i,
                        "spot_present": True,
                        "spot_area_px": 30.0 + i,
                        "spot_cx_px": 32.0,
                        "spot_cy_px": 30.0,
                        "spot_bbox": [28.0, 27.0, 36.0, 33.0],
                        "spot_under_lid": 0.0,
                        "spot_edge_cut": 0.0,
                        "spot_hidden": 0.0,
                        "edge_steepness": [6.0, 6.5, 7.0, 7.5],
                    }
                )
        table = _fill(CROP_SCHEMA, crop_rows)
        crops[t.take_id] = table
        cpath = work_dir / "ingest" / "crops" / SESSION_ID / f"{t.take_id}.parquet"
        cpath.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, cpath)
    if label:
        from labeling import label_work_dir

        label_work_dir(work_dir)
    return Fixture(session_dir, work_dir, tuple(t.take_id for t in planned), rows, crops)


@pytest.fixture
def tiny(tmp_path: Path) -> Fixture:
    """Two 12-frame 320x180 takes of the demo protocol, ingested (factory) and labelled (real labelling)."""
    return make_fixture(tmp_path)
