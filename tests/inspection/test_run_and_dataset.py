"""Run and dataset recordings, read back with Rerun's reader, against the tables they were made from."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
import simplejpeg

from inspection import detect_target, read_rrd_rows, record_dataset, record_run, rrd_entity_paths, verify_rrd
from inspection.datasetview import SAMPLE_KEYS, TILE_PX, choose_samples
from protocols import load_protocol, plan_takes
from tests.inspection.conftest import crop_jpeg

TARGETS = ("position_x_m", "position_z_m", "height_m", "yaw_deg", "pitch_deg")


def write_run(root: Path, n_takes: int = 3, frames: int = 5) -> tuple[Path, dict[str, np.ndarray]]:
    """A run folder with eval/predictions.parquet, written by training's own writer."""
    from training.predictions import build_predictions, write_predictions

    proto = load_protocol("demo")
    takes = [t for t in plan_takes(proto, "D2") if t.position == "centre"][:n_takes]
    rng = np.random.default_rng(3)
    keys: dict[str, list] = {
        k: []
        for k in (
            "take_id",
            "video_id",
            "subject",
            "field",
            "kind",
            "region_row",
            "region_col",
            "frame_index",
            "eye",
        )
    }
    truth, pred_a, pred_b = [], [], []
    for t in takes:
        x, z = proto.field_spec("D2").region_centre_m(t.region_row, t.region_col, proto.grid)
        for i in range(frames):
            for eye in ("left", "right"):
                for k, v in (
                    ("take_id", t.take_id),
                    ("video_id", "v" + t.take_id[-6:]),
                    ("subject", "S01"),
                    ("field", "D2"),
                    ("kind", t.kind),
                    ("region_row", t.region_row),
                    ("region_col", t.region_col),
                    ("frame_index", i),
                    ("eye", eye),
                ):
                    keys[k].append(v)
                tr = np.array([x, z, 1.7, t.yaw_deg, t.pitch_deg])
                truth.append(tr)
                pred_a.append(tr + rng.normal(0, [0.2, 0.3, 0.05, 5, 3]))
                pred_b.append(tr + 0.5)
    table = build_predictions(keys, np.array(truth), {"vgg16": np.array(pred_a), "mean": np.array(pred_b)})
    path = root / "run" / "eval" / "predictions.parquet"
    path.parent.mkdir(parents=True)
    write_predictions(table, path)
    return root / "run", {
        "truth": np.array(truth),
        "vgg16": np.array(pred_a),
        "mean": np.array(pred_b),
        "take_id": np.array(keys["take_id"]),
    }


def test_run_recording_shows_per_take_truth_and_estimates(tmp_path: Path) -> None:
    run, arrays = write_run(tmp_path)
    assert detect_target(run).kind == "run"
    out = tmp_path / "run.rrd"
    summary = record_run(run, out)
    verify_rrd(out)
    take_ids = sorted(set(arrays["take_id"]))
    assert summary.takes == tuple(take_ids)
    paths = set(rrd_entity_paths(out))
    for p in (
        "/room/highlight",
        "/room/run/all/truth",
        "/room/run/all/vgg16/est",
        "/room/run/all/mean/est",
        "/room/run/take/truth",
        "/room/run/take/vgg16/frames",
        "/run/errors/position_m/vgg16",
        "/run/summary",
    ):
        assert p in paths, p

    def mean_xyz(a: np.ndarray, tid: str) -> np.ndarray:
        m = a[arrays["take_id"] == tid].mean(axis=0)
        return np.array([m[0], m[2], m[1]])  # room axes: x, height (y up), z

    truth_row = read_rrd_rows(out, "room/run/all/truth")[0]
    est_row = [r for r in read_rrd_rows(out, "room/run/all/vgg16/est") if "Points3D:positions" in r][0]
    for i, tid in enumerate(take_ids):
        np.testing.assert_allclose(
            truth_row["Points3D:positions"][i], mean_xyz(arrays["truth"], tid), atol=1e-4
        )
        np.testing.assert_allclose(
            est_row["Points3D:positions"][i], mean_xyz(arrays["vgg16"], tid), atol=1e-4
        )
    errors = [r for r in read_rrd_rows(out, "run/errors/position_m/mean") if "take" in r]
    assert [r["take"] for r in errors] == list(range(len(take_ids)))
    np.testing.assert_allclose([r["Scalars:scalars"][0] for r in errors], np.sqrt(3 * 0.5**2), rtol=1e-4)
    frames = read_rrd_rows(out, "room/run/take/vgg16/frames")
    assert [len(r["Points3D:positions"]) for r in frames] == [10] * len(take_ids)


