"""The corneal ray tracer: surface, reflection law, mirror magnification, and the rendered crop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from capture.simulate import (
    CAP_DEPTH_MM,
    LIMBUS_RADIUS_MM,
    R_MM,
    EyeScene,
    P,
    SceneError,
    intersect_cornea,
    measure_spot,
    project_to_crop,
    reflect,
    render_eye,
)

FOCAL_MM = R_MM / 2  # a convex mirror's focal length


def surface(p: np.ndarray) -> np.ndarray:
    return p[:, 0] ** 2 + p[:, 1] ** 2 + P * p[:, 2] ** 2 - 2 * R_MM * p[:, 2]


def rectangle(width_m: float, height_m: float, centre: tuple[float, float, float]) -> np.ndarray:
    cx, cy, cz = centre
    hw, hh = width_m / 2, height_m / 2
    return np.array(
        [[cx - hw, cy - hh, cz], [cx + hw, cy - hh, cz], [cx + hw, cy + hh, cz], [cx - hw, cy + hh, cz]]
    )


def frontal_scene(
    distance_m: float = 2.0, width_m: float = 1.3, height_m: float = 1.2, phone: np.ndarray | None = None
) -> EyeScene:
    """An eye looking along -z at a wall ``distance_m`` away, the camera 0.35 m in front on its axis."""
    apex = np.array([0.0, 1.5, distance_m])
    return EyeScene(
        eye_R_world=np.eye(3),
        apex_world_m=apex,
        camera_world_m=apex - np.array([0.0, 0.0, 0.35]),
        camera_up_world=np.array([0.0, 1.0, 0.0]),
        highlight_corners_world_m=rectangle(width_m, height_m, (0.0, 1.5, 0.0)),
        phone_corners_world_m=phone,
    )


def spot_extent_px(mask: np.ndarray) -> tuple[int, int]:
    ys, xs = np.nonzero(mask > 0.5)
    return int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)


def test_cap_depth_matches_the_limbus():
    assert abs(CAP_DEPTH_MM - 2.164) < 5e-4
    # The paper's parameterisation: lambda(t) = sqrt(-p t^2 + 2 R t) is the limbus radius at t_b.
    assert np.sqrt(-P * CAP_DEPTH_MM**2 + 2 * R_MM * CAP_DEPTH_MM) == pytest.approx(LIMBUS_RADIUS_MM)


def test_hits_lie_on_the_cap_with_outward_unit_normals_and_obey_the_reflection_law():
    rng = np.random.default_rng(1)
    n = 4000
    origins = np.column_stack([rng.uniform(-30, 30, n), rng.uniform(-30, 30, n), np.full(n, -300.0)])
    targets = np.column_stack([rng.uniform(-7, 7, n), rng.uniform(-7, 7, n), rng.uniform(0, 3, n)])
    dirs = targets - origins
    hit, pts, normals = intersect_cornea(origins, dirs)
    assert 1000 < hit.sum() < n  # some hit, some miss
    p, nrm, d = pts[hit], normals[hit], dirs[hit] / np.linalg.norm(dirs[hit], axis=1, keepdims=True)
    assert np.abs(surface(p)).max() < 1e-8
    assert p[:, 2].min() >= -1e-9 and p[:, 2].max() <= CAP_DEPTH_MM + 1e-9
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-12)
    # Outward: a step along the normal leaves the eye, a step against it enters.
    assert (surface(p + 1e-3 * nrm) > 0).all() and (surface(p - 1e-3 * nrm) < 0).all()
    assert (np.sum(d * nrm, axis=1) < 0).all()  # rays from outside meet the outside face
    r = reflect(d, nrm)
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(-d * nrm, axis=1), np.sum(r * nrm, axis=1), atol=1e-12)  # equal angles
    np.testing.assert_allclose(np.einsum("ij,ij->i", np.cross(d, nrm), r), 0.0, atol=1e-12)  # coplanar
    # Misses carry NaN rows, so they cannot be used by mistake.
    assert np.isnan(pts[~hit]).all() and np.isnan(normals[~hit]).all()


def test_normal_at_the_apex_points_out_of_the_eye():
    hit, pts, normals = intersect_cornea(np.array([[0.0, 0.0, -100.0]]), np.array([[0.0, 0.0, 1.0]]))
    assert hit[0]
    np.testing.assert_allclose(pts[0], [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(normals[0], [0, 0, -1], atol=1e-12)


def test_rays_outside_the_limbus_or_past_the_cap_miss():
    origins = np.array([[5.6, 0.0, -50.0], [0.0, -5.7, -50.0], [30.0, 0.0, 8.0]])
    # Parallel to the axis just outside the limbus; and sideways into the ellipsoid well behind the cap.
    dirs = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    hit, _, _ = intersect_cornea(origins, dirs)
    assert not hit.any()
    inside, _, _ = intersect_cornea(np.array([[5.4, 0.0, -50.0]]), np.array([[0.0, 0.0, 1.0]]))
    assert inside[0]


def test_bad_shapes_are_named_errors():
    with pytest.raises(SceneError, match=r"\(N, 3\)"):
        intersect_cornea(np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(SceneError, match="highlight_corners"):
        dataclasses.replace(frontal_scene(), highlight_corners_world_m=np.zeros((3, 3)))
    with pytest.raises(SceneError, match="rotation"):
        dataclasses.replace(frontal_scene(), eye_R_world=np.diag([1.0, 1.0, -1.0]))


def test_window_two_metres_away_spans_44_by_42_px_in_a_14_mm_crop():
    r = render_eye(frontal_scene(2.0), size_px=256, crop_mm=14.0, supersample=1)
    w_px, h_px = spot_extent_px(r.spot_mask)
    px_per_mm = 256 / 14.0
    assert w_px == pytest.approx(1.3 * FOCAL_MM / 2.0 * px_per_mm, rel=0.10)
    assert h_px == pytest.approx(1.2 * FOCAL_MM / 2.0 * px_per_mm, rel=0.10)
    assert w_px == pytest.approx(44, rel=0.10) and h_px == pytest.approx(42, rel=0.10)


@pytest.mark.parametrize("distance_m", [1.0, 2.0, 4.0])
def test_small_object_images_at_h_f_over_d(distance_m: float):
    crop_mm = 4.0
    r = render_eye(frontal_scene(distance_m, 0.3, 0.3), size_px=256, crop_mm=crop_mm, supersample=1)
    w_px, h_px = spot_extent_px(r.spot_mask)
    expected_px = 0.3 * FOCAL_MM / distance_m * 256 / crop_mm
    assert w_px == pytest.approx(expected_px, rel=0.10)
    assert h_px == pytest.approx(expected_px, rel=0.10)


def test_render_is_consistent_and_the_spot_outshines_the_eye():
    phone = rectangle(0.072, 0.147, (0.0, 1.45, 3.0 - 0.35))
    scene = frontal_scene(3.0, phone=phone)
    r = render_eye(scene, size_px=128, crop_mm=14.0, supersample=2)
    assert r.rgb.shape == (128, 128, 3) and r.rgb.dtype == np.float32
    assert r.rgb.min() >= 0.0 and r.rgb.max() <= 1.0
    assert r.mm_per_px == pytest.approx(14.0 / 128)
    # Frontal view: the cornea covers the limbus disc, the pupil its 2 mm disc.
    assert r.cornea_mask.sum() * r.mm_per_px**2 == pytest.approx(np.pi * LIMBUS_RADIUS_MM**2, rel=0.02)
    assert r.pupil_mask.sum() * r.mm_per_px**2 == pytest.approx(np.pi * 2.0**2, rel=0.03)
    assert r.limbus_radius_px == pytest.approx(5.5 / r.mm_per_px)
    assert r.limbus_centre_px == (63.5, 63.5)
    # The spot and the phone's hole are disjoint parts of the cornea, and together make the unoccluded spot.
    bare = render_eye(dataclasses.replace(scene, phone_corners_world_m=None), 128, 14.0, 2)
    assert r.phone_hole_fraction > 0.3
    np.testing.assert_allclose(r.spot_mask + r.phone_mask, bare.spot_mask, atol=1e-6)
    assert (r.spot_mask + r.phone_mask <= r.cornea_mask + 1e-6).all()
    assert r.spot_area_mm2 == pytest.approx(measure_spot(scene, 128, 14.0, 2).spot_area_mm2)
    # Fully covered spot pixels are saturated; nothing else comes close.
    grey = r.rgb.mean(axis=2)
    spot = r.spot_mask == 1.0
    elsewhere = (r.spot_mask == 0) & (r.phone_mask == 0)
    assert spot.sum() > 20
    assert grey[spot].min() > grey[elsewhere].max() + 0.15


def test_iris_ground_truth_matches_the_projected_limbus():
    # An oblique eye: the limbus circle projects to an ellipse; the iris mask's edge must run along it.
    yaw = np.radians(25.0)
    rot = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    scene = dataclasses.replace(frontal_scene(2.0), eye_R_world=rot)
    r = render_eye(scene, size_px=128, crop_mm=14.0, supersample=4)
    theta = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring_eye = np.column_stack([LIMBUS_RADIUS_MM * np.cos(theta), LIMBUS_RADIUS_MM * np.sin(theta)])
    ring_eye = np.column_stack([ring_eye, np.full(24, CAP_DEPTH_MM)]) / 1000.0
    ring_world = scene.apex_world_m + ring_eye @ rot.T
    xy = project_to_crop(scene, ring_world, 128, 14.0)
    centre_xy = project_to_crop(scene, scene.limbus_centre_world_m()[None, :], 128, 14.0)[0]
    np.testing.assert_allclose(centre_xy, r.limbus_centre_px, atol=1e-9)
    iris = r.iris_mask + r.pupil_mask
    # Just inside the projected ring it is iris, just outside it is not.
    inward = centre_xy + (xy - centre_xy) * 0.93
    outward = centre_xy + (xy - centre_xy) * 1.07
    at = lambda pts: iris[np.round(pts[:, 1]).astype(int), np.round(pts[:, 0]).astype(int)]  # noqa: E731
    assert (at(inward) > 0.9).all() and (at(outward) < 0.1).all()


def test_iris_texture_is_deterministic_per_seed():
    a = render_eye(dataclasses.replace(frontal_scene(), iris_seed=4), 64, 14.0, 1)
    b = render_eye(dataclasses.replace(frontal_scene(), iris_seed=4), 64, 14.0, 1)
    c = render_eye(dataclasses.replace(frontal_scene(), iris_seed=5), 64, 14.0, 1)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    iris = a.iris_mask == 1.0
    assert np.abs(a.rgb[iris] - c.rgb[iris]).mean() > 0.01
