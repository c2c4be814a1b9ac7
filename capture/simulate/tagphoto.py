"""The rear-camera photo of the AprilTag on the screen, and the pinhole camera model the simulator uses.

The tag frame follows libapriltag (pupil_apriltags): origin at the tag centre, x right, y down, z into the
screen, as seen by a camera facing the wall. In the field's world frame (protocols.schema) that is
x_tag = +x_w, y_tag = -y_w, z_tag = -z_w. A camera pose is (R, C): R is world-from-camera (columns are the
camera's x right, y down, z forward axes in world coordinates) and C its centre, so X_cam = R^T (X_w - C).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import simplejpeg

from protocols import AprilTagSpec, FieldSpec

# Tag-from-world axes: x stays, y and z flip (see the module docstring).
WORLD_FROM_TAG = np.diag([1.0, -1.0, -1.0])


class RenderError(ValueError):
    """A scene cannot be photographed as asked (e.g. the target is behind the camera)."""


@dataclass(frozen=True)
class PinholeCamera:
    """A distortion-free pinhole camera: image size in pixels and intrinsics (OpenCV pixel convention)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float) -> PinholeCamera:
        """Square pixels, principal point at the image centre, ``hfov_deg`` across ``width``."""
        f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
        return cls(width, height, float(f), float(f), (width - 1) / 2, (height - 1) / 2)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    @property
    def hfov_deg(self) -> float:
        return float(np.degrees(2 * np.arctan((self.width / 2) / self.fx)))

    def transposed(self) -> PinholeCamera:
        """The same sensor turned by 90 degrees (portrait <-> landscape)."""
        return PinholeCamera(self.height, self.width, self.fy, self.fx, self.cy, self.cx)

    def project(self, pts_cam: np.ndarray) -> np.ndarray:
        """(N, 3) camera-frame points -> (N, 2) pixels; raises RenderError for points not in front."""
        pts = np.asarray(pts_cam, dtype=np.float64).reshape(-1, 3)
        if np.any(pts[:, 2] <= 1e-6):
            raise RenderError("a point to project lies behind the camera")
        return np.stack(
            [self.fx * pts[:, 0] / pts[:, 2] + self.cx, self.fy * pts[:, 1] / pts[:, 2] + self.cy], axis=1
        )

    def to_dict(self) -> dict[str, object]:
        return {
            "width": self.width,
            "height": self.height,
            "K": self.K.tolist(),
            "distortion": [0.0, 0.0, 0.0, 0.0, 0.0],
        }


# A phone's main (wide) camera: 12 MP, about 67 degrees across the long side.
REAR_CAMERA = PinholeCamera(4032, 3024, 3000.0, 3000.0, 2015.5, 1511.5)


def world_to_camera(R_world_cam: np.ndarray, C_world_m: np.ndarray, pts_world: np.ndarray) -> np.ndarray:
    """(N, 3) world points -> camera frame, for a camera at ``C_world_m`` with world-from-camera R."""
    R = np.asarray(R_world_cam, dtype=np.float64)
    return (np.asarray(pts_world, dtype=np.float64).reshape(-1, 3) - np.asarray(C_world_m)) @ R


