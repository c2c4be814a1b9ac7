"""Phone pose from the rear-camera photo of the AprilTag on the screen.

pupil-apriltags finds the tag (only exact decodes, hamming 0, with a clear decision margin); the pose is
refined with OpenCV's IPPE for squares, which returns both planar solutions with their reprojection
errors, so an ambiguous (head-on) view is caught. Frames:

* tag (screen) frame, as libapriltag: origin at the tag centre, x right, y down, z into the screen;
* world frame of the field (protocols.schema): the tag sits at the highlight centre on z = 0, so
  x_tag = +x_w, y_tag = -y_w, z_tag = -z_w;
* camera: OpenCV (x right, y down, z forward). Poses are world-from-camera R and the camera centre C.

Photos are read ignoring EXIF orientation: the intrinsics belong to the stored pixels (calibrate.py reads
its photos the same way). libapriltag's corners sit +0.5 px from OpenCV's pixel-centre convention.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from capture.calibrate import CameraIntrinsics
from protocols import AprilTagSpec

log = logging.getLogger(__name__)

WORLD_FROM_TAG = np.diag([1.0, -1.0, -1.0])
DEFAULT_LIMITS = {
    "tag_min_side_px": 40.0,
    "tag_border_margin_px": 4.0,
    "reprojection_max_px": 2.0,
    "ambiguity_ratio_min": 3.0,
    "decision_margin_min": 30.0,
}
REASONS = (
    "photo_missing",
    "photo_unreadable",
    "no_intrinsics",
    "size_mismatch",
    "no_tag",
    "wrong_tag",
    "several_tags",
    "tag_too_small",
    "tag_cut_by_border",
    "high_reprojection",
    "ambiguous_pose",
)


@dataclass(frozen=True)
class PhonePose:
    """The rear camera's pose from one tag photo; ``ok`` False carries the reason (pose kept if computed)."""

    ok: bool
    reason: str | None
    message: str
    R_tag: np.ndarray | None = None  # tag-from-camera (3, 3)
    C_tag_m: np.ndarray | None = None  # camera centre in the tag frame
    R_world: np.ndarray | None = None  # world-from-camera
    C_world_m: np.ndarray | None = None
    reprojection_px: float | None = None
    ambiguity_ratio: float | None = None
    decision_margin: float | None = None
    tag_side_px: float | None = None
    corners_px: np.ndarray | None = None  # (4, 2) in OpenCV pixel convention


def _reject(reason: str, message: str, **kw: object) -> PhonePose:
    return PhonePose(False, reason, message, **kw)  # type: ignore[arg-type]


def safe_detector(**kwargs: Any):
    """A pupil_apriltags Detector that is freed in the right order.

    pupil-apriltags 1.0.4's ``Detector.__del__`` destroys the tag families first and the detector after,
    and ``apriltag_detector_destroy`` then reads the freed families (quick_decode_uninit): a use-after-free
    that segfaulted test runs at random (pupil-labs/apriltags#46; the same fix went into duckietown's fork,
    lib-dt-apriltags#26). Destroying the detector first is libapriltag's own documented order.
    """
    from pupil_apriltags import Detector

    class _SafeDetector(Detector):
        def __del__(self) -> None:
            ptr = getattr(self, "tag_detector_ptr", None)
            if ptr is None:
                return
            self.libc.apriltag_detector_destroy.restype = None
            self.libc.apriltag_detector_destroy(ptr)
            self.tag_detector_ptr = None
            for family, tf in self.tag_families.items():
                destroy = getattr(self.libc, f"{family}_destroy")
                destroy.restype = None
                destroy(tf)

    return _SafeDetector(**kwargs)


@functools.lru_cache(maxsize=4)
def _detector(family: str, quad_decimate: float):
    # nthreads=1 corrupted the heap on 12 MP photos of a noisy tagless wall (reproduced by the simulator
    # engineer, before the destroy-order fix above); nthreads=2 was clean in 20 runs of the same photo.
    return safe_detector(families=family, nthreads=2, quad_decimate=quad_decimate, refine_edges=1)


def tag_object_points(size_m: float) -> np.ndarray:
    """Tag corners in the tag frame, in libapriltag's corner order (and IPPE_SQUARE's)."""
    h = size_m / 2
    return np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)