def dataset_keys(per_region: int = 6) -> pa.Table:
    """Rows shaped like the dataset's crop table: keys, validity and an image struct{bytes, path}."""
    proto = load_protocol("demo")
    rows = []
    for t in plan_takes(proto, "D2"):
        n = per_region if t.kind == "position" else 2
        for i in range(n):
            rows.append(
                {
                    "field": "D2",
                    "region_row": t.region_row,
                    "region_col": t.region_col,
                    "yaw_deg": t.yaw_deg,
                    "pitch_deg": t.pitch_deg,
                    "valid": i % 3 != 0,
                    "take_id": t.take_id,
                    "frame_index": i,
                    "eye": "left",
                    "image": {"bytes": crop_jpeg(i), "path": None},
                }
            )
    schema = pa.schema(
        [
            ("field", pa.string()),
            ("region_row", pa.int16()),
            ("region_col", pa.int16()),
            ("yaw_deg", pa.float32()),
            ("pitch_deg", pa.float32()),
            ("valid", pa.bool_()),
            ("take_id", pa.string()),
            ("frame_index", pa.int32()),
            ("eye", pa.string()),
            ("image", pa.struct([("bytes", pa.binary()), ("path", pa.string())])),
        ]
    )
    return pa.Table.from_pylist(rows, schema=schema)


class FakeDataset:
    """The dataset reader's ``table(columns=, filter=)`` over an in-memory table, counting image reads."""

    def __init__(self, table: pa.Table):
        self.data = table
        self.image_rows = 0

    def table(self, columns: list[str] | None = None, filter: pc.Expression | None = None) -> pa.Table:
        import pyarrow.dataset as pads

        t = pads.dataset(self.data).to_table(columns=columns, filter=filter)
        if "image" in (columns or []):
            self.image_rows += t.num_rows
        return t


def test_dataset_recording_counts_and_samples(tmp_path: Path) -> None:
    keys = dataset_keys()
    ds = FakeDataset(keys)
    out = tmp_path / "dataset.rrd"
    record_dataset(tmp_path, out, samples=3, table=ds.table, protocol=load_protocol("demo"))
    verify_rrd(out)
    proto = load_protocol("demo")
    bars = read_rrd_rows(out, "dataset/D2/per_pose")[0]["BarChart:values"][0]
    poses = proto.poses.all_poses()
    want = [
        sum(1 for y, p in zip(keys["yaw_deg"].to_pylist(), keys["pitch_deg"].to_pylist()) if (y, p) == q)
        for q in poses
    ]
    assert bars["shape"] == [len(poses)] and bars["buffer"] == want
    regions = [r for r in read_rrd_rows(out, "dataset/D2/room/regions") if "Boxes3D:labels" in r][0]
    n11 = sum(
        1 for r, c in zip(keys["region_row"].to_pylist(), keys["region_col"].to_pylist()) if (r, c) == (1, 1)
    )
    assert regions["Boxes3D:labels"][0].startswith(f"R(1,1) n={n11} ")
    mosaics = read_rrd_rows(out, "dataset/D2/samples_by_region")
    assert [r["sample"] for r in mosaics] == [0, 1, 2]
    h, w = simplejpeg.decode_jpeg_header(bytes(mosaics[0]["EncodedImage:blob"][0]))[:2]
    assert (h, w) == (proto.grid.rows * TILE_PX, proto.grid.cols * TILE_PX)
    pose_mosaic = read_rrd_rows(out, "dataset/D2/samples_by_pose")[0]
    h, w = simplejpeg.decode_jpeg_header(bytes(pose_mosaic["EncodedImage:blob"][0]))[:2]
    assert (h, w) == (len(proto.poses.pitch_deg) * TILE_PX, len(proto.poses.yaw_deg) * TILE_PX)
    # Only the chosen samples' images were read, never the whole table's.
    assert 0 < ds.image_rows < keys.num_rows


def test_samples_are_valid_and_spread_over_takes() -> None:
    keys = dataset_keys(per_region=9).select(SAMPLE_KEYS)
    chosen = choose_samples(keys, 3)
    valid = {
        (t, f, e, True)
        for t, f, e, v in zip(
            keys["take_id"].to_pylist(),
            keys["frame_index"].to_pylist(),
            keys["eye"].to_pylist(),
            keys["valid"].to_pylist(),
        )
        if v
    }
    picks = chosen[("D2", "region", (1, 1))]
    assert len(picks) == 3 and all(p in valid for p in picks)
    assert len({p[0] for p in picks}) > 1, "picks come from more than one take"
    assert choose_samples(keys.slice(0, 0), 3) == {}
    # A cell without valid crops still shows some, flagged invalid.
    only_bad = keys.filter(pc.equal(keys.column("valid"), False))
    bad = choose_samples(only_bad, 2)[("D2", "region", (1, 1))]
    assert len(bad) == 2 and not any(p[3] for p in bad)


@pytest.mark.parametrize("kind", ["session", "work", "dataset", "run"])
def test_detect_target(kind: str, tmp_path: Path, tiny) -> None:  # type: ignore[no-untyped-def]
    from inspection import InspectionError

    if kind == "session":
        assert detect_target(tiny.session_dir).kind == "session"
    elif kind == "work":
        assert detect_target(tiny.work_dir).kind == "work"
    elif kind == "dataset":
        (tmp_path / "ds" / "meta").mkdir(parents=True)
        (tmp_path / "ds" / "meta" / "info.json").write_text("{}")
        assert detect_target(tmp_path / "ds").kind == "dataset"
    else:
        run, _ = write_run(tmp_path, n_takes=1, frames=1)
        assert detect_target(run).kind == "run"
    (tmp_path / "empty").mkdir()
    with pytest.raises(InspectionError, match="not a session folder"):
        detect_target(tmp_path / "empty")
