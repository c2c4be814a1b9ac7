"""Simulator -> ingest -> label -> dataset build, then read back by pyarrow, duckdb and datasets: same rows."""

from __future__ import annotations

import importlib

import duckdb
import pyarrow.compute as pc
import pytest

from ciskit.cli import COMMAND_MODULES, main
from dataset import CropStream, make_split, open_dataset, query, verify

KEY = ("session_id", "take_id", "frame_index", "eye")


def _need(*commands: str) -> None:
    for c in commands:
        if c not in COMMAND_MODULES:
            pytest.skip(f"`ciskit {c}` is not there yet")
        try:
            importlib.import_module(f"ciskit.commands.{c}")
        except ImportError as exc:
            pytest.skip(f"`ciskit {c}` does not import: {exc}")


@pytest.mark.slow
def test_simulated_sessions_round_trip(tmp_path):
    _need("simulate", "ingest", "label")
    import capture
    import labeling

    s, w, d = tmp_path / "S", tmp_path / "W", tmp_path / "D"
    sim = ["simulate", "demo", "--subjects", "2", "--seed", "1", "--width", "640", "--height", "360"]
    assert main([*sim, "--duration-s", "1", "--max-takes", "4", "--out", str(s)]) == 0
    # --lenient: the demo protocol asks for 2 s of 1920x1080; these takes are 1 s of 640x360
    assert main(["ingest", str(s / "S01-D2"), str(s / "S02-D2"), "--out", str(w), "--lenient"]) == 0
    assert main(["label", str(w)]) == 0
    assert main(["dataset", "build", str(w), "--out", str(d)]) == 0

    crops = capture.read_crops(w, columns=[*KEY, "crop_jpeg"])
    labels = labeling.read_labels(w, columns=["take_id", "frame_index", "eye", "session_id", "valid"])
    want = sorted(zip(*(crops[c].to_pylist() for c in (*KEY, "crop_jpeg"))))
    assert len(want) > 0 and labels.num_rows == len(want)

    ds = open_dataset(d)
    got = ds.table(columns=[*KEY, "image"])
    mine = sorted(zip(*(got[c].to_pylist() for c in KEY), (i["bytes"] for i in got["image"].to_pylist())))
    assert mine == want

    glob = str(d / "crops/**/*.parquet")
    dk = duckdb.sql(f"select session_id, take_id, frame_index, eye, image.bytes from read_parquet('{glob}')")
    assert sorted(dk.fetchall()) == want

    datasets = pytest.importorskip("datasets")
    hf = datasets.load_dataset("parquet", data_files=[str(p) for p in ds.files("crops")], split="train")
    hf = hf.cast_column("image", datasets.Image(decode=False))
    assert (
        sorted(
            zip(
                hf["session_id"],
                hf["take_id"],
                hf["frame_index"],
                hf["eye"],
                (i["bytes"] for i in hf["image"]),
            )
        )
        == want
    )

    valid = labels.filter(pc.field("valid")).num_rows
    assert ds.info["counts"]["valid"] == valid and ds.info["counts"]["subjects"] == 2
    assert verify(d, deep=True).ok
    make_split(d, "protocol")
    n = sum(1 for _ in CropStream(d, split="protocol", side="train", valid_only=False))
    n += sum(1 for _ in CropStream(d, split="protocol", side="test", valid_only=False))
    assert n == len(want)
    assert query(d, region=(2, 2)).rows == sum(1 for r in want if "-r2c2-" in r[1])
