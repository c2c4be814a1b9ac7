"""End to end on real outputs: simulate a session, ingest it, label it, inspect it; the recording must hold
exactly what the stages wrote (phone poses, crops, labels) and as many frames as the video has."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import av
import numpy as np
import pyarrow.compute as pc
import pytest
import rerun as rr

from ciskit.cli import COMMAND_MODULES, main
from inspection import read_rrd_rows, rrd_entity_paths

NEEDED = ("simulate", "ingest", "label")


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    missing = [
        c for c in NEEDED if c not in COMMAND_MODULES or not importlib.util.find_spec(f"ciskit.commands.{c}")
    ]
    if missing:
        pytest.skip(f"the pipeline commands {missing} are not registered yet")
    root = tmp_path_factory.mktemp("pipeline")
    sim, work = root / "sim", root / "work"
    assert (
        main(
            [
                "simulate",
                "demo",
                "--subjects",
                "1",
                "--seed",
                "1",
                "--width",
                "640",
                "--height",
                "360",
                "--duration-s",
                "1",
                "--max-takes",
                "3",
                "--out",
                str(sim),
            ]
        )
        == 0
    )
    session = sim / "S01-D2"
    # 1 s at 640x360 breaks the demo protocol's 2 s 1080p rule: --lenient keeps the takes, with warnings.
    assert main(["ingest", str(session), "--out", str(work), "--lenient", "--workers", "0"]) == 0
    assert main(["label", str(work)]) == 0
    return session, work, root


def test_inspecting_a_simulated_session_shows_what_the_stages_wrote(
    pipeline: tuple[Path, Path, Path],
) -> None:
    from capture import read_crops, read_takes
    from labeling import read_labels

    session, work, root = pipeline
    takes = read_takes(work).to_pylist()
    ok = [t for t in takes if t["status"] == "ok"]
    assert ok, "ingest kept no take"
    tid = ok[0]["take_id"]
    out = root / "inspect.rrd"
    assert (
        main(
            [
                "inspect",
                str(session),
                "--work",
                str(work),
                "--take",
                tid,
                "--frame-step",
                "2",
                "--out",
                str(out),
                "--verify",
            ]
        )
        == 0
    )
    esc = rr.escape_entity_path_part(tid)
    paths = set(rrd_entity_paths(out))
    assert {
        f"/takes/{esc}/frame",
        f"/takes/{esc}/eyes/left/crop",
        f"/takes/{esc}/validity/left/valid",
        "/room/highlight",
        "/room/regions",
    } <= paths

    # Phone poses: one frustum per take whose AprilTag photo gave a pose, equal to the ingest's.
    posed = [t for t in takes if t["phone_pose_ok"]]
    assert posed, "no phone pose in the simulated session"
    for t in posed:
        got = [
            r
            for r in read_rrd_rows(out, f"room/phones/{rr.escape_entity_path_part(t['take_id'])}")
            if "Transform3D:translation" in r
        ][0]
        np.testing.assert_allclose(got["Transform3D:translation"][0], t["phone_C_world_m"], atol=1e-5)
        np.testing.assert_allclose(
            np.asarray(got["Transform3D:mat3x3"][0]).reshape(3, 3).T,
            np.asarray(t["phone_R_world"]).reshape(3, 3),
            atol=1e-5,
        )
    assert not any(
        f"/room/phones/{rr.escape_entity_path_part(t['take_id'])}" in paths
        for t in takes
        if not t["phone_pose_ok"]
    )

    # Frames: every second frame of the real video.
    with av.open(str(session / ok[0]["video_path"])) as c:
        n_video = sum(1 for _ in c.decode(video=0))
    frames = read_rrd_rows(out, f"takes/{esc}/frame")
    assert [r["frame"] for r in frames] == list(range(0, n_video, 2))

    # Crops: ingest's own JPEG bytes; validity: labelling's decisions.
    crops = read_crops(work, take_id=tid, columns=["frame_index", "eye", "crop_jpeg"])
    left = crops.filter(pc.equal(crops.column("eye"), "left")).sort_by("frame_index")
    left = left.filter(pc.invert(pc.is_null(left.column("crop_jpeg"))))
    rows = read_rrd_rows(out, f"takes/{esc}/eyes/left/crop")
    assert [bytes(r["EncodedImage:blob"][0]) for r in rows] == left.column("crop_jpeg").to_pylist()
    labels = read_labels(work)
    labels = labels.filter(
        pc.and_(pc.equal(labels.column("take_id"), tid), pc.equal(labels.column("eye"), "left"))
    )
    labels = labels.sort_by("frame_index")
    valid = [r for r in read_rrd_rows(out, f"takes/{esc}/validity/left/valid") if "frame" in r]
    assert [r["Scalars:scalars"][0] for r in valid] == [float(v) for v in labels.column("valid").to_pylist()]


def test_inspecting_the_built_dataset_counts_what_it_holds(pipeline: tuple[Path, Path, Path]) -> None:
    import dataset

    _, work, root = pipeline
    ds_dir, out = root / "dataset", root / "dataset.rrd"
    assert main(["dataset", "build", str(work), "--out", str(ds_dir)]) == 0
    assert main(["inspect", str(ds_dir), "--samples", "2", "--out", str(out), "--verify"]) == 0
    crops = dataset.open_dataset(ds_dir).table(columns=["region_row", "region_col", "valid"])
    regions = [r for r in read_rrd_rows(out, "dataset/D2/room/regions") if "Boxes3D:labels" in r][0]
    for label in regions["Boxes3D:labels"]:
        row, col = (int(v) for v in label[2 : label.index(")")].split(","))
        mask = pc.and_(pc.equal(crops.column("region_row"), row), pc.equal(crops.column("region_col"), col))
        n = crops.filter(mask).num_rows
        assert (f" n={n} " in label) == (n > 0), label
    mosaics = read_rrd_rows(out, "dataset/D2/samples_by_region")
    assert [r["sample"] for r in mosaics] == [0, 1]
