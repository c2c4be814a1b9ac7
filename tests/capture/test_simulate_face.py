"""The face photo behind simulated selfies: located once, lids painted shut, opened again per frame; and
the injected events' timing and shapes."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from capture.simulate.face import (
    EYES,
    EventRates,
    EyeOpening,
    FaceError,
    apply_homography,
    blink_openness,
    face_homography,
    load_face_image,
    locate_face,
    plan_events,
    stroke_mask,
)
from capture.simulate.rig import default_video_spec
from capture.simulate.tagphoto import world_to_camera
from capture.simulate.take import TakeJob, face_targets_px, take_geometry
from capture.simulate.video import motion_blur_kernel
from protocols import load_protocol, plan_takes

pytest.importorskip("mediapipe")


@pytest.fixture(scope="module")
def astronaut():
    name, rgb = load_face_image()
    return rgb, locate_face(rgb, name)


def test_the_default_face_is_located_with_the_subjects_own_sides(astronaut):
    rgb, face = astronaut
    assert rgb.shape == (512, 512, 3)
    # Unmirrored: the subject's left eye appears on the image's right.
    assert face.iris_centre_px["left"][0] > face.iris_centre_px["right"][0]
    assert 35 < face.inter_ocular_px < 50
    for side in ("left", "right"):
        assert 0.06 < face.iris_radius_px[side] / face.inter_ocular_px < 0.13
        assert face.upper_lid_px[side][:, 1].mean() < face.lower_lid_px[side][:, 1].mean()
    assert 0.7 < face.mouth_below_eyes_ratio < 1.3


def test_the_lids_are_painted_shut_and_nothing_else_changes(astronaut):
    rgb, face = astronaut
    diff = np.abs(face.closed.astype(int) - rgb.astype(int)).sum(axis=2)
    for side in ("left", "right"):
        x, y = np.round(face.iris_centre_px[side]).astype(int)
        # The dark iris of the photo is gone: skin-bright now.
        assert (
            face.closed[y - 1 : y + 2, x - 1 : x + 2].mean() > rgb[y - 1 : y + 2, x - 1 : x + 2].mean() + 20
        )
    assert diff[300:, :].max() == 0 and diff[:, :150].max() == 0


def test_a_photo_without_a_face_is_refused(tmp_path: Path):
    with pytest.raises(FaceError, match="no face"):
        locate_face(np.full((256, 256, 3), 128, np.uint8), "grey")
    with pytest.raises(FaceError, match="no such face photo"):
        load_face_image(tmp_path / "missing.jpg")


def test_real_face_photos_are_located(shared_data: Path):
    name, rgb = load_face_image(shared_data / "faces" / "fr_obama-1080p.jpg")
    face = locate_face(rgb, name)
    assert face.iris_centre_px["left"][0] > face.iris_centre_px["right"][0]
    assert face.inter_ocular_px > 50


def test_the_homography_puts_eyes_mouth_and_brow_on_their_targets(astronaut):
    _, face = astronaut
    targets = {
        "left": np.array([700.0, 400.0]),
        "right": np.array([500.0, 405.0]),
        "mouth": np.array([602.0, 600.0]),
        "brow": np.array([598.0, 215.0]),  # not the mouth's mirror image: a plane seen in perspective
    }
    H = face_homography(face, targets)
    left, right, mouth = face.iris_centre_px["left"], face.iris_centre_px["right"], face.mouth_centre_px
    src = np.array([left, right, mouth, left + right - mouth])
    assert np.allclose(
        apply_homography(H, src), [targets[k] for k in ("left", "right", "mouth", "brow")], atol=1e-3
    )
    # without a brow, the brow keeps the photo's place: the affine map through the other three
    del targets["brow"]
    A = face_homography(face, targets)
    assert np.allclose(A[2], [0.0, 0.0, 1.0], atol=1e-9)
    assert np.allclose(
        apply_homography(A, src[:3]), [targets[k] for k in ("left", "right", "mouth")], atol=1e-3
    )


def test_a_head_turned_in_depth_draws_its_nearer_eye_as_much_larger_as_its_nearer_eyeball(astronaut):
    """At a 30 degree view the nearer eye is ~3 cm closer: the photo around it (lids, lashes) must grow as
    its limbus does, as 1 / depth (an affine map of the photo drew both eyes at one scale around eyeballs
    9-10 % apart). Measured across the eye, along the photo's vertical: along the turn, a plane receding
    in depth is foreshortened more on its far side as well."""
    _, face = astronaut
    proto = load_protocol("demo")
    spec = default_video_spec(proto)
    take = next(t for t in plan_takes(proto, "D2") if t.yaw_deg == 30 and t.position == "centre")
    job = TakeJob(proto, "S01-D2", "S01", 1.7, take, spec, EventRates(), 0, Path("."), Path("."))
    geo = take_geometry(job)
    H = face_homography(face, face_targets_px(geo, face))
    depth = {
        s: float(world_to_camera(geo.front_R, geo.front_C, geo.eyes_world_m[s][None])[0, 2]) for s in EYES
    }
    near, far = sorted(EYES, key=depth.get)
    limbus_ratio = depth[far] / depth[near]  # the projected limbus radius goes as 1 / depth
    step = np.array([0.0, 0.1 * face.inter_ocular_px])
    drawn = {}
    for s in EYES:
        c = face.iris_centre_px[s]
        a, b = apply_homography(H, np.array([c - step, c + step]))
        drawn[s] = float(np.linalg.norm(b - a))
    assert limbus_ratio > 1.05
    assert drawn[near] / drawn[far] == pytest.approx(limbus_ratio, rel=0.02)


def test_lid_masks_close_with_openness(astronaut):
    _, face = astronaut
    A = np.array([[4.0, 0, 0], [0, 4.0, 0]])  # the photo four times larger
    eye = EyeOpening(face, "right", A, (2048, 2048), margin_px=8)
    areas = [float(eye.masks(o)[0].sum()) for o in (1.0, 0.6, 0.3, 0.0)]
    assert areas[0] > areas[1] > areas[2] > areas[3] == 0.0
    poly = np.vstack([eye.upper, eye.lower[::-1]]).astype(np.float32)
    assert areas[0] == pytest.approx(cv2.contourArea(poly), rel=0.05)
    assert eye.aperture_px(0.5) == pytest.approx(eye.natural_aperture_px / 2)
    assert 0.2 * eye.width_px < eye.natural_aperture_px < 0.5 * eye.width_px  # eyes are wider than open


def test_lids_follow_the_eyes_vertical_gaze(astronaut):
    _, face = astronaut
    A = np.array([[4.0, 0, 0], [0, 4.0, 0]])
    eye = EyeOpening(face, "right", A, (2048, 2048), margin_px=40)
    centre = (eye.upper.mean(axis=0) + eye.lower.mean(axis=0)) / 2
    up = centre - 10.0 * eye._v  # an iris 10 px higher along the eye's own vertical
    assert eye.lift_px(tuple(up), centre) == pytest.approx(10.0)
    assert eye.lift_px(tuple(centre + 10.0 * eye._v), centre) == pytest.approx(-10.0)
    # The upper lid moves with it one to one, the lower lid 0.4 of that: looking up widens the opening.
    np.testing.assert_allclose(eye.upper_at(1.0, 10.0), eye.upper - 10.0 * eye._v, atol=1e-9)
    np.testing.assert_allclose(eye.lower_at(10.0), eye.lower - 4.0 * eye._v, atol=1e-9)
    assert eye.aperture_px(1.0, 10.0) == pytest.approx(eye.natural_aperture_px + 6.0)
    assert eye.aperture_px(0.5, -10.0) == pytest.approx((eye.natural_aperture_px - 6.0) / 2)
    # The opening's mask moves up with the lids (its centroid by between 4 and 10 px).
    ys = np.arange(eye.masks(1.0)[0].shape[0])[:, None]
    rest, lifted = eye.masks(1.0)[0], eye.masks(1.0, 10.0)[0]
    shift = (rest * ys).sum() / rest.sum() - (lifted * ys).sum() / lifted.sum()
    assert 4.0 < shift < 10.0 and lifted.sum() > rest.sum()


def test_blinks_close_then_reopen():
    assert blink_openness(0.0) == pytest.approx(1.0, abs=0.05)
    assert blink_openness(0.35) == 0.0
    assert blink_openness(0.999) == pytest.approx(1.0, abs=0.01)
    phases = np.linspace(0, 1, 50)
    values = [blink_openness(p) for p in phases]
    assert min(values) == 0.0 and np.argmin(values) < 25  # shutting is faster than reopening


@pytest.mark.parametrize(("length", "angle"), [(3.0, 0.0), (9.5, 30.0), (24.0, 135.0)])
def test_motion_blur_kernels_are_normalised_centred_lines(length, angle):
    k = motion_blur_kernel(length, angle)
    assert k.shape[0] == k.shape[1] and k.shape[0] % 2 == 1
    assert k.sum() == pytest.approx(1.0, abs=1e-5)
    ys, xs = np.mgrid[0 : k.shape[0], 0 : k.shape[1]]
    c = (k.shape[0] - 1) / 2
    assert (k * xs).sum() == pytest.approx(c, abs=0.05) and (k * ys).sum() == pytest.approx(c, abs=0.05)
    d = np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle))])
    along = ((xs - c) * d[0] + (ys - c) * d[1])[k > k.max() * 0.2]
    assert along.max() - along.min() == pytest.approx(length - 1, abs=2.0)


def test_events_do_not_overlap_and_follow_their_rates():
    times = np.arange(0, 1200.0, 1 / 30)
    rates = EventRates(motion_blur_per_s=0.2, blink_per_s=0.3, occlusion_per_s=0.1)
    events = plan_events(rates, times, 200.0, np.random.default_rng(0))
    assert all(a.end_frame <= b.start_frame for a, b in zip(events, events[1:]))
    counts = {k: sum(e.kind == k for e in events) for k in ("motion_blur", "blink", "occlusion")}
    # 1200 s: expected 240, 360 and 120 events; +-20 % is over two standard deviations for each.
    for kind, rate in (("motion_blur", 0.2), ("blink", 0.3), ("occlusion", 0.1)):
        assert 0.8 < counts[kind] / (rate * 1200) < 1.2, (kind, counts[kind])
    occl = [e for e in events if e.kind == "occlusion"]
    assert {e.occluder for e in occl} == {"lid", "lashes", "hair", "lock"} and {e.eye for e in occl} == {
        "left",
        "right",
    }
    # a lock of hair hides the whole spot (spot missing); the others a share of it (spot occluded)
    assert all(e.strength == 1.0 for e in occl if e.occluder == "lock")
    assert all(0.3 <= e.strength <= 0.9 for e in occl if e.occluder != "lock")
    assert plan_events(EventRates(0, 0, 0), times, 200.0, np.random.default_rng(0)) == []
    with pytest.raises(ValueError, match="blink_per_s"):
        EventRates(blink_per_s=-1)


@pytest.mark.parametrize("angle", [-35.0, 0.0, 20.0, 35.0])
def test_a_lock_of_hair_hides_the_whole_spot_and_a_strand_only_part(angle):
    """A 2:1 rectangular spot (the window's reflection) 24 x 12 px in a 120 x 80 eye box."""
    spot = np.zeros((80, 120), np.float32)
    spot[34:46, 48:72] = 1.0
    centre = np.array([59.5, 39.5])
    radius = float(np.sqrt(spot.sum() / np.pi))
    lid = np.array([[0.0, 10.0], [119.0, 10.0]])
    rng = np.random.default_rng(5)
    lock = stroke_mask((120, 80), centre, radius, "lock", 1.0, angle, rng, lid)
    assert (spot * lock).sum() / spot.sum() > 0.99
    strand = stroke_mask((120, 80), centre, radius, "hair", 0.4, angle, rng, lid)
    assert 0.15 < (spot * strand).sum() / spot.sum() < 0.75
