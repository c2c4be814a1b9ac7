"""Real simulated sessions through real ingest, then labels and the report (the CLI, in-process)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from ciskit.cli import main
from labeling import label_shards, read_labels

SESSION = "S01-D2"


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory) -> tuple[Path, Path]:
    """Two 1 s takes of one subject at 640x360 with blinks injected often, ingested leniently, labelled."""
    root = tmp_path_factory.mktemp("e2e")
    sim, work = root / "sim", root / "work"
    args = ["simulate", "demo", "--subjects", "1", "--seed", "5", "--width", "640", "--height", "360"]
    args += ["--duration-s", "1", "--max-takes", "2", "--blink-rate", "2", "--blur-rate", "0"]
    args += ["--occlusion-rate", "0", "--out", str(sim)]
    assert main(args) == 0
    assert main(["ingest", str(sim / SESSION), "--out", str(work), "--lenient"]) in (0, 1)
    assert main(["label", str(work)]) == 0
    return sim, work


def test_every_crop_of_every_ok_take_has_one_label(pipeline):
    _, work = pipeline
    crops_dir = work / "ingest" / "crops" / SESSION
    shards = sorted(crops_dir.glob("*.parquet"))
    assert shards, "ingest wrote no crops"
    assert sorted(t for _, t, _ in label_shards(work)) == sorted(p.stem for p in shards)
    labels = read_labels(work)
    for shard in shards:
        crops = pq.read_table(shard, columns=["frame_index", "eye"]).to_pylist()
        mine = [
            {"frame_index": r["frame_index"], "eye": r["eye"]}
            for r in labels.to_pylist()
            if r["take_id"] == shard.stem
        ]
        assert sorted(map(tuple, map(dict.values, mine))) == sorted(map(tuple, map(dict.values, crops)))


def test_labels_agree_with_the_simulated_world(pipeline):
    sim, work = pipeline
    record = json.loads((sim / "truth" / SESSION / "truth.json").read_text())
    truth_takes = {t["take_id"]: t for t in record["takes"]}
    labels = read_labels(work).to_pylist()
    for take_id in {r["take_id"] for r in labels}:
        row = next(r for r in labels if r["take_id"] == take_id)
        x, z = truth_takes[take_id]["position_world_m"]
        assert (row["position_x_m"], row["position_z_m"]) == pytest.approx((x, z), abs=1e-5)
        assert row["height_m"] == pytest.approx(record["height_m"], abs=1e-5)
        assert row["yaw_deg"] == truth_takes[take_id]["head_pose_deg"]["yaw"]


def test_blinks_are_flagged_eye_closed(pipeline):
    sim, work = pipeline
    labels = {(r["take_id"], r["frame_index"], r["eye"]): r["reasons"] for r in read_labels(work).to_pylist()}
    shut, wide = [], []
    for path in sorted((sim / "truth" / SESSION).glob("*.parquet")):
        for t in pq.read_table(path, columns=["frame_index", "eye", "openness"]).to_pylist():
            flagged = "eye_closed" in labels[(path.stem, t["frame_index"], t["eye"])]
            if t["openness"] < 0.1:
                shut.append(flagged)
            elif t["openness"] > 0.9:
                wide.append(flagged)
    assert len(shut) >= 4, "the simulator injected too few blinks to test"
    assert np.mean(shut) >= 0.9 and np.mean(wide) <= 0.05


def test_report_of_a_real_work_dir(pipeline, tmp_path):
    _, work = pipeline
    assert main(["report", str(work), "--out", str(tmp_path)]) == 0
    text = (tmp_path / "report.html").read_text()
    assert "per region" in text and "data:image/jpeg;base64," in text
