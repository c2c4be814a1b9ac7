"""The simulator's rear-camera photos: AprilTags that libapriltag reads with the right id and pose, and
ChArUco views from which OpenCV recovers the camera's focal length."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pupil_apriltags
import pytest
import simplejpeg
import yaml

from capture.phone_pose import safe_detector
from capture.simulate.charuco import BOARD_FILE, CharucoSpec, write_calibration
from capture.simulate.tagphoto import (
    REAR_CAMERA,
    PinholeCamera,
    encode_jpeg,
    render_tag_photo,
    tag_texture,
)
from protocols import load_protocol

# A camera looking at the wall (-z): image x = +x_world, y = -y_world.
FACING_WALL = np.column_stack([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])


def _rot(rx: float, ry: float, rz: float) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.radians([rx, ry, rz]))
    return R


def _angle_deg(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(A.T @ B) - 1) / 2, -1, 1))))


@pytest.fixture(scope="module")
def detector() -> pupil_apriltags.Detector:
    # nthreads=1 corrupts libapriltag's heap on large photos of a noisy wall without a tag (3.1.0, seen
    # here as segfaults in Detector.__del__); two threads do not.
    return safe_detector(families="tag36h11", quad_decimate=2.0, nthreads=2)


@pytest.mark.parametrize(
    ("tilt", "centre"),
    [((0, 0, 0), (0.05, 1.35, 2.0)), ((8, -12, 5), (-0.4, 1.2, 3.0)), ((-5, 10, -8), (0.3, 1.5, 1.6))],
)
def test_tag_photo_is_read_with_its_id_and_pose(detector, tilt, centre):
    field = load_protocol("demo").field_spec("D2")
    cam = REAR_CAMERA.transposed()  # portrait, as a phone held upright stores it
    R = FACING_WALL @ _rot(*tilt)
    photo = render_tag_photo(cam, R, np.array(centre), field, np.random.default_rng(1))
    assert photo.in_view
    grey = simplejpeg.decode_jpeg(encode_jpeg(photo.image), colorspace="GRAY")[:, :, 0]
    assert grey.shape == (cam.height, cam.width)
    dets = detector.detect(
        grey,
        estimate_tag_pose=True,
        camera_params=(cam.fx, cam.fy, cam.cx, cam.cy),
        tag_size=field.apriltag.size_m,
    )
    assert [d.tag_id for d in dets] == [field.apriltag.tag_id]
    d = dets[0]
    assert d.hamming == 0 and d.decision_margin > 50
    # pupil_apriltags puts pixel centres at +0.5 (NOTES.md); the corner order matches the truth's.
    assert np.abs(d.corners - 0.5 - photo.corners_px).max() < 1.0
    assert _angle_deg(d.pose_R, photo.pose_R) < 1.0
    dist = float(np.linalg.norm(photo.pose_t))
    assert np.linalg.norm(d.pose_t.ravel() - photo.pose_t) < 0.01 * dist


def test_opencv_tag_drawing_needs_the_half_turn(detector):
    """Without the 180-degree turn libapriltag would still decode the tag, but rotated: pin our choice."""
    tex = tag_texture(5, 20)
    img = np.full((400, 400), 255, np.uint8)
    img[40:200, 40:200] = tex
    d = detector.detect(img)[0]
    assert d.tag_id == 5
    # libapriltag's first corner is the tag's (-1, +1) corner: bottom-left of an upright tag.
    assert d.corners[0][0] < 120 and d.corners[0][1] > 120


def test_a_tag_out_of_view_is_flagged_and_not_found(detector):
    field = load_protocol("demo").field_spec("D2")
    cam = REAR_CAMERA.transposed()
    # Standing far to the side close to the wall, phone parallel to it: the tag is outside the view.
    photo = render_tag_photo(cam, FACING_WALL, np.array([-1.2, 1.3, 0.5]), field, np.random.default_rng(2))
    assert not photo.in_view
    assert detector.detect(photo.image) == []


def test_charuco_photos_recover_the_focal_length(tmp_path: Path):
    # A 3 MP camera with the 12 MP camera's field of view keeps the test quick; the code path is the same.
    cam = PinholeCamera(1512, 2016, 750.0 * 1.5, 750.0 * 1.5, 755.5, 1007.5)
    photos = write_calibration(tmp_path, cam, np.random.default_rng(4), n_views=12)
    doc = yaml.safe_load((tmp_path / BOARD_FILE).read_text())
    spec = CharucoSpec(
        dictionary=doc["dictionary"],
        squares_x=doc["squares_x"],
        squares_y=doc["squares_y"],
        square_m=doc["square_m"],
        marker_m=doc["marker_m"],
    )
    assert doc["legacy_pattern"] is False
    board = spec.board()  # what an ingest tool builds from charuco.yaml alone
    detector = cv2.aruco.CharucoDetector(board)
    obj, img = [], []
    for p in photos:
        grey = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
        assert grey.shape == (cam.height, cam.width)
        corners, ids, _, _ = detector.detectBoard(grey)
        assert ids is not None and len(ids) >= 30
        o, i = board.matchImagePoints(corners, ids)
        obj.append(o)
        img.append(i)
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, (cam.width, cam.height), None, None)
    assert rms < 0.5
    assert abs(K[0, 0] / cam.fx - 1) < 0.01
    assert abs(K[1, 1] / cam.fy - 1) < 0.01
    assert abs(K[0, 2] - cam.cx) < 0.02 * cam.width
    assert np.abs(dist).max() < 0.1  # the simulated lens has no distortion