def tag_pose_in_camera(
    R_world_cam: np.ndarray, C_world_m: np.ndarray, tag_centre_world_m: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """(pose_R, pose_t) as pupil_apriltags reports them: X_cam = pose_R X_tag + pose_t."""
    R = np.asarray(R_world_cam, dtype=np.float64)
    pose_R = R.T @ WORLD_FROM_TAG
    pose_t = R.T @ (np.asarray(tag_centre_world_m, dtype=np.float64) - np.asarray(C_world_m))
    return pose_R, pose_t


def tag_texture(tag_id: int, cell_px: int, family: str = "tag36h11") -> np.ndarray:
    """The tag's black-bordered square (8 x 8 cells for tag36h11) as uint8, in libapriltag's orientation."""
    if family != "tag36h11":
        raise RenderError(f"only tag36h11 tags can be drawn, the protocol asks for {family!r}")
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    img = cv2.aruco.generateImageMarker(dictionary, int(tag_id), 8 * cell_px, borderBits=1)
    # OpenCV's ids match libapriltag's, but it draws the code rotated by 180 degrees (NOTES.md).
    return np.ascontiguousarray(np.rot90(img, 2))


def plane_homography(
    camera: PinholeCamera,
    pose_R: np.ndarray,
    pose_t: np.ndarray,
    origin_m: tuple[float, float],
    texel_m: float,
) -> np.ndarray:
    """Homography from texture pixels to the image, for a texture lying on a plane.

    The plane is z = 0 of a frame with X_cam = pose_R X + pose_t; texel (u, v)'s centre sits at
    (origin_x + (u + 0.5) texel_m, origin_y + (v + 0.5) texel_m) on it.
    """
    ox, oy = origin_m
    A = np.array([[texel_m, 0, ox + texel_m / 2], [0, texel_m, oy + texel_m / 2], [0, 0, 1]])
    H_plane = camera.K @ np.column_stack([pose_R[:, 0], pose_R[:, 1], pose_t])
    return H_plane @ A


def warp_texture_into(
    image: np.ndarray, texture: np.ndarray, H_tex: np.ndarray, border_value: float, supersample: int = 2
) -> None:
    """Draw ``texture`` into ``image`` (uint8, one channel) through homography ``H_tex``, in place.

    Only the bounding box of the warped texture is touched; it is rendered ``supersample`` times finer and
    area-averaged, so edges are anti-aliased like a real sensor's.
    """
    th, tw = texture.shape[:2]
    corners = np.array([[-0.5, -0.5, 1], [tw - 0.5, -0.5, 1], [tw - 0.5, th - 0.5, 1], [-0.5, th - 0.5, 1]])
    proj = corners @ H_tex.T
    if np.any(proj[:, 2] <= 0):
        raise RenderError("the texture is (partly) behind the camera")
    xy = proj[:, :2] / proj[:, 2:]
    x0, y0 = np.floor(xy.min(axis=0)).astype(int) - 2
    x1, y1 = np.ceil(xy.max(axis=0)).astype(int) + 2
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, image.shape[1]), min(y1, image.shape[0])
    if x1 <= x0 or y1 <= y0:
        return
    k = supersample
    # 1x pixel centre i sits at k*i + (k-1)/2 on the fine grid, so area-averaging k x k blocks is exact.
    S = np.array([[k, 0, (k - 1) / 2 - k * x0], [0, k, (k - 1) / 2 - k * y0], [0, 0, 1]], dtype=np.float64)
    fine = cv2.warpPerspective(
        texture,
        S @ H_tex,
        (k * (x1 - x0), k * (y1 - y0)),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=float(border_value),
    )
    roi = image[y0:y1, x0:x1]
    mask = cv2.warpPerspective(
        np.full(texture.shape[:2], 255, np.uint8),
        S @ H_tex,
        (k * (x1 - x0), k * (y1 - y0)),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    fine_c = cv2.resize(fine, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA).astype(np.float32)
    alpha = cv2.resize(mask, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
    roi[...] = np.clip(roi * (1 - alpha) + fine_c * alpha + 0.5, 0, 255).astype(np.uint8)


def fill_polygon_aa(image: np.ndarray, pts_px: np.ndarray, value: int) -> None:
    """Fill a polygon given in sub-pixel coordinates, anti-aliased, in place (uint8, one channel)."""
    shift = 4
    pts = np.round(np.asarray(pts_px) * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)
    cv2.fillPoly(image, [pts], int(value), lineType=cv2.LINE_AA, shift=shift)


def add_sensor_effects(
    grey: np.ndarray, rng: np.random.Generator, blur_sigma_px: float, noise_sigma: float
) -> np.ndarray:
    """Optical blur (Gaussian PSF) then sensor noise, on a one-channel uint8 image; returns a new image."""
    out = cv2.GaussianBlur(grey, (0, 0), blur_sigma_px) if blur_sigma_px > 0 else grey.copy()
    if noise_sigma > 0:
        # cv2's RNG is much faster than numpy's; seed it from ours so photos stay reproducible. A 12 MP
        # photo gets a 509 px noise tile repeated (odd, so it does not line up with 8 px JPEG blocks).
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        tile = np.empty((min(out.shape[0], 509), min(out.shape[1], 509)), np.int16)
        cv2.randn(tile, np.zeros(1), np.full(1, float(noise_sigma)))
        reps = (-(-out.shape[0] // tile.shape[0]), -(-out.shape[1] // tile.shape[1]))
        noise = np.tile(tile, reps)[: out.shape[0], : out.shape[1]]
        out = cv2.add(out, noise, dtype=cv2.CV_8U)
    return out


@dataclass(frozen=True)
class TagPhoto:
    """A rendered tag photo with its truth."""

    image: np.ndarray  # (H, W) uint8 grey (wall, screen and tag are neutral), stored as displayed
    pose_R: np.ndarray  # 3x3, X_cam = pose_R X_tag + pose_t
    pose_t: np.ndarray  # (3,), metres
    # (4, 2) tag corners in the image, in libapriltag's order (tag frame (-s, s), (s, s), (s, -s), (-s, -s)
    # halves); None when a corner lies behind the camera
    corners_px: np.ndarray | None
    in_view: bool  # every corner inside the image, ``margin_px`` from its edges


def tag_corners_px(
    camera: PinholeCamera,
    R_world_cam: np.ndarray,
    C_world_m: np.ndarray,
    tag: AprilTagSpec,
    margin_px: float = 4.0,
) -> tuple[np.ndarray | None, bool]:
    """Where the tag's corners land in the photo, and whether the whole tag is in it: (corners_px, in_view).

    ``corners_px`` (4, 2) in libapriltag's order, None when a corner lies behind the camera; ``in_view``
    means every corner is inside the image, ``margin_px`` from its edges. Pure geometry, no rendering.
    """
    pose_R, pose_t = tag_pose_in_camera(R_world_cam, C_world_m, tag.centre_world_m)
    h = tag.size_m / 2
    corners_cam = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]]) @ pose_R.T + pose_t
    if not np.all(corners_cam[:, 2] > 1e-3):
        return None, False
    corners_px = camera.project(corners_cam)
    in_view = bool(
        np.all(corners_px >= margin_px)
        and np.all(corners_px <= [camera.width - 1 - margin_px, camera.height - 1 - margin_px])
    )
    return corners_px, in_view


def render_tag_photo(
    camera: PinholeCamera,
    R_world_cam: np.ndarray,
    C_world_m: np.ndarray,
    field: FieldSpec,
    rng: np.random.Generator,
    *,
    blur_sigma_px: float = 1.0,
    noise_sigma: float = 2.5,
    screen_level: int = 232,
    wall_level: int = 96,
    margin_px: float = 4.0,
) -> TagPhoto:
    """Photograph the field's wall from the rear camera: grey wall, bright screen, the field's tag on it."""
    tag = field.apriltag
    R = np.asarray(R_world_cam, dtype=np.float64)
    C = np.asarray(C_world_m, dtype=np.float64)
    img = np.empty((camera.height, camera.width), np.uint8)
    # A wall lit unevenly: a gentle gradient keeps the tag detector's thresholds honest.
    corners = np.array([[wall_level - 4, wall_level + 20], [wall_level - 20, wall_level + 4]], np.float32)
    img[...] = cv2.resize(corners, (camera.width, camera.height), interpolation=cv2.INTER_LINEAR).astype(
        np.uint8
    )

    screen_cam = clip_polygon_near(world_to_camera(R, C, np.array(field.highlight.corners_world_m())))
    if len(screen_cam) >= 3:
        fill_polygon_aa(img, camera.project(screen_cam), screen_level)

    pose_R, pose_t = tag_pose_in_camera(R, C, tag.centre_world_m)
    corners_px, in_view = tag_corners_px(camera, R, C, tag, margin_px)
    if corners_px is not None:
        h = tag.size_m / 2
        side_px = camera.fx * tag.size_m / pose_t[2]
        cell_px = int(np.clip(np.ceil(side_px / 8), 2, 64))
        tex = tag_texture(tag.tag_id, cell_px, tag.family)
        # Screens show black as dark grey and white below full scale.
        tex = (tex.astype(np.float32) * ((screen_level - 18) / 255.0) + 18).astype(np.uint8)
        H_tex = plane_homography(camera, pose_R, pose_t, (-h, -h), tag.size_m / tex.shape[0])
        warp_texture_into(img, tex, H_tex, border_value=screen_level)
    img = add_sensor_effects(img, rng, blur_sigma_px, noise_sigma)
    return TagPhoto(img, pose_R, pose_t, corners_px, in_view)


def clip_polygon_near(pts_cam: np.ndarray, near: float = 1e-3) -> np.ndarray:
    """Clip a convex polygon (N, 3) in camera coordinates to z >= near (Sutherland-Hodgman)."""
    out: list[np.ndarray] = []
    n = len(pts_cam)
    for i in range(n):
        a, b = pts_cam[i], pts_cam[(i + 1) % n]
        if a[2] >= near:
            out.append(a)
        if (a[2] >= near) != (b[2] >= near):
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out).reshape(-1, 3)


def encode_jpeg(image: np.ndarray, quality: int = 90) -> bytes:
    """Baseline JPEG without EXIF (so no orientation tag: pixels are stored as displayed).

    (H, W) grey images become one-channel JPEGs, (H, W, 3) RGB ones 4:2:0 colour JPEGs like a phone's.
    """
    if image.ndim == 2:
        return simplejpeg.encode_jpeg(
            np.ascontiguousarray(image[:, :, None]), quality=quality, colorspace="GRAY"
        )
    return simplejpeg.encode_jpeg(
        np.ascontiguousarray(image), quality=quality, colorspace="RGB", colorsubsampling="420"
    )
