"""Phone pose from AprilTag photos: real rotation set, rendered photos with known pose, every rejection."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from capture.calibrate import CameraIntrinsics
from capture.phone_pose import estimate_phone_pose, rotation_angle_deg
from protocols import AprilTagSpec
from tests.capture.ingest_media import (
    TEST_K,
    TEST_PHOTO_SIZE,
    posed_tag_photo,
    rotation_xyz,
    tag_photo,
    write_png,
)

TAG = AprilTagSpec("tag36h11", 2, 0.30, (0.0, 1.4, 0.0))
INTR = CameraIntrinsics(TEST_PHOTO_SIZE[0], TEST_PHOTO_SIZE[1], TEST_K)


def test_rotation_set_relative_rotations(shared_data: Path) -> None:
    """Neighbouring photos of the real rotation set (a tag turned in 10 degree steps) differ by 10 +- 2 degrees.

    The head-on photos (0, +-10 degrees) must be flagged ambiguous (both IPPE poses fit), the far-turned
    +-70 ones too small at the protocol's 40 px; these small real tags decode with margins of 28-46, so
    the decision-margin floor is lowered to 20 here.
    """
    info = yaml.safe_load((shared_data / "apriltag" / "test_info.yaml").read_text())["rotation_test"]
    intr = CameraIntrinsics(info["width"], info["height"], np.array(info["K"]).reshape(3, 3))
    tag = AprilTagSpec("tag36h11", 76, info["tag_size"], (0.0, 1.0, 0.0))
    poses = {}
    for angle in range(-70, 71, 10):
        poses[angle] = estimate_phone_pose(
            shared_data / "apriltag" / f"test_image_rotation_{angle}.png",
            intr,
            tag,
            {"decision_margin_min": 20},
        )
    assert {a for a, p in poses.items() if p.reason == "ambiguous_pose"} == {-10, 0, 10}
    assert {a for a, p in poses.items() if p.reason == "tag_too_small"} == {-70, 70}
    ok = sorted(a for a, p in poses.items() if p.ok)
    assert len(ok) == 10
    pairs = [(a, a + 10) for a in ok if a + 10 in ok]
    assert len(pairs) == 8
    for a, b in pairs:
        rel = rotation_angle_deg(poses[a].R_tag.T @ poses[b].R_tag)
        assert rel == pytest.approx(10.0, abs=2.0), (a, b, rel)
    # Every accepted pair, however far apart: the issue asks for 2 degrees; with the given K the worst
    # pair (-20, +40) is 5.8 off (8.1 before the Levenberg-Marquardt refinement). With intrinsics that fit
    # the photos it is 1.85 (the next test); docs/ingest.md has why.
    worst = max(
        abs(rotation_angle_deg(poses[a].R_tag.T @ poses[b].R_tag) - abs(a - b))
        for a in ok
        for b in ok
        if a < b
    )
    assert worst < 6.5


def test_rotation_set_within_2_degrees_with_intrinsics_calibrated_from_its_photos(shared_data: Path) -> None:
    """The issue's 2 degrees, for every pair of accepted photos, once the intrinsics fit the photos.

    The given K does not: a planar calibration (cv2.calibrateCamera, no distortion) over the tag corners of
    the 10 photos it accepts, without the file names, moves its principal point 25 px (396 -> 372) and its
    aspect ratio from 1.009 to 0.993, and with that K every pair of the 13 photos it then accepts (the
    head-on ones are no longer ambiguous) lies within 1.9 degrees of the names' difference (median 0.65;
    5.8 worst with the given K). The distance also comes out the 0.21 m measured, not the nominal 0.30.
    """
    info = yaml.safe_load((shared_data / "apriltag" / "test_info.yaml").read_text())["rotation_test"]
    size = (info["width"], info["height"])
    given = CameraIntrinsics(*size, np.array(info["K"]).reshape(3, 3))
    tag = AprilTagSpec("tag36h11", 76, info["tag_size"], (0.0, 1.0, 0.0))
    limits = {"decision_margin_min": 20}
    photos = {a: shared_data / "apriltag" / f"test_image_rotation_{a}.png" for a in range(-70, 71, 10)}
    first = {a: estimate_phone_pose(p, given, tag, limits) for a, p in photos.items()}
    views = [a for a, p in first.items() if p.ok]
    s = info["tag_size"] / 2
    corners_tag = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]], np.float32)
    no_distortion = cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3
    rms, K, *_ = cv2.calibrateCamera(
        [corners_tag] * len(views),
        [np.asarray(first[a].corners_px, np.float32) for a in views],
        size,
        given.K.copy(),
        np.zeros(5),
        flags=cv2.CALIB_USE_INTRINSIC_GUESS | no_distortion,
    )
    assert rms < 0.25
    calibrated = CameraIntrinsics(*size, K)
    poses = {a: estimate_phone_pose(p, calibrated, tag, limits) for a, p in photos.items()}
    ok = sorted(a for a, p in poses.items() if p.ok)
    assert set(ok) >= set(views) and len(ok) >= 12
    errors = {
        (a, b): abs(rotation_angle_deg(poses[a].R_tag.T @ poses[b].R_tag) - abs(a - b))
        for a in ok
        for b in ok
        if a < b
    }
    worst = max(errors, key=errors.__getitem__)
    assert errors[worst] < 2.0, (worst, errors[worst])
    for a in ok:
        assert float(np.linalg.norm(poses[a].C_tag_m)) == pytest.approx(0.21, abs=0.01)


@pytest.mark.parametrize("angles", [(25, -15, 3), (-30, 20, -10), (10, 35, 90)])
def test_rendered_photo_pose_matches_truth(tmp_path: Path, angles: tuple[float, float, float]) -> None:
    R_cam_tag = rotation_xyz(*angles)
    t = np.array([0.05, -0.03, 1.1])
    photo = write_png(tmp_path / "tag.png", posed_tag_photo(TAG.tag_id, TAG.size_m, R_cam_tag, t))
    pose = estimate_phone_pose(photo, INTR, TAG)
    assert pose.ok, pose.message
    assert pose.reprojection_px is not None and pose.reprojection_px < 0.5
    assert pose.ambiguity_ratio is not None and pose.ambiguity_ratio > 3
    R_tag_truth, C_tag_truth = R_cam_tag.T, -R_cam_tag.T @ t
    assert rotation_angle_deg(pose.R_tag.T @ R_tag_truth) < 0.3
    assert np.linalg.norm(pose.C_tag_m - C_tag_truth) < 0.005
    # world frame: tag x = world x, tag y = -world y, tag z = -world z, tag at the highlight centre
    W = np.diag([1.0, -1.0, -1.0])
    assert np.allclose(pose.R_world, W @ R_tag_truth, atol=0.01)
    assert np.allclose(pose.C_world_m, W @ C_tag_truth + np.array(TAG.centre_world_m), atol=0.005)


def test_head_on_photo_is_ambiguous(tmp_path: Path) -> None:
    photo = write_png(
        tmp_path / "tag.png",
        posed_tag_photo(TAG.tag_id, TAG.size_m, rotation_xyz(0, 1, 0), np.array([0, 0, 1.5])),
    )
    pose = estimate_phone_pose(photo, INTR, TAG)
    assert not pose.ok and pose.reason == "ambiguous_pose"
    assert pose.R_world is not None  # the estimate is kept for inspection, flagged


@pytest.mark.parametrize(
    "tags,reason",
    [
        ([], "no_tag"),
        ([(5, 640, 480, 200)], "wrong_tag"),
        ([(2, 400, 480, 200), (7, 900, 480, 200)], "several_tags"),
        ([(2, 640, 480, 30)], "tag_too_small"),
        ([(2, 1166, 480, 200)], "tag_cut_by_border"),
    ],
    ids=["tagless", "wrong-id", "several", "too-small", "at-border"],
)
def test_bad_photos_are_rejected_with_reason(tmp_path: Path, tags: list, reason: str) -> None:
    photo = write_png(tmp_path / "tag.png", tag_photo(tags))
    limits = {"tag_border_margin_px": 20.0}
    pose = estimate_phone_pose(photo, INTR, TAG, limits)
    assert not pose.ok
    assert pose.reason == reason, pose.message
    assert str(photo) in pose.message


def test_missing_unreadable_and_mismatched_photos(tmp_path: Path) -> None:
    assert estimate_phone_pose(tmp_path / "nope.jpg", INTR, TAG).reason == "photo_missing"
    (tmp_path / "junk.jpg").write_bytes(b"\xff\xd8 not really")
    assert estimate_phone_pose(tmp_path / "junk.jpg", INTR, TAG).reason == "photo_unreadable"
    small = write_png(tmp_path / "small.png", tag_photo([(2, 320, 240, 150)], size=(640, 480)))
    assert estimate_phone_pose(small, INTR, TAG).reason == "size_mismatch"
    assert estimate_phone_pose(small, None, TAG).reason == "no_intrinsics"