def estimate_phone_pose(
    photo: Path | str | np.ndarray,
    intrinsics: CameraIntrinsics | None,
    tag: AprilTagSpec,
    limits: Mapping[str, float] | None = None,
) -> PhonePose:
    """Detect the field's tag in ``photo`` (path or grey uint8 image) and estimate the camera pose.

    Never raises for a bad photo: the result's ``reason`` is one of :data:`REASONS`.
    """
    lim = {**DEFAULT_LIMITS, **(limits or {})}
    if isinstance(photo, np.ndarray):
        grey, name = photo, "<image>"
    else:
        name = str(photo)
        if not Path(photo).is_file():
            return _reject("photo_missing", f"{name}: AprilTag photo is missing")
        read = cv2.imread(name, cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
        if read is None:
            return _reject("photo_unreadable", f"{name}: not a readable image")
        grey = np.asarray(read)
    if grey.ndim == 3:
        grey = cv2.cvtColor(grey, cv2.COLOR_RGB2GRAY)
    if intrinsics is None:
        return _reject("no_intrinsics", f"{name}: no camera intrinsics for this session")
    h, w = grey.shape
    if (w, h) != (intrinsics.width, intrinsics.height):
        return _reject(
            "size_mismatch",
            f"{name}: {w}x{h} photo but the intrinsics are for {intrinsics.width}x{intrinsics.height}",
        )
    decimate = 2.0 if max(w, h) > 2000 else 1.0
    found = _detector(tag.family, decimate).detect(np.ascontiguousarray(grey))
    good = [d for d in found if d.hamming == 0 and d.decision_margin >= lim["decision_margin_min"]]
    if not good:
        return _reject("no_tag", f"{name}: no {tag.family} tag found (or none decoded cleanly)")
    if len(good) > 1:
        ids = sorted(int(d.tag_id) for d in good)
        return _reject(
            "several_tags", f"{name}: {len(good)} tags {ids} in the photo; expected only id {tag.tag_id}"
        )
    det = good[0]
    if int(det.tag_id) != tag.tag_id:
        return _reject("wrong_tag", f"{name}: tag id {det.tag_id} found; this field's tag is id {tag.tag_id}")
    corners = np.asarray(det.corners, dtype=np.float64) - 0.5
    side = float(min(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))
    margin = float(
        min(
            corners[:, 0].min(), corners[:, 1].min(), w - 1 - corners[:, 0].max(), h - 1 - corners[:, 1].max()
        )
    )
    extra = {"decision_margin": float(det.decision_margin), "tag_side_px": side, "corners_px": corners}
    if side < lim["tag_min_side_px"]:
        return _reject(
            "tag_too_small",
            f"{name}: the tag is {side:.0f} px across; at least {lim['tag_min_side_px']:g} needed",
            **extra,
        )
    if margin < lim["tag_border_margin_px"]:
        return _reject(
            "tag_cut_by_border", f"{name}: the tag touches the photo's border ({margin:.1f} px away)", **extra
        )

    object_points = tag_object_points(tag.size_m)
    ok, rvecs, tvecs, errors = cv2.solvePnPGeneric(
        object_points,
        corners,
        intrinsics.K,
        intrinsics.distortion,
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    if not ok or not rvecs:
        return _reject("high_reprojection", f"{name}: IPPE found no pose", **extra)
    # The ambiguity is judged on IPPE's two closed-form poses: refined, the flipped one slides into the
    # other's minimum whenever the view is within ~30 degrees of head-on, and the ratio says nothing.
    ippe_errs = np.asarray(errors, dtype=np.float64).reshape(-1)
    order = np.argsort(ippe_errs)
    best = int(order[0])
    ratio = (
        float(ippe_errs[order[1]] / max(float(ippe_errs[best]), 1e-9)) if len(ippe_errs) > 1 else float("inf")
    )
    # IPPE decomposes the corners' homography in closed form, which is close to but not at the
    # reprojection minimum; Levenberg-Marquardt moves the chosen pose there. On the real rotation set
    # this cut the worst pair's error from 8.1 to 5.8 degrees.
    rvec_cam_tag, tvec_cam_tag = cv2.solvePnPRefineLM(
        object_points, corners, intrinsics.K, intrinsics.distortion, rvecs[best].copy(), tvecs[best].copy()
    )
    err = _rms_reprojection_px(object_points, corners, intrinsics, rvec_cam_tag, tvec_cam_tag)
    R_cam_tag, _ = cv2.Rodrigues(rvec_cam_tag)
    t = np.asarray(tvec_cam_tag, dtype=np.float64).reshape(3)
    R_tag = R_cam_tag.T
    C_tag = -R_cam_tag.T @ t
    centre = np.asarray(tag.centre_world_m, dtype=np.float64)
    pose = {
        "R_tag": R_tag,
        "C_tag_m": C_tag,
        "R_world": WORLD_FROM_TAG @ R_tag,
        "C_world_m": WORLD_FROM_TAG @ C_tag + centre,
        "reprojection_px": err,
        "ambiguity_ratio": min(ratio, 1e6),
        **extra,
    }
    if err > lim["reprojection_max_px"]:
        return _reject(
            "high_reprojection",
            f"{name}: reprojection error {err:.2f} px > {lim['reprojection_max_px']:g}",
            **pose,
        )
    if ratio < lim["ambiguity_ratio_min"]:
        return _reject(
            "ambiguous_pose",
            f"{name}: the two IPPE poses fit almost equally well (error ratio {ratio:.2f} < "
            f"{lim['ambiguity_ratio_min']:g}); photograph the tag from a less head-on angle",
            **pose,
        )
    return PhonePose(True, None, "", **pose)  # type: ignore[arg-type]


def _rms_reprojection_px(
    object_points: np.ndarray,
    corners: np.ndarray,
    intrinsics: CameraIntrinsics,
    rvec: np.ndarray,
    tvec: np.ndarray,
) -> float:
    """RMS over the corners' x and y residuals, the measure cv2.solvePnPGeneric reports."""
    projected, _ = cv2.projectPoints(object_points, rvec, tvec, intrinsics.K, intrinsics.distortion)
    return float(np.sqrt(np.mean((projected.reshape(-1, 2) - corners) ** 2)))


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle of a rotation matrix, in degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))
