"""Take geometry against the conventions of protocols.schema: head, eyes, phone, gaze."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from capture.simulate import (
    GeometryError,
    SubjectPose,
    build_eye_scene,
    eye_crop_in_frame,
    eye_positions_world,
    eye_target_path,
    gaze_rotation,
    head_rotation,
    project_to_crop,
    selfie_phone_pose,
)
from capture.simulate.face import EventRates
from capture.simulate.geometry import NECK_BEHIND_EYES_M, NECK_BELOW_EYES_M, neck_pivot_world_m
from capture.simulate.rig import default_video_spec
from capture.simulate.tagphoto import tag_corners_px
from capture.simulate.take import TakeJob, take_geometry
from protocols import load_protocol, plan_takes

FORWARD_HEAD = np.array([0.0, 0.0, -1.0])
HIGHLIGHT = np.array([[-0.65, 0.8, 0.0], [0.65, 0.8, 0.0], [0.65, 2.0, 0.0], [-0.65, 2.0, 0.0]])


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def test_head_rotation_follows_the_schema_convention():
    rot = head_rotation(90, 0)
    np.testing.assert_allclose(
        rot @ FORWARD_HEAD, [-1, 0, 0], atol=1e-12
    )  # +yaw faces the subject's left (-x)
    assert (head_rotation(0, 30) @ FORWARD_HEAD)[1] == pytest.approx(math.sin(math.radians(30)))  # +pitch up
    yaw, pitch, roll = 20.0, -10.0, 5.0
    composed = head_rotation(yaw, 0) @ head_rotation(0, pitch) @ head_rotation(0, 0, roll)
    np.testing.assert_allclose(head_rotation(yaw, pitch, roll), composed, atol=1e-12)  # R_y R_x R_z
    r = head_rotation(33, -21, 7)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_eyes_at_zero_pose():
    pose = SubjectPose(position_x_m=0.3, position_z_m=2.0, height_m=1.75, yaw_deg=0, pitch_deg=0)
    eyes = eye_positions_world(pose)
    assert eyes["left"][0] < eyes["right"][0]  # facing -z, the subject's right is +x
    np.testing.assert_allclose(eyes["right"] - eyes["left"], [0.063, 0, 0], atol=1e-12)
    mid = (eyes["left"] + eyes["right"]) / 2
    np.testing.assert_allclose(mid, [0.3, 1.75 - 0.115, 2.0], atol=1e-12)


def test_eyes_turn_with_the_head_about_the_neck():
    base = dict(position_x_m=0.0, position_z_m=2.0, height_m=1.75)
    zero = eye_positions_world(SubjectPose(**base, yaw_deg=0, pitch_deg=0))
    left_turn = eye_positions_world(SubjectPose(**base, yaw_deg=90, pitch_deg=0))
    # Facing -x, the subject's right eye is nearer the wall, and both moved towards -x with the face.
    assert left_turn["right"][2] < left_turn["left"][2]
    assert (left_turn["left"][0] + left_turn["right"][0]) / 2 == pytest.approx(-NECK_BEHIND_EYES_M)
    up = eye_positions_world(SubjectPose(**base, yaw_deg=0, pitch_deg=30))
    assert up["left"][1] > zero["left"][1]  # looking up lifts the eyes (the neck is below and behind)
    pivot = neck_pivot_world_m(SubjectPose(**base, yaw_deg=0, pitch_deg=0))
    reach = math.hypot(NECK_BELOW_EYES_M, NECK_BEHIND_EYES_M, 0.0315)
    for yaw, pitch in [(0, 0), (45, 0), (-60, 30), (15, -30)]:
        eyes = eye_positions_world(SubjectPose(**base, yaw_deg=yaw, pitch_deg=pitch))
        assert np.linalg.norm(eyes["left"] - eyes["right"]) == pytest.approx(0.063)
        for e in eyes.values():
            assert np.linalg.norm(e - pivot) == pytest.approx(reach)


def test_a_body_turned_to_face_the_highlight_keeps_its_eyes_and_turns_its_neck():
    base = dict(position_x_m=-1.4, position_z_m=1.2, height_m=1.75, yaw_deg=0, pitch_deg=0)
    facing = math.degrees(math.atan2(-1.4, 1.2))
    square = eye_positions_world(SubjectPose(**base))
    turned_pose = SubjectPose(**base, facing_yaw_deg=facing)
    turned = eye_positions_world(turned_pose)
    # The body turns about the vertical through the eyes: the zero-pose eye midpoint stays put ...
    np.testing.assert_allclose(
        (turned["left"] + turned["right"]) / 2, (square["left"] + square["right"]) / 2, atol=1e-12
    )
    # ... the head looks at the floor point below the highlight's centre, level ...
    forward = turned_pose.head_R_world() @ FORWARD_HEAD
    to_highlight = np.array([1.4, 0.0, -1.2]) / math.hypot(1.4, 1.2)
    assert angle_deg(forward, to_highlight) < 1e-9
    # ... and the neck it turns about is behind the eyes as the body faces, so a head yaw is about it.
    pivot = neck_pivot_world_m(turned_pose)
    assert (pivot - (turned["left"] + turned["right"]) / 2) @ forward == pytest.approx(-NECK_BEHIND_EYES_M)
    yawed = eye_positions_world(dataclasses.replace(turned_pose, yaw_deg=30))
    for side in ("left", "right"):
        assert np.linalg.norm(yawed[side] - pivot) == pytest.approx(np.linalg.norm(turned[side] - pivot))


@pytest.mark.parametrize("protocol", ["paper", "demo"])
def test_position_takes_film_the_face_from_in_front_when_the_subject_faces_the_highlight(protocol: str):
    """Geometry only: facing the bright rectangle with the phone on the line to it, a position take sees
    the face within 40 degrees everywhere on the grid; the same rig facing the wall sees it from up to
    the eye-in-head limit of 45 degrees round and beyond, in the side columns."""
    proto = load_protocol(protocol)
    wall = dataclasses.replace(proto, poses=dataclasses.replace(proto.poses, zero_faces="wall"))
    spec = default_video_spec(proto)
    views: dict[str, list[float]] = {"highlight": [], "wall": []}
    for p in (proto, wall):
        for field in p.fields:
            for take in plan_takes(p, field):
                if take.kind != "position":
                    continue
                job = TakeJob(
                    p, f"S01-{field}", "S01", 1.75, take, spec, EventRates(), 0, Path("."), Path(".")
                )
                views[p.poses.zero_faces].append(take_geometry(job).view_angle_deg())
    assert max(views["highlight"]) < 40
    assert max(views["wall"]) > 60


def test_bad_subject_is_a_named_error():
    with pytest.raises(GeometryError, match="height_m"):
        SubjectPose(0.0, 2.0, 17.5, 0, 0)
    with pytest.raises(GeometryError, match="behind the wall"):
        selfie_phone_pose(SubjectPose(0.0, 0.3, 1.7, 0, 0))


def _eye_mid(pose: SubjectPose) -> np.ndarray:
    eyes = eye_positions_world(dataclasses.replace(pose, yaw_deg=0.0, pitch_deg=0.0))
    return (eyes["left"] + eyes["right"]) / 2


@pytest.mark.parametrize("landscape", [False, True])
def test_selfie_phone_sits_on_the_line_to_the_highlight_with_its_rear_camera_on_it(landscape: bool):
    pose = SubjectPose(-1.4, 1.2, 1.70, 0, 0)  # to the side and near the wall
    target = np.array([0.0, 1.4, 0.0])
    phone = selfie_phone_pose(pose, target_world_m=target, landscape=landscape)
    mid = _eye_mid(pose)
    line = (target - mid) / np.linalg.norm(target - mid)
    along = (phone.C_world_m - mid) @ line
    assert along == pytest.approx(0.35)
    below = phone.C_world_m - (mid + along * line)
    assert np.linalg.norm(below) == pytest.approx(0.05) and below[1] < -0.048
    assert 0 < phone.C_world_m[2] < mid[2]
    assert angle_deg(phone.screen_normal_world, mid - phone.C_world_m) < 10  # the screen faces the subject
    rear_R = phone.rear_camera_R_world()
    assert angle_deg(rear_R[:, 2], target - phone.rear_camera_world_m()) < 1e-6  # aimed at the tag
    # Up as near world up as the aim allows: no roll, the phone's other side level (sideways: the top on
    # the subject's left, so the phone's +x is up).
    held_up, level = (
        (phone.R_world[:, 0], phone.R_world[:, 1]) if landscape else (phone.up_world, phone.R_world[:, 0])
    )
    assert level[1] == pytest.approx(0.0, abs=1e-9) and held_up[1] > 0.99
    for rot in (phone.front_camera_R_world(), rear_R, phone.R_world):
        assert np.linalg.det(rot) == pytest.approx(1.0)
    # The head turns, the phone stays.
    turned = selfie_phone_pose(
        dataclasses.replace(pose, yaw_deg=45, pitch_deg=30), target_world_m=target, landscape=landscape
    )
    np.testing.assert_allclose(turned.C_world_m, phone.C_world_m)
    np.testing.assert_allclose(turned.R_world, phone.R_world)


def test_selfie_phone_without_a_target_looks_straight_at_the_wall():
    pose = SubjectPose(-0.4, 2.5, 1.70, 0, 0)
    phone = selfie_phone_pose(pose)
    eyes = eye_positions_world(pose)
    mid = (eyes["left"] + eyes["right"]) / 2
    assert 0 < phone.C_world_m[2] < mid[2]
    assert mid[2] - phone.C_world_m[2] == pytest.approx(0.35)
    assert mid[1] - phone.C_world_m[1] == pytest.approx(0.05)
    assert angle_deg(phone.screen_normal_world, np.array([0.0, 0.0, 1.0])) < 1.0  # towards the subject
    assert angle_deg(phone.rear_camera_R_world()[:, 2], np.array([0.0, 0.0, -1.0])) < 1.0  # at the wall
    # Unmirrored front image: the subject's right eye (+x) appears on the image's left.
    cam_R, cam_C = phone.front_camera_R_world(), phone.front_camera_world_m()
    u = {side: (cam_R.T @ (e - cam_C)) for side, e in eyes.items()}
    assert u["right"][0] < u["left"][0] and u["right"][2] > 0
    corners = phone.corners_world_m()
    assert np.linalg.norm(corners[1] - corners[0]) == pytest.approx(0.072)
    assert np.linalg.norm(corners[3] - corners[0]) == pytest.approx(0.147)


def test_random_phone_tilt_is_small_and_seeded():
    pose = SubjectPose(0.0, 2.0, 1.8, 0, 0)
    tilts = []
    for seed in range(30):
        a = selfie_phone_pose(pose, np.random.default_rng(seed))
        b = selfie_phone_pose(pose, np.random.default_rng(seed))
        np.testing.assert_array_equal(a.R_world, b.R_world)
        tilts.append(angle_deg(a.screen_normal_world, np.array([0.0, 0.0, 1.0])))
    assert max(tilts) < 10.0 and np.mean(tilts) > 0.5


def test_gaze_rotation_points_the_optical_axis_at_the_target():
    head_R = head_rotation(20, -10)
    eye = np.array([0.0, 1.6, 2.0])
    target = np.array([0.3, 1.2, 1.6])
    rot = gaze_rotation(head_R, eye, target)
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    assert angle_deg(-rot[:, 2], target - eye) < 1e-6
    assert rot[:, 1] @ head_R[:, 1] > 0.8  # the eye's up stays near the head's up
    # Looking along the head's forward is the primary position: eye frame = head frame.
    np.testing.assert_allclose(gaze_rotation(head_R, eye, eye - head_R[:, 2]), head_R, atol=1e-12)
    # A target far off the head's forward, with a 45 degree eye-in-head limit: the eye stops on the way.
    side = eye + head_rotation(85, -10) @ FORWARD_HEAD
    off = angle_deg(side - eye, -head_R[:, 2])
    assert off > 55
    limited = gaze_rotation(head_R, eye, side, max_eye_in_head_deg=45)
    assert angle_deg(-limited[:, 2], -head_R[:, 2]) == pytest.approx(45.0)
    assert angle_deg(-limited[:, 2], side - eye) == pytest.approx(off - 45.0, abs=1e-6)


def test_eye_target_path_wanders_smoothly_near_the_phone():
    pose = SubjectPose(0.0, 2.0, 1.7, 15, 0)
    phone = selfie_phone_pose(pose)
    path = eye_target_path(pose, phone, 900, np.random.default_rng(3))
    assert path.shape == (900, 3)
    np.testing.assert_array_equal(path, eye_target_path(pose, phone, 900, np.random.default_rng(3)))
    assert not np.allclose(path, eye_target_path(pose, phone, 900, np.random.default_rng(4)))
    eyes = eye_positions_world(SubjectPose(0.0, 2.0, 1.7, 0, 0))
    mid = (eyes["left"] + eyes["right"]) / 2
    to_phone = phone.C_world_m - mid
    offsets = np.array([angle_deg(p - mid, to_phone) for p in path])
    assert offsets.max() < 15.5 and offsets.mean() > 3.0
    dirs = (path - mid) / np.linalg.norm(path - mid, axis=1, keepdims=True)
    steps = np.degrees(np.arccos(np.clip(np.sum(dirs[1:] * dirs[:-1], axis=1), -1, 1)))
    assert np.median(steps) < 0.1  # mostly fixations
    assert 1.0 < steps.max() < 10.0  # saccades, spread over a few frames
    assert (steps > 1.0).sum() >= 5


@pytest.mark.parametrize("n_frames", [1, 5, 29, 31])
def test_short_target_paths_have_the_asked_length(n_frames: int):
    pose = SubjectPose(0.0, 2.0, 1.7, 0, 0)
    path = eye_target_path(pose, selfie_phone_pose(pose), n_frames, np.random.default_rng(0))
    assert path.shape == (n_frames, 3) and np.isfinite(path).all()


def test_a_crop_pastes_into_the_frame_at_the_projected_eye():
    pose = SubjectPose(0.2, 2.0, 1.7, 10, 5)
    phone = selfie_phone_pose(pose, np.random.default_rng(0))
    head_R = head_rotation(pose.yaw_deg, pose.pitch_deg)
    eye = eye_positions_world(pose)["left"]
    scene = build_eye_scene(pose, phone, HIGHLIGHT, "left", gaze_rotation(head_R, eye, phone.C_world_m))
    K = np.array([[3000.0, 0.0, 1079.5], [0.0, 3000.0, 1919.5], [0.0, 0.0, 1.0]])
    cam_R = phone.front_camera_R_world()
    u, v, side_px = eye_crop_in_frame(scene, cam_R, K, crop_mm=14.0)
    # Any world point near the eye lands where the crop's pixel grid, scaled and shifted, says it does.
    rng = np.random.default_rng(1)
    pts = scene.limbus_centre_world_m() + rng.uniform(-0.006, 0.006, size=(20, 3))
    size = 200
    crop_xy = project_to_crop(scene, pts, size, 14.0)
    p_cam = (pts - scene.camera_world_m) @ cam_R
    frame = (p_cam @ K.T)[:, :2] / p_cam[:, 2:]
    centre = (size - 1) / 2
    pasted = np.column_stack([u, v]) + (crop_xy - centre) * side_px / size
    np.testing.assert_allclose(pasted, frame, atol=1e-6)
    assert 100 < side_px < 140  # 14 mm at about 0.35 m with f = 3000 px


@pytest.mark.parametrize(("protocol", "rotation_deg"), [("paper", 0), ("demo", 0), ("demo", 90)])
def test_every_planned_tag_photo_shows_the_tag_and_the_phone_is_between_the_eyes_and_the_wall(
    protocol: str, rotation_deg: int
):
    """Geometry only (no rendering): the tag's corners project inside the rear camera's photo."""
    proto = load_protocol(protocol)
    spec = default_video_spec(proto, rotation_deg=rotation_deg)
    seen = total = 0
    for field in proto.fields:
        tag = proto.field_spec(field).apriltag
        for height in proto.subject_heights_m:
            for take in plan_takes(proto, field):
                job = TakeJob(
                    proto, f"S01-{field}", "S01", height, take, spec, EventRates(), 0, Path("."), Path(".")
                )
                geo = take_geometry(job)
                mid = _eye_mid(geo.pose)
                line = np.asarray(tag.centre_world_m) - mid
                along = (geo.phone.C_world_m - mid) @ line / (line @ line)
                assert 0 < along < 1 and 0.05 < geo.phone.C_world_m[2] < mid[2], take.take_id
                corners, in_view = tag_corners_px(geo.rear_camera, geo.rear_R, geo.rear_C, tag)
                total += 1
                seen += in_view
                if not in_view:
                    # Only a subject in the first row, the phone a hand's width from the screen, can miss
                    # it: the tag is then bigger than half the photo's short side.
                    depth = float(geo.rear_R[:, 2] @ (np.asarray(tag.centre_world_m) - geo.rear_C))
                    side_px = geo.rear_camera.fx * tag.size_m / depth
                    short_px = min(geo.rear_camera.width, geo.rear_camera.height)
                    assert take.region_row == 1 and side_px > short_px / 2, (take.take_id, height, side_px)
    assert seen / total > (0.98 if protocol == "paper" else 0.999), (seen, total)
