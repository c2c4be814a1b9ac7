"""Ingest against the simulator's ground truth: eye centres, crop scale, phone pose, blinks and blur.

One simulated session (1920x1080, three short takes with blinks and motion blur, ChArUco photos for the
intrinsics, 12 MP AprilTag photos) is made once for the module and ingested strictly under a take spec
that matches it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import av
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml

from capture import IngestOptions, ingest_take, plan_ingest, read_crops, read_takes, rotation_angle_deg
from capture.crops import crop_video
from capture.simulate import view_angle_deg
from ciskit.cli import main
from labeling import label_work_dir, mirror_evidence, write_report
from protocols import load_protocol
from tests.capture.ingest_media import encode_video, small_protocol_yaml

W, H = 1920, 1080


def _middle_column_protocol(folder, fps: float = 30):
    """The demo protocol cut to its middle column, with a take spec matching the simulated videos.

    The simulated phone is held on the line from the eyes to the highlight, so from a side column the
    front camera sees the face from up to 45 degrees aside; the simulator's face is a flat photo, and a
    frontal face seen from 45 degrees is no head turned by 45 for MediaPipe. The middle column keeps the views
    frontal, which is what these accuracy figures are about (the yaw +30 pose take is still in).
    """
    raw = yaml.safe_load(small_protocol_yaml(width=W, height=H, fps=fps, min_duration_s=0.4))
    raw["grid"]["cols"] = 1
    raw["runs"]["pose_region"] = [2, 1]
    path = folder / "demo-middle-column.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def _simulate(out: Path, fps: float, *events: str) -> Path:
    """``ciskit simulate`` of the middle-column protocol at ``fps`` into ``out``/sessions (seed 5, one
    subject); ``events``: more arguments (duration, takes, event rates). Returns the protocol file."""
    proto_path = _middle_column_protocol(out, fps=fps)
    args = [
        "simulate",
        str(proto_path),
        "--subjects",
        "1",
        "--seed",
        "5",
        "--width",
        str(W),
        "--height",
        str(H),
    ]
    assert main([*args, *events, "--out", str(out / "sessions")]) == 0
    return proto_path


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("sim")
    events = ["--duration-s", "0.5", "--max-takes", "3", "--blink-rate", "3", "--blur-rate", "3"]
    proto_path = _simulate(out, 30, *events)
    out = out / "sessions"
    session = next(p for p in out.iterdir() if (p / "session.yaml").is_file())
    work = out.parent / "work"
    plan = plan_ingest([session], work, protocol=load_protocol(proto_path))
    assert not plan.problems, plan.problems
    outcomes = [ingest_take(job) for job in plan.jobs]
    assert all(o.ok for o in outcomes), outcomes
    truth = json.loads((out / "truth" / session.name / "truth.json").read_text())
    frames = _with_truth(work, session.name, out / "truth" / session.name, truth["takes"])
    return {"truth": truth, "frames": frames, "work": work, "session": session}


def _with_truth(work: Path, session_id: str, truth_dir: Path, takes: list[dict]) -> pd.DataFrame:
    """Every crop row of ``takes`` (truth.json's) joined with the simulator's truth on (frame, eye), and
    the take's view angle."""
    frames = []
    for take in takes:
        ours = read_crops(work, f"{session_id}/{take['take_id']}").drop(["crop_jpeg"]).to_pandas()
        gt = pq.read_table(truth_dir / take["truth_table"]).to_pandas()
        merged = ours.merge(gt, on=["frame_index", "eye"], suffixes=("", "_truth"))
        frames.append(merged.assign(view_deg=view_angle_deg(take)))
    return pd.concat(frames, ignore_index=True)


def _valid(df: pd.DataFrame) -> pd.DataFrame:
    return df[df.eye_in_frame_truth & ~df.blink & ~df.occluded & ~df.motion_blur_truth]


def _centre_error(df: pd.DataFrame) -> pd.Series:
    """Each row's distance from the true iris centre over the true inter-ocular distance."""
    return (
        np.hypot(df.iris_x_px - df.iris_x_px_truth, df.iris_y_px - df.iris_y_px_truth)
        / df.inter_ocular_px_truth
    )


def test_eye_centres_within_2_percent_of_inter_ocular_distance(sim: dict) -> None:
    """Eye centres against the truth, in valid frames: within 2 % of the inter-ocular distance where the
    camera sees the face within 20 degrees of straight on (the issue's target; measured max 1.5 % at
    RENDER_VERSION 4 and INGEST_VERSION 6; 1.9 % at 5, where the first sharp frame after a blur that
    failed its detection's fits is fitted again; 2.8 % before that).

    The simulated phone is held on the line from the eyes to the highlight (so the tag photo shows the tag),
    15 degrees below and aside the face even in the middle column. With the head turned 30 degrees the eye
    looks into its corner: the lid corner hides one side of the limbus and the lower lid most of its
    bottom, so the circle is fixed by one arc, and the simulator's flat face (a photo warped to the eyes)
    is no true 30-degree view for MediaPipe's lids either; bounded at 4 % (measured 1.5 %; 1.9 % at
    INGEST_VERSION 5).
    """
    df = _valid(sim["frames"])
    assert len(df) >= 20
    assert df.face_found.all() and df.eye_in_frame.all()
    err = _centre_error(df)
    frontal = df.view_deg < 20
    assert frontal.sum() >= 10
    assert err[frontal].max() < 0.02, err[frontal].describe()
    assert err[frontal].median() < 0.012
    assert err.max() < 0.04, err.describe()
    assert df.tracked.mean() > 0.5  # and most of those frames were tracked, not detected
    assert df.iris_fitted.mean() > 0.9  # the centre is a limbus fit's (not the face model's) nearly always


def test_crop_scale_is_the_truths(sim: dict) -> None:
    """Crops are normalised by the limbus radius: ours follows the truth's wherever the eye is.

    Within 20 degrees of straight on the radius is 0.94-1.02 of the truth's. With the head turned 30 degrees
    the eye in its corner shows one side of its limbus (see above) and the radius is 0.94-0.98 of the
    truth's (0.87-0.96 while both eyes took one radius, 0.79-0.96 before RENDER_VERSION 4); the bounds
    leave room around what is measured.

    The two eyes are at different distances (9 % apart at that yaw): each eye's radius follows its own, the
    ratio of the two within 2.3 % of the truth's (one shared radius: 8.6 % off at the yaw)."""
    df = _valid(sim["frames"])
    for take, frames in df.groupby("take_id"):
        both = frames.pivot_table(
            index="frame_index", columns="eye", values=["iris_radius_px", "iris_radius_px_truth"]
        ).dropna()
        ours = both["iris_radius_px"]["right"] / both["iris_radius_px"]["left"]
        truth = both["iris_radius_px_truth"]["right"] / both["iris_radius_px_truth"]["left"]
        assert len(both) and (ours / truth).between(0.96, 1.04).all(), (take, (ours / truth).describe())
    ratio = df.iris_radius_px / df.iris_radius_px_truth
    frontal = df.view_deg < 20
    assert ratio[frontal].between(0.92, 1.12).all(), ratio[frontal].describe()
    assert ratio.between(0.75, 1.2).all(), ratio.describe()
    assert ratio.std() < 0.1
    # the truth's own px/mm inside our crops: constant, whatever the eye's size in the frame
    px_per_mm = df.iris_radius_px_truth / 5.5 * df.crop_px / (2.6 * df.iris_radius_px)
    assert (px_per_mm / df.crop_px_per_mm).between(1 / 1.2, 1 / 0.75).all()


def test_phone_pose_within_half_a_degree_and_a_centimetre(sim: dict) -> None:
    rows = {r["take_id"]: r for r in read_takes(sim["work"]).to_pylist()}
    checked = 0
    for take in sim["truth"]["takes"]:
        row = rows[take["take_id"]]
        if not take["apriltag"]["in_view"]:
            assert not row["phone_pose_ok"] and row["phone_pose_reason"] == "no_tag"
            continue
        assert row["phone_pose_ok"], row["phone_pose_reason"]
        cam = take["rear_camera"]
        R = np.array(row["phone_R_world"]).reshape(3, 3)
        assert rotation_angle_deg(R.T @ np.array(cam["R_world"])) < 0.5
        assert np.linalg.norm(np.array(row["phone_C_world_m"]) - np.array(cam["C_world_m"])) < 0.01
        checked += 1
    assert checked >= 1


def test_blinks_and_blur_show_in_the_measurements(sim: dict) -> None:
    df = sim["frames"][sim["frames"].eye_in_frame]
    still = df[~df.blink & ~df.motion_blur_truth & ~df.occluded]
    blinks = df[df.blink & (df.openness_truth < 0.3)]
    blurred = df[df.motion_blur_truth & (df.blur_length_px > 6) & ~df.blink]
    if len(blinks):
        assert blinks.openness.median() < 0.6 * still.openness.median()
    if len(blurred):
        assert blurred.sharpness.median() < still.sharpness.median()
        assert blurred.motion_blur.median() > still.motion_blur.median()
    assert len(blinks) + len(blurred) > 0, "the fixture should contain blinks or blur"
    assert still.spot_present.mean() > 0.9


@pytest.fixture(scope="module")
def blinking_takes_60fps(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two simulated 0.6 s takes at 60 fps (the protocol's rate) that blink 3 times a second."""
    out = tmp_path_factory.mktemp("sim60")
    _simulate(out, 60, "--duration-s", "0.6", "--max-takes", "2", "--blink-rate", "3")
    return sorted((out / "sessions").glob("*/videos/*.mp4"))


def test_interpolated_blink_frames_lie_between_the_detections_beside_them(
    sim: dict, blinking_takes_60fps: list[Path]
) -> None:
    """``ciskit ingest --interpolate-blinks``: at 60 fps the same frames, fewer face detections, and each
    frame held in a blink lies between the two detected frames beside it (openness, centre, face score);
    at 30 fps (the two detections 67 ms apart, where a blink's lids close in two frames) nothing is held;
    the ingest version says so."""
    videos = blinking_takes_60fps
    slow = sorted((sim["session"] / "videos").glob("*.mp4"))
    held = [crop_video(v, "take", "session", interpolate_blinks=True).finder_stats for v in slow]
    assert sum(st.interpolated + st.held_detected for st in held) == 0
    runs = {
        on: [crop_video(v, "take", "session", interpolate_blinks=on) for v in videos] for on in (False, True)
    }
    assert sum(r.finder_stats.interpolated for r in runs[True]) > 0  # the takes blink 3 times a second
    assert sum(r.finder_stats.interpolated for r in runs[False]) == 0
    assert sum(r.finder_stats.detections for r in runs[True]) < sum(
        r.finder_stats.detections for r in runs[False]
    )
    halfway = 0
    for plain, fast in zip(runs[False], runs[True], strict=True):
        a, b = plain.table.to_pandas(), fast.table.to_pandas()
        assert b[["frame_index", "eye"]].equals(a[["frame_index", "eye"]])  # every frame, both eyes, in order
        assert b.eye_in_frame.sum() == a.eye_in_frame.sum() == 2 * plain.frames  # a crop for every eye
        for _, eye in b.groupby("eye"):
            e = eye.set_index("frame_index")
            for f in e.index[1:-1]:
                if not e.tracked[f] or e.tracked[f - 1] or e.tracked[f + 1]:
                    continue  # not a frame between two detections
                # a tracked frame carries the detection before it's openness; an interpolated one lies
                # halfway (a constant rate), and so do its centre and the face score
                lo, hi = sorted((e.openness[f - 1], e.openness[f + 1]))
                assert lo - 1e-6 <= e.openness[f] <= hi + 1e-6, f
                if hi - lo > 0.01 and abs(e.openness[f] - (lo + hi) / 2) < 1e-6:
                    halfway += 1
                    for col in ("iris_x_px", "iris_y_px", "face_score"):
                        assert e[col][f] == pytest.approx((e[col][f - 1] + e[col][f + 1]) / 2, abs=1e-3), (
                            f,
                            col,
                        )
    assert halfway > 0  # frames held while the lids moved: halfway between the detections (constant rate)
    assert IngestOptions(interpolate_blinks=True).version() != IngestOptions().version()


@pytest.mark.parametrize("rotation", [0, 90])
def test_a_take_whose_display_matrix_mirrors_it_is_ingested_unmirrored(tmp_path: Path, rotation: int) -> None:
    """A take stored mirrored (and turned), its display matrix saying so (``ciskit simulate --mirrored
    [--rotation 90]``): ingest sees what a player shows, so each eye is found where the truth has it and
    the subject's left eye is still the left; the take row records the mirror. Before the decoder read the
    mirror (INGEST_VERSION 10) a mirror alone decoded upside down (no face) and with a rotation mirrored
    (the eyes swapped: errors near 100 % of the inter-ocular distance).

    Landscape: within 2 % as the upright take (measured max 1.5 %, the same take upright 1.8 %). This
    portrait take reads 1.5-2.2 % median, 3.4-4.1 % max mirrored or not (90 and -90 alike), hence the
    looser bound there: one take's luck (over 12 takes portrait and landscape read alike, docs/ingest.md)."""
    args = f"--duration-s 0.4 --max-takes 1 --kinds position --mirrored --rotation {rotation}".split()
    proto_path = _simulate(tmp_path, 30, *args)
    session = next(p for p in (tmp_path / "sessions").iterdir() if (p / "session.yaml").is_file())
    work = tmp_path / "work"
    plan = plan_ingest([session], work, protocol=load_protocol(proto_path))
    assert not plan.problems, plan.problems
    assert all(ingest_take(job).ok for job in plan.jobs)
    (row,) = read_takes(work).to_pylist()
    size = (H, W) if rotation else (W, H)
    assert (row["rotation_deg"], row["mirrored"], (row["width"], row["height"])) == (rotation, True, size)
    truth_dir = tmp_path / "sessions" / "truth" / session.name
    truth = json.loads((truth_dir / "truth.json").read_text())
    assert len(truth["takes"]) == 1
    df = _valid(_with_truth(work, session.name, truth_dir, truth["takes"]))
    assert len(df) >= 10 and df.face_found.all()
    err = _centre_error(df)
    assert err.max() < (0.05 if rotation else 0.02), err.describe()


def test_a_session_that_declares_its_selfies_mirrored_is_flipped_back(sim: dict, tmp_path: Path) -> None:
    """A phone set to save selfies as previewed (iPhone: Mirror Front Camera) stores a mirror image and
    no display matrix says so; ``session.yaml``'s ``phone: {selfies_mirrored: true}`` does, and ingest
    flips the pixels back: the fixture's takes, re-encoded as mirror images, give their eyes where the
    truth has them (left still the left), the take rows record the mirror, and a corrected declaration
    re-ingests the takes (it is part of their ingest version). Undeclared, labelling warns that the
    session looks mirrored (labeling.checks: the pose take's eye sizes against the plan's head turn)."""
    session = tmp_path / sim["session"].name
    shutil.copytree(sim["session"], session)
    for video in sorted((session / "videos").glob("*.mp4")):
        with av.open(str(video)) as container:
            mirrored = [f.to_ndarray(format="rgb24")[:, ::-1] for f in container.decode(video=0)]
        encode_video(video, mirrored, fps=30)
    proto = load_protocol(sim["work"].parent / "demo-middle-column.yaml")
    # undeclared, the eyes are found as each other: the yaw +30 pose take's nearer eye looks the smaller,
    # and labelling says so (the fixture's own session does not look mirrored)
    undeclared = tmp_path / "undeclared"
    assert all(ingest_take(job).ok for job in plan_ingest([session], undeclared, protocol=proto).jobs)
    (evidence,) = mirror_evidence(undeclared)
    assert evidence.takes_judged == 1 and evidence.looks_mirrored, evidence
    assert evidence.ratios[0][1] < 0.95
    summary = label_work_dir(undeclared, protocol=proto)
    assert len(summary.warnings) == 1 and "selfies_mirrored: true" in summary.warnings[0]
    page = write_report(undeclared, tmp_path / "report", protocol=proto).read_text()
    assert "Check these sessions" in page and "the selfies look mirrored" in page
    (fixture,) = mirror_evidence(sim["work"])
    assert fixture.takes_judged == 1 and not fixture.looks_mirrored and fixture.ratios[0][1] > 1.05
    doc = yaml.safe_load((session / "session.yaml").read_text())
    doc["phone"]["selfies_mirrored"] = True
    (session / "session.yaml").write_text(yaml.safe_dump(doc))
    work = tmp_path / "work"
    plan = plan_ingest([session], work, protocol=proto)
    assert plan.jobs and all(job.ingest_version.endswith("/unmirrored") for job in plan.jobs)
    assert all(ingest_take(job).ok for job in plan.jobs)
    rows = read_takes(work).to_pylist()
    assert all(r["mirrored"] and r["rotation_deg"] == 0 for r in rows)
    truth_dir = sim["work"].parent / "sessions" / "truth" / session.name
    df = _valid(_with_truth(work, session.name, truth_dir, sim["truth"]["takes"]))
    assert len(df) >= 20 and df.face_found.all()
    err = _centre_error(df)
    assert err[df.view_deg < 20].max() < 0.02 and err.max() < 0.04, err.describe()
    assert not any(e.looks_mirrored for e in mirror_evidence(work))
    assert not plan_ingest([session], work, protocol=proto).jobs  # finished: a rerun skips them
    doc["phone"]["selfies_mirrored"] = False
    (session / "session.yaml").write_text(yaml.safe_dump(doc))
    assert len(plan_ingest([session], work, protocol=proto).jobs) == len(rows)
