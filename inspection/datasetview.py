"""The dataset in Rerun: crops per region and per pose, and sample crops of each, per field.

Entities (under ``dataset/<field>/``): ``room`` (as in a session recording) with its regions coloured by
crop count (labels: count and valid share); ``per_pose`` (a bar per pose, in the
protocol's pose order); ``counts`` (markdown tables); ``samples_by_region`` and ``samples_by_pose``
(mosaics of valid sample crops laid out like the floor grid and the yaw x pitch grid, one mosaic per step
of the ``sample`` timeline).

Counts read only key columns; sample images are read for the few chosen crops only (by take and frame),
so the recording of a full dataset stays a few megabytes.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import rerun as rr

from inspection.blueprint import dataset_blueprint
from inspection.recording import InspectionError, recording_file
from inspection.room import log_room
from inspection.session import RecordSummary
from protocols import Protocol, load_protocol, shipped_protocols

log = logging.getLogger(__name__)

INFO_FILE = Path("meta") / "info.json"
COUNT_KEYS = ["field", "region_row", "region_col", "yaw_deg", "pitch_deg", "valid"]
SAMPLE_KEYS = [
    "field",
    "region_row",
    "region_col",
    "yaw_deg",
    "pitch_deg",
    "valid",
    "take_id",
    "frame_index",
    "eye",
]
TILE_PX = 96

TableReader = Callable[..., pa.Table]


def is_dataset(path: Path) -> bool:
    """A ciskit dataset folder: it has ``meta/info.json``."""
    return (Path(path) / INFO_FILE).is_file()


def dataset_protocol(info: dict[str, Any], fields: Sequence[str]) -> Protocol | None:
    """The protocol a dataset was built with (by name in its info, else the shipped one with its fields)."""
    proto = info.get("protocol") if isinstance(info, dict) else None
    name = proto.get("name") if isinstance(proto, dict) else None
    candidates = [name] if name else list(shipped_protocols())
    for cand in candidates:
        try:
            p = load_protocol(cand)
        except Exception as exc:  # a custom protocol file may be gone; counts are still worth showing
            log.warning("dataset protocol %s cannot be loaded (%s): no room view", cand, exc)
            continue
        if all(f in p.fields for f in fields):
            return p
    return None


def counts(keys: pa.Table) -> pa.Table:
    """Crops and valid crops per (field, region, pose) from key columns."""
    t = keys.append_column("valid_i", pc.cast(keys.column("valid"), pa.int64()))
    return (
        t.group_by(["field", "region_row", "region_col", "yaw_deg", "pitch_deg"])
        .aggregate([("valid_i", "count"), ("valid_i", "sum")])
        .rename_columns(["field", "region_row", "region_col", "yaw_deg", "pitch_deg", "crops", "valid"])
    )


def _spread(a: int, b: int, n: int) -> list[int]:
    """``n`` indices in [a, b), the middles of evenly spaced slices (never just a take's first frames)."""
    n = min(n, b - a)
    return [int(a + (2 * i + 1) * (b - a) // (2 * n)) for i in range(n)] if n > 0 else []


def choose_samples(
    keys: pa.Table, per_cell: int
) -> dict[tuple[str, str, tuple[Any, ...]], list[tuple[str, int, str, bool]]]:
    """Up to ``per_cell`` crops per (field, region) and per (field, pose), evenly spaced in take order.

    Valid crops come first; where a cell has fewer than ``per_cell``, invalid ones (flagged) fill up, so
    an empty-looking cell means no crops at all. Returns {(field, "region" | "pose", cell):
    [(take_id, frame_index, eye, valid), ...]}. Works on Arrow sort indices, not Python rows, so it stays
    fast on millions of keys.
    """
    out: dict[tuple[str, str, tuple[Any, ...]], list[tuple[str, int, str, bool]]] = {}
    if keys.num_rows == 0 or per_cell < 1:
        return out
    for kind, cell_cols in (("region", ["region_row", "region_col"]), ("pose", ["yaw_deg", "pitch_deg"])):
        order = [(c, "ascending") for c in ["field", *cell_cols]] + [("valid", "descending")]
        order += [(c, "ascending") for c in ("take_id", "frame_index", "eye")]
        t = keys.take(pc.sort_indices(keys, sort_keys=order))
        group_cols = [t.column(c).to_numpy(zero_copy_only=False) for c in ["field", *cell_cols]]
        valid = t.column("valid").to_numpy(zero_copy_only=False).astype(bool)
        change = np.zeros(t.num_rows, dtype=bool)
        change[0] = True
        for col in group_cols:
            change[1:] |= col[1:] != col[:-1]
        starts = np.flatnonzero(change)
        ends = np.append(starts[1:], t.num_rows)
        for a_np, b_np in zip(starts, ends):
            a, b = int(a_np), int(b_np)
            split = a + int(valid[a:b].sum())  # valid rows come first in each group
            picks = _spread(a, split, per_cell)
            picks += _spread(split, b, per_cell - len(picks))
            sub = t.take(pa.array(picks)).select(["take_id", "frame_index", "eye", "valid"]).to_pylist()
            cell = tuple(col[a].item() if hasattr(col[a], "item") else col[a] for col in group_cols[1:])
            out[(str(group_cols[0][a]), kind, cell)] = [
                (r["take_id"], int(r["frame_index"]), r["eye"], bool(r["valid"])) for r in sub
            ]
    return out


def mosaic(
    tiles: dict[tuple[int, int], bytes],
    rows: int,
    cols: int,
    labels: dict[tuple[int, int], str],
    invalid: set[tuple[int, int]] | None = None,
) -> bytes:
    """A JPEG grid of crops: ``tiles`` maps 0-based (row, col) to a JPEG; empty cells stay dark.

    Cells in ``invalid`` hold an invalid crop (their cell had no valid one) and get a red frame.
    """
    import cv2
    import simplejpeg

    canvas = np.full((rows * TILE_PX, cols * TILE_PX, 3), 24, dtype=np.uint8)
    for (r, c), jpeg in tiles.items():
        try:
            img = simplejpeg.decode_jpeg(jpeg, colorspace="RGB")
        except ValueError as exc:
            log.warning("a sample crop is not a readable JPEG (%s); cell left empty", exc)
            continue
        tile = cv2.resize(img, (TILE_PX - 2, TILE_PX - 2), interpolation=cv2.INTER_AREA)
        canvas[r * TILE_PX + 1 : (r + 1) * TILE_PX - 1, c * TILE_PX + 1 : (c + 1) * TILE_PX - 1] = tile
        if invalid and (r, c) in invalid:
            cv2.rectangle(
                canvas,
                (c * TILE_PX + 1, r * TILE_PX + 1),
                ((c + 1) * TILE_PX - 2, (r + 1) * TILE_PX - 2),
                (230, 40, 40),
                2,
            )
    for (r, c), text in labels.items():
        cv2.putText(
            canvas,
            text,
            (c * TILE_PX + 3, r * TILE_PX + 12),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.33,
            (255, 255, 0),
            1,
            cv2.LINE_AA,
        )
    return simplejpeg.encode_jpeg(canvas, quality=85, colorspace="RGB")


def _image_bytes(value: Any) -> bytes | None:
    if isinstance(value, dict):
        return value.get("bytes")
    return value if isinstance(value, bytes) else None


def record_dataset(
    root: Path,
    out: Path,
    *,
    samples: int = 4,
    table: TableReader | None = None,
    protocol: Protocol | None = None,
) -> RecordSummary:
    """Write a recording of a dataset: counts per region and pose, and ``samples`` sample mosaics."""
    info: dict[str, Any] = {}
    if table is None:
        import dataset

        ds = dataset.open_dataset(root)
        table = ds.table
        info = dict(getattr(ds, "info", {}) or {})
    keys = table(columns=SAMPLE_KEYS)
    if keys.num_rows == 0:
        raise InspectionError(f"{root}: the dataset holds no crops")
    fields = sorted(set(keys.column("field").to_pylist()))
    proto = protocol or dataset_protocol(info, fields)
    per_cell = counts(keys.select(COUNT_KEYS))
    chosen = choose_samples(keys, samples)
    wanted = {p[:3] for picks in chosen.values() for p in picks}
    images = _read_images(table, wanted)

    with recording_file(out, f"dataset {Path(root).name}", dataset_blueprint(proto, fields)) as rec:
        for f in fields:
            _log_field(
                rec, f, per_cell.filter(pc.equal(per_cell.column("field"), f)), chosen, images, proto, samples
            )
    return RecordSummary(Path(out), "dataset", notes=(f"{keys.num_rows} crops in {len(fields)} field(s)",))


def _read_images(table: TableReader, wanted: set[tuple[str, int, str]]) -> dict[tuple[str, int, str], bytes]:
    if not wanted:
        return {}
    take_ids = sorted({w[0] for w in wanted})
    frames = sorted({w[1] for w in wanted})
    expr = pc.field("take_id").isin(take_ids) & pc.field("frame_index").isin(frames)
    got = table(columns=["take_id", "frame_index", "eye", "image"], filter=expr)
    out: dict[tuple[str, int, str], bytes] = {}
    for r in got.to_pylist():
        key = (r["take_id"], int(r["frame_index"]), r["eye"])
        data = _image_bytes(r["image"])
        if key in wanted and data:
            out[key] = data
    return out


def _log_field(
    rec: rr.RecordingStream,
    fld: str,
    cells: pa.Table,
    chosen: dict[tuple[str, str, tuple[Any, ...]], list[tuple[str, int, str, bool]]],
    images: dict[tuple[str, int, str], bytes],
    proto: Protocol | None,
    samples: int,
) -> None:
    base = f"dataset/{rr.escape_entity_path_part(fld)}"
    by_region: dict[tuple[int, int], list[int]] = {}
    by_pose: dict[tuple[float, float], list[int]] = {}
    for r in cells.to_pylist():
        reg = by_region.setdefault((r["region_row"], r["region_col"]), [0, 0])
        reg[0] += r["crops"]
        reg[1] += r["valid"]
        pose = by_pose.setdefault((float(r["yaw_deg"]), float(r["pitch_deg"])), [0, 0])
        pose[0] += r["crops"]
        pose[1] += r["valid"]
    top = max(v[0] for v in by_region.values())
    if proto is not None and fld in proto.fields:
        log_room(
            rec,
            proto,
            fld,
            region_values={k: v[0] / top for k, v in by_region.items()},
            region_labels={k: f"n={v[0]} ({v[1] / v[0]:.0%} valid)" for k, v in by_region.items()},
            root=f"{base}/room",
        )
        rows, cols = proto.grid.rows, proto.grid.cols
        poses = proto.poses.all_poses()
    else:
        rows = max(k[0] for k in by_region)
        cols = max(k[1] for k in by_region)
        poses = sorted(by_pose)
    rec.log(f"{base}/per_pose", rr.BarChart([by_pose.get(p, [0, 0])[0] for p in poses]), static=True)
    lines = [
        f"## {fld}: crops per pose (bar order)",
        "",
        "| # | yaw | pitch | crops | valid |",
        "|---|---|---|---|---|",
    ]
    for i, p in enumerate(poses):
        n, v = by_pose.get(p, [0, 0])
        lines.append(f"| {i} | {p[0]:+.0f} | {p[1]:+.0f} | {n} | {v} |")
    lines += ["", f"## {fld}: crops per region (row 1 nearest the wall)", ""]
    lines.append("| row \\ col | " + " | ".join(str(c) for c in range(1, cols + 1)) + " |")
    lines.append("|---" * (cols + 1) + "|")
    for r in range(1, rows + 1):
        lines.append(
            f"| {r} | " + " | ".join(str(by_region.get((r, c), [0])[0]) for c in range(1, cols + 1)) + " |"
        )
    rec.log(f"{base}/counts", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True)

    yaws = sorted({p[0] for p in poses})
    pitches = sorted({p[1] for p in poses}, reverse=True)  # looking up at the top
    for s in range(samples):
        rec.set_time("sample", sequence=s)
        reg_tiles, reg_labels, reg_bad = {}, {}, set()
        for r, c in by_region:
            picks = chosen.get((fld, "region", (r, c)), [])
            reg_labels[(r - 1, c - 1)] = f"R({r},{c})"
            if s < len(picks) and picks[s][:3] in images:
                reg_tiles[(r - 1, c - 1)] = images[picks[s][:3]]
                if not picks[s][3]:
                    reg_bad.add((r - 1, c - 1))
        rec.log(
            f"{base}/samples_by_region",
            rr.EncodedImage(
                contents=mosaic(reg_tiles, rows, cols, reg_labels, reg_bad), media_type="image/jpeg"
            ),
        )
        pose_tiles, pose_labels, pose_bad = {}, {}, set()
        for yaw, pitch in by_pose:
            cell = (pitches.index(pitch), yaws.index(yaw)) if pitch in pitches and yaw in yaws else None
            if cell is None:
                continue
            picks = chosen.get((fld, "pose", (yaw, pitch)), [])
            pose_labels[cell] = f"y{yaw:+.0f} p{pitch:+.0f}"
            if s < len(picks) and picks[s][:3] in images:
                pose_tiles[cell] = images[picks[s][:3]]
                if not picks[s][3]:
                    pose_bad.add(cell)
        rec.log(
            f"{base}/samples_by_pose",
            rr.EncodedImage(
                contents=mosaic(pose_tiles, len(pitches), len(yaws), pose_labels, pose_bad),
                media_type="image/jpeg",
            ),
        )
    rec.reset_time()
