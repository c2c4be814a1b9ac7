"""Ray tracer for the corneal reflection: an eye crop as the selfie camera sees it.

Cornea model (Nishino and Nayar, IJCV 2006; the paper's Fig. 4): an ellipsoid of revolution in the *eye
frame*, origin at the corneal apex, ``z`` into the eye, ``x`` to the subject's right and ``y`` up when the
eye looks straight ahead (the eye frame then equals the head frame of ``protocols.schema``)::

    x^2 + y^2 + p z^2 - 2 R z = 0,   0 <= z <= t_b,   R = 7.8 mm, e = 0.5, p = 1 - e^2

The cap ends at the limbus (radius 5.5 mm, depth t_b = 2.164 mm), where it meets the eyeball sphere
(centre 13 mm behind the apex). Eye-frame lengths are millimetres; everything at the scene level
(:class:`EyeScene`) is in metres in the world frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

R_MM = 7.8
ECCENTRICITY = 0.5
P = 1.0 - ECCENTRICITY**2
LIMBUS_RADIUS_MM = 5.5
# Depth of the limbus plane: the root of p t^2 - 2 R t + r_l^2 = 0 nearer the apex.
CAP_DEPTH_MM = (R_MM - math.sqrt(R_MM**2 - P * LIMBUS_RADIUS_MM**2)) / P
APEX_TO_ROTATION_CENTRE_MM = 13.0
# The eyeball sphere is centred on the rotation centre and passes through the limbus, so cornea and
# sclera join without a gap (12.15 mm, close to the anatomical 12 mm).
EYEBALL_RADIUS_MM = math.hypot(LIMBUS_RADIUS_MM, APEX_TO_ROTATION_CENTRE_MM - CAP_DEPTH_MM)

# Shading. The cornea reflects about 2.5 % (Fresnel, n = 1.376, near normal incidence). Scene radiances
# are in units of the diffuse white of the exposure; a bright window is tens of times brighter than the
# lit face, so the reflected highlight saturates: 60 * 0.025 * 1.0 = 1.5 before clipping.
CORNEA_REFLECTANCE = 0.025
SPECULAR_EXPOSURE = 60.0
_SCLERA_RGB = np.array([0.74, 0.70, 0.66], dtype=np.float32)
_VESSEL_RGB = np.array([0.62, 0.36, 0.34], dtype=np.float32)
_SKIN_RGB = np.array([0.62, 0.46, 0.40], dtype=np.float32)
_PUPIL_RGB = np.array([0.015, 0.012, 0.012], dtype=np.float32)
_IRIS_PALETTES = np.array(
    [
        [0.30, 0.17, 0.08],  # brown
        [0.20, 0.11, 0.05],  # dark brown
        [0.36, 0.30, 0.14],  # hazel
        [0.24, 0.32, 0.22],  # green
        [0.26, 0.36, 0.46],  # blue
        [0.34, 0.38, 0.40],  # grey
    ],
    dtype=np.float32,
)


class SceneError(ValueError):
    """An eye scene is malformed (wrong shapes, degenerate directions); the message says what was expected."""


def intersect_cornea(origins_mm: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hit the corneal cap with rays in the eye frame.

    ``origins_mm`` (N, 3) in millimetres, ``dirs`` (N, 3) directions (need not be unit). Returns the hit
    mask (N,), the hit points (N, 3) in mm and the outward unit normals (N, 3); rows of misses are NaN.
    The nearer positive root of the quadric is taken and kept only inside the cap (0 <= z <= t_b); a ray
    whose first crossing of the ellipsoid lies behind the limbus misses (the eyeball is there).
    """
    o = np.asarray(origins_mm, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise SceneError(f"expected origins and dirs of shape (N, 3), got {o.shape} and {d.shape}")
    a = d[:, 0] ** 2 + d[:, 1] ** 2 + P * d[:, 2] ** 2
    b = 2.0 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1] + P * o[:, 2] * d[:, 2] - R_MM * d[:, 2])
    c = o[:, 0] ** 2 + o[:, 1] ** 2 + P * o[:, 2] ** 2 - 2.0 * R_MM * o[:, 2]
    disc = b * b - 4.0 * a * c
    ok = (disc >= 0.0) & (a > 0.0)
    sq = np.sqrt(np.where(ok, disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_near = (-b - sq) / (2.0 * a)
        t_far = (-b + sq) / (2.0 * a)
    # From outside (c > 0) the near root is the entry; from inside only the far root is ahead.
    t = np.where(t_near > 1e-9, t_near, t_far)
    ok &= t > 1e-9
    pts = o + t[:, None] * d
    z = pts[:, 2]
    hit = ok & (z >= -1e-9) & (z <= CAP_DEPTH_MM)
    normals = np.stack([pts[:, 0], pts[:, 1], P * z - R_MM], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    pts[~hit] = np.nan
    normals[~hit] = np.nan
    return hit, pts, normals


def reflect(d: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Mirror directions ``d`` (N, 3) about unit normals ``n`` (N, 3): d' = d - 2 (d.n) n."""
    d = np.asarray(d, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    return d - 2.0 * np.sum(d * n, axis=-1, keepdims=True) * n


def intersect_eyeball(origins_mm: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearer hit of rays with the eyeball sphere, kept only behind the limbus plane (the sclera)."""
    centre = np.array([0.0, 0.0, APEX_TO_ROTATION_CENTRE_MM])
    oc = origins_mm - centre
    a = np.sum(dirs * dirs, axis=1)
    b = 2.0 * np.sum(oc * dirs, axis=1)
    c = np.sum(oc * oc, axis=1) - EYEBALL_RADIUS_MM**2
    disc = b * b - 4.0 * a * c
    ok = disc >= 0.0
    t = (-b - np.sqrt(np.where(ok, disc, 0.0))) / (2.0 * a)
    ok &= t > 0.0
    pts = origins_mm + t[:, None] * dirs
    ok &= pts[:, 2] >= CAP_DEPTH_MM - 1e-6
    return ok, pts


def intersect_rectangle(origins: np.ndarray, dirs: np.ndarray, corners: np.ndarray | None) -> np.ndarray:
    """Which rays (N, 3) hit the parallelogram spanned by ``corners`` (4, 3) [0, 1, 3] ahead of them."""
    if corners is None:
        return np.zeros(len(origins), dtype=bool)
    c0 = corners[0]
    e1 = corners[1] - c0
    e2 = corners[3] - c0
    normal = np.cross(e1, e2)
    denom = dirs @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((c0 - origins) @ normal) / denom
        q = origins + t[:, None] * dirs - c0
        u = (q @ e1) / (e1 @ e1)
        v = (q @ e2) / (e2 @ e2)
    return (np.abs(denom) > 1e-12) & (t > 0.0) & (u >= 0.0) & (u <= 1.0) & (v >= 0.0) & (v <= 1.0)


def _vec3(value: Any, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise SceneError(f"{name}: expected 3 finite numbers, got {value!r}")
    return arr


def _corners(value: Any, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (4, 3) or not np.all(np.isfinite(arr)):
        raise SceneError(f"{name}: expected a (4, 3) array of corners, got shape {arr.shape}")
    return arr


@dataclass(frozen=True)
class EyeScene:
    """One eye, the selfie camera and the scene it reflects, in the world frame (metres).

    ``eye_R_world`` is world-from-eye (columns: the eye frame's axes in world; column 2 points into the
    eye, so the gaze is ``-eye_R_world[:, 2]``). ``camera_forward_world`` is the camera's optical axis:
    given, the crop is a window of the true pinhole image (it pastes into a frame exactly); left None,
    the crop's image plane faces the eye. ``phone_corners_world_m`` None means no phone in the scene.
    """

    eye_R_world: np.ndarray
    apex_world_m: np.ndarray
    camera_world_m: np.ndarray
    camera_up_world: np.ndarray
    highlight_corners_world_m: np.ndarray
    phone_corners_world_m: np.ndarray | None
    highlight_radiance: float = 1.0
    room_radiance: float = 0.04
    phone_radiance: float = 0.0
    iris_seed: int = 0
    pupil_radius_mm: float = 2.0
    camera_forward_world: np.ndarray | None = None

    def __post_init__(self) -> None:
        rot = np.asarray(self.eye_R_world, dtype=np.float64)
        if (
            rot.shape != (3, 3)
            or not np.allclose(rot.T @ rot, np.eye(3), atol=1e-6)
            or np.linalg.det(rot) < 0
        ):
            raise SceneError(f"eye_R_world: expected a 3x3 rotation matrix, got {rot!r}")
        object.__setattr__(self, "eye_R_world", rot)
        for name in ("apex_world_m", "camera_world_m", "camera_up_world"):
            object.__setattr__(self, name, _vec3(getattr(self, name), name))
        object.__setattr__(
            self, "highlight_corners_world_m", _corners(self.highlight_corners_world_m, "highlight_corners")
        )
        if self.phone_corners_world_m is not None:
            object.__setattr__(
                self, "phone_corners_world_m", _corners(self.phone_corners_world_m, "phone_corners")
            )
        if self.camera_forward_world is not None:
            object.__setattr__(
                self, "camera_forward_world", _vec3(self.camera_forward_world, "camera_forward_world")
            )
        if not 0.0 < self.pupil_radius_mm < LIMBUS_RADIUS_MM:
            raise SceneError(
                f"pupil_radius_mm must lie in (0, {LIMBUS_RADIUS_MM}), got {self.pupil_radius_mm}"
            )

    def limbus_centre_world_m(self) -> np.ndarray:
        """Centre of the limbus circle (the iris centre) in world metres."""
        return self.apex_world_m + self.eye_R_world[:, 2] * (CAP_DEPTH_MM / 1000.0)


@dataclass(frozen=True)
class EyeRender:
    """A rendered eye crop and its ground truth. Images are (H, W) or (H, W, 3) float32, x right, y down."""

    rgb: np.ndarray
    cornea_mask: np.ndarray
    spot_mask: np.ndarray
    phone_mask: np.ndarray
    iris_mask: np.ndarray
    pupil_mask: np.ndarray
    limbus_centre_px: tuple[float, float]
    limbus_radius_px: float
    mm_per_px: float
    spot_area_px: float
    spot_area_mm2: float
    phone_hole_fraction: float
    eyeball_mask: np.ndarray | None = None
    cornea_area_mm2: float = 0.0


@dataclass(frozen=True)
class _CropCamera:
    """Pixel rays of the crop: ray(x, y) = forward + (a + (x - c) s) right + (b + (y - c) s) down."""

    right: np.ndarray
    down: np.ndarray
    forward: np.ndarray
    a: float
    b: float
    scale: float
    centre_px: float


def _crop_camera(scene: EyeScene, size_px: int, crop_mm: float) -> _CropCamera:
    to_limbus = scene.limbus_centre_world_m() - scene.camera_world_m
    if scene.camera_forward_world is None:
        forward = to_limbus / np.linalg.norm(to_limbus)
    else:
        forward = scene.camera_forward_world / np.linalg.norm(scene.camera_forward_world)
    up = scene.camera_up_world - (scene.camera_up_world @ forward) * forward
    if np.linalg.norm(up) < 1e-6:
        raise SceneError("camera_up_world is parallel to the viewing direction")
    down = -up / np.linalg.norm(up)
    right = np.cross(down, forward)  # OpenCV camera: x = y cross z
    depth_m = float(to_limbus @ forward)
    if depth_m <= 0:
        raise SceneError("the eye is behind the camera")
    a = float(to_limbus @ right) / depth_m
    b = float(to_limbus @ down) / depth_m
    scale = (crop_mm / 1000.0) / depth_m / size_px
    return _CropCamera(right, down, forward, a, b, scale, (size_px - 1) / 2.0)


def project_to_crop(
    scene: EyeScene, points_world_m: np.ndarray, size_px: int = 256, crop_mm: float = 14.0
) -> np.ndarray:
    """Crop pixel coordinates (N, 2) as (x, y) of world points (N, 3), for the crop :func:`render_eye` makes."""
    cam = _crop_camera(scene, size_px, crop_mm)
    rel = np.atleast_2d(np.asarray(points_world_m, dtype=np.float64)) - scene.camera_world_m
    depth = rel @ cam.forward
    if np.any(depth <= 0):
        raise SceneError("a point to project lies behind the camera")
    x = cam.centre_px + ((rel @ cam.right) / depth - cam.a) / cam.scale
    y = cam.centre_px + ((rel @ cam.down) / depth - cam.b) / cam.scale
    return np.stack([x, y], axis=1)


def _iris_rgb(seed: int, r_mm: np.ndarray, theta: np.ndarray, pupil_mm: float) -> np.ndarray:
    """Procedural iris: radial fibres, a collarette, a darker limbal ring; colour drawn from the seed."""
    rng = np.random.default_rng(seed)
    base = _IRIS_PALETTES[rng.integers(len(_IRIS_PALETTES))] * rng.uniform(0.85, 1.15)
    rn = (r_mm - pupil_mm) / (LIMBUS_RADIUS_MM - pupil_mm)  # 0 at the pupil, 1 at the limbus
    fibres = np.zeros_like(r_mm)
    for _ in range(7):
        freq = rng.integers(20, 90)
        fibres += rng.uniform(0.3, 1.0) * np.sin(freq * theta + rng.uniform(0, 6.3) + rng.uniform(-2, 2) * rn)
    fibres /= 7.0
    collarette = np.exp(-(((rn - rng.uniform(0.25, 0.4)) / 0.07) ** 2))
    limbal = np.clip((rn - 0.8) / 0.2, 0.0, 1.0) ** 1.5
    shade = (1.0 + 0.35 * fibres + 0.35 * collarette) * (1.0 - 0.6 * limbal)
    return (shade[:, None] * base[None, :]).astype(np.float32)


def _sclera_rgb(pts_mm: np.ndarray) -> np.ndarray:
    """Off-white sclera with a few faint vessels (thin sinuous lines in the sphere's angles)."""
    x, y, z = pts_mm[:, 0], pts_mm[:, 1], pts_mm[:, 2] - APEX_TO_ROTATION_CENTRE_MM
    az = np.arctan2(y, x)
    polar = np.arccos(np.clip(-z / EYEBALL_RADIUS_MM, -1.0, 1.0))
    wiggle = np.sin(5.0 * az + 7.0 * polar) + 0.5 * np.sin(13.0 * az - 3.0 * polar)
    vessel = np.exp(-((np.sin(9.0 * az + 0.8 * wiggle) / 0.08) ** 2)) * np.clip(polar - 0.6, 0.0, 1.0)
    w = (0.5 * vessel)[:, None].astype(np.float32)
    return _SCLERA_RGB[None, :] * (1.0 - w) + _VESSEL_RGB[None, :] * w


# Rays are traced in blocks of about this many: the working set then stays in cache, which on a shared
# machine made a 512 x 512 trace 4x faster than one big vectorised pass.
_CHUNK_RAYS = 32768
_MASKS = ("cornea", "spot", "hole", "iris", "pupil", "eyeball")


def _trace(scene: EyeScene, size_px: int, crop_mm: float, supersample: int, shade: bool) -> dict[str, Any]:
    """Trace every sub-pixel ray; returns (size, size) coverage masks (and colour when ``shade``)."""
    if size_px < 4 or supersample < 1 or crop_mm <= 0:
        raise SceneError(f"bad crop: size_px={size_px}, supersample={supersample}, crop_mm={crop_mm}")
    n = size_px * supersample
    cam = _crop_camera(scene, size_px, crop_mm)
    # Sub-pixel centres in crop-pixel units (pixel centres at integers).
    offs = (np.arange(n) + 0.5) / supersample - 0.5
    xs = cam.a + (offs - cam.centre_px) * cam.scale
    ys = cam.b + (offs - cam.centre_px) * cam.scale
    o_mm = (scene.eye_R_world.T @ (scene.camera_world_m - scene.apex_world_m)) * 1000.0
    out: dict[str, Any] = {key: np.zeros((size_px, size_px), dtype=np.float32) for key in _MASKS}
    if shade:
        out["rgb"] = np.zeros((size_px, size_px, 3), dtype=np.float32)
    rows = max(1, _CHUNK_RAYS // (n * supersample)) * supersample
    for r0 in range(0, n, rows):
        r1 = min(n, r0 + rows)
        dirs_w = (
            cam.forward[None, None, :] + xs[None, :, None] * cam.right + ys[r0:r1, None, None] * cam.down
        ).reshape(-1, 3)
        for key, sub in _trace_rays(scene, o_mm, dirs_w, shade).items():
            out[key][r0 // supersample : r1 // supersample] = _downsample(sub, r1 - r0, n, supersample)
    out["cam"] = cam
    return out


def _trace_rays(scene: EyeScene, o_mm: np.ndarray, dirs_w: np.ndarray, shade: bool) -> dict[str, np.ndarray]:
    """Per-ray masks (N,) and colour (N, 3) for camera rays ``dirs_w`` (N, 3) from eye-frame origin ``o_mm``."""
    rot = scene.eye_R_world
    d_eye = dirs_w @ rot  # rows: R^T d
    origins = np.broadcast_to(o_mm, d_eye.shape)
    hit, pts, normals = intersect_cornea(origins, d_eye)
    hit_idx = np.flatnonzero(hit)
    d_hit = d_eye[hit_idx]
    refl_w = reflect(d_hit, normals[hit_idx]) @ rot.T
    start_w = scene.apex_world_m + (pts[hit_idx] / 1000.0) @ rot.T
    on_light = intersect_rectangle(start_w, refl_w, scene.highlight_corners_world_m)
    on_phone = intersect_rectangle(start_w, refl_w, scene.phone_corners_world_m)
    total = len(dirs_w)
    spot = np.zeros(total, dtype=np.float32)
    hole = np.zeros(total, dtype=np.float32)
    spot[hit_idx] = on_light & ~on_phone
    hole[hit_idx] = on_light & on_phone
    # The unrefracted ray continued to the iris plane z = t_b.
    t_iris = (CAP_DEPTH_MM - o_mm[2]) / d_hit[:, 2]
    q = o_mm[None, :2] + t_iris[:, None] * d_hit[:, :2]
    r_iris = np.hypot(q[:, 0], q[:, 1])
    is_pupil = r_iris < scene.pupil_radius_mm
    is_iris = ~is_pupil & (r_iris < LIMBUS_RADIUS_MM)
    iris = np.zeros(total, dtype=np.float32)
    pupil = np.zeros(total, dtype=np.float32)
    pupil[hit_idx] = is_pupil
    iris[hit_idx] = is_iris
    cornea = hit.astype(np.float32)
    miss_idx = np.flatnonzero(~hit)
    on_ball, ball_pts = intersect_eyeball(origins[miss_idx], d_eye[miss_idx])
    eyeball = cornea.copy()
    eyeball[miss_idx] = on_ball
    out = {"cornea": cornea, "spot": spot, "hole": hole, "iris": iris, "pupil": pupil, "eyeball": eyeball}
    if shade:
        rgb = np.empty((total, 3), dtype=np.float32)
        rgb[:] = _SKIN_RGB
        rgb[miss_idx[on_ball]] = _sclera_rgb(ball_pts[on_ball])
        base = np.empty((len(hit_idx), 3), dtype=np.float32)
        base[:] = _SCLERA_RGB * 0.55  # under the limbus edge, seen through the cornea's rim
        base[is_pupil] = _PUPIL_RGB
        theta = np.arctan2(q[is_iris, 1], q[is_iris, 0])
        base[is_iris] = _iris_rgb(scene.iris_seed, r_iris[is_iris], theta, scene.pupil_radius_mm)
        radiance = np.full(len(hit_idx), scene.room_radiance, dtype=np.float32)
        radiance[on_light] = scene.highlight_radiance
        radiance[on_phone] = scene.phone_radiance
        spec = (SPECULAR_EXPOSURE * CORNEA_REFLECTANCE) * radiance
        rgb[hit_idx] = base * (1.0 - CORNEA_REFLECTANCE) + spec[:, None]
        out["rgb"] = np.clip(rgb, 0.0, 1.0)
    return out


def _downsample(flat: np.ndarray, rows: int, n: int, supersample: int) -> np.ndarray:
    """Box-average ``rows`` x ``n`` sub-pixels (flattened, optionally x 3) to float32 pixel coverage."""
    tail = flat.shape[1:]
    arr = flat.reshape(rows // supersample, supersample, n // supersample, supersample, *tail)
    return arr.mean(axis=(1, 3)).astype(np.float32)


def render_eye(scene: EyeScene, size_px: int = 256, crop_mm: float = 14.0, supersample: int = 2) -> EyeRender:
    """Render the eye crop: square, ``crop_mm`` wide at the limbus plane, centred on the limbus centre.

    Unmirrored camera image: x to the right, y down, "up" from ``camera_up_world`` (the subject's right
    eye appears on the image's left). Pixel centres are at integer coordinates. Colour is linear RGB in
    [0, 1]; masks are coverage from ``supersample``^2 rays per pixel.
    """
    tr = _trace(scene, size_px, crop_mm, supersample, shade=True)
    spot, hole, cornea = tr["spot"], tr["hole"], tr["cornea"]
    mm_per_px = crop_mm / size_px
    spot_px = float(spot.sum(dtype=np.float64))
    hole_px = float(hole.sum(dtype=np.float64))
    centre = tr["cam"].centre_px
    return EyeRender(
        rgb=tr["rgb"],
        cornea_mask=cornea,
        spot_mask=spot,
        phone_mask=hole,
        iris_mask=tr["iris"],
        pupil_mask=tr["pupil"],
        limbus_centre_px=(centre, centre),
        limbus_radius_px=LIMBUS_RADIUS_MM / mm_per_px,
        mm_per_px=mm_per_px,
        spot_area_px=spot_px,
        spot_area_mm2=spot_px * mm_per_px**2,
        phone_hole_fraction=hole_px / (spot_px + hole_px) if spot_px + hole_px > 0 else 0.0,
        eyeball_mask=tr["eyeball"],
        cornea_area_mm2=float(cornea.sum(dtype=np.float64)) * mm_per_px**2,
    )


@dataclass(frozen=True)
class SpotMeasure:
    """Areas seen by the camera, in mm^2 at the limbus plane: the spot, the phone's hole in it, the cornea."""

    spot_area_mm2: float
    hole_area_mm2: float
    cornea_area_mm2: float

    @property
    def phone_hole_fraction(self) -> float:
        whole = self.spot_area_mm2 + self.hole_area_mm2
        return self.hole_area_mm2 / whole if whole > 0 else 0.0

    @property
    def spot_fraction(self) -> float:
        """The paper's Eq. 5 ratio: bright-pattern area over the whole visible cornea."""
        return self.spot_area_mm2 / self.cornea_area_mm2 if self.cornea_area_mm2 > 0 else 0.0


def measure_spot(
    scene: EyeScene, size_px: int = 128, crop_mm: float = 14.0, supersample: int = 2
) -> SpotMeasure:
    """Spot, hole and cornea areas without shading (about 3x cheaper than :func:`render_eye`)."""
    tr = _trace(scene, size_px, crop_mm, supersample, shade=False)
    px_mm2 = (crop_mm / size_px) ** 2
    return SpotMeasure(
        spot_area_mm2=float(tr["spot"].sum(dtype=np.float64)) * px_mm2,
        hole_area_mm2=float(tr["hole"].sum(dtype=np.float64)) * px_mm2,
        cornea_area_mm2=float(tr["cornea"].sum(dtype=np.float64)) * px_mm2,
    )


def spot_area_mm2(scene: EyeScene, size_px: int = 128, crop_mm: float = 14.0, supersample: int = 2) -> float:
    """Area of the visible spot (highlight reflection minus the phone's hole) in mm^2 at the limbus plane."""
    return measure_spot(scene, size_px, crop_mm, supersample).spot_area_mm2
