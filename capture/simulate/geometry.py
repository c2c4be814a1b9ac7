"""The physical layout of a take: the subject's head and eyes, the phone, and where the eyes look.

World frame, head pose and units follow ``protocols.schema``: x along the wall to the right of a person
facing it, y up, z from the wall into the room; ``R_head = R_y(yaw) R_x(pitch) R_z(roll)``; at zero pose
the subject looks along -z. The head frame has x to the subject's right, y up, z out of the back of the
head, so it equals the world frame at zero pose.

Choices (documented in docs/simulator-physics.md):

* At zero pose the midpoint of the two eyeball rotation centres stands directly above the subject's
  floor position, at ``height_m - EYE_BELOW_TOP_M``. The head turns about a neck pivot
  ``NECK_BELOW_EYES_M`` below and ``NECK_BEHIND_EYES_M`` behind that midpoint, so yawing or pitching the
  head also moves the eyes by a few centimetres, as a real head does.
* The phone does not follow the head: it is held on the line from the zero-pose eyes to the highlight's
  centre, screen towards the subject and rear camera aimed at the tag shown there, so the tag photo taken
  from where the selfie was taken shows the tag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from capture.simulate.cornea import APEX_TO_ROTATION_CENTRE_MM, CAP_DEPTH_MM, EyeScene

EYE_BELOW_TOP_M = 0.115
IPD_M = 0.063
NECK_BELOW_EYES_M = 0.08
NECK_BEHIND_EYES_M = 0.09
PHONE_BELOW_EYES_M = 0.05
PHONE_WIDTH_M = 0.072
PHONE_HEIGHT_M = 0.147
# Front camera: centred near the top edge of the screen (as on most phones), 12 mm from the edge.
FRONT_CAMERA_FROM_TOP_M = 0.012
# Rear camera: top corner on the subject's right when the screen faces them, 4 mm behind the screen.
REAR_CAMERA_OFFSET_M = (0.018, -0.018, -0.004)
EYES = ("left", "right")


class GeometryError(ValueError):
    """A take's layout is impossible (the phone would be behind the wall, a degenerate gaze)."""


@dataclass(frozen=True)
class SubjectPose:
    """One take's subject: floor position (x, z), body height, head pose in degrees.

    ``facing_yaw_deg`` is where the body faces (``Protocol.facing_yaw_deg``: 0 faces the wall); the head
    pose turns the head from there, about the neck, which turns with the body.
    """

    position_x_m: float
    position_z_m: float
    height_m: float
    yaw_deg: float
    pitch_deg: float
    roll_deg: float = 0.0
    facing_yaw_deg: float = 0.0

    def head_R_world(self) -> np.ndarray:
        """World-from-head rotation (3, 3): R_y(facing) @ R_y(yaw) @ R_x(pitch) @ R_z(roll)."""
        return _rot_y(self.facing_yaw_deg) @ head_rotation(self.yaw_deg, self.pitch_deg, self.roll_deg)

    def __post_init__(self) -> None:
        if not 0.5 < self.height_m < 2.6:
            raise GeometryError(f"height_m must be a person's height in metres, got {self.height_m}")
        if self.position_z_m <= 0:
            raise GeometryError(f"position_z_m must be in the room (> 0), got {self.position_z_m}")


def _rot_x(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def head_rotation(yaw_deg: float, pitch_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """World-from-head rotation (3, 3): R_y(yaw) @ R_x(pitch) @ R_z(roll)."""
    return _rot_y(yaw_deg) @ _rot_x(pitch_deg) @ _rot_z(roll_deg)


def eye_midpoint_zero_pose_m(pose: SubjectPose) -> np.ndarray:
    """Midpoint of the eyeball rotation centres at zero head pose (3,): above the floor position."""
    return np.array([pose.position_x_m, pose.height_m - EYE_BELOW_TOP_M, pose.position_z_m])


def neck_pivot_world_m(pose: SubjectPose) -> np.ndarray:
    """The point the head turns about (3,); fixed in the world for a take, behind the eyes as the body faces."""
    behind = _rot_y(pose.facing_yaw_deg) @ np.array([0.0, -NECK_BELOW_EYES_M, NECK_BEHIND_EYES_M])
    return eye_midpoint_zero_pose_m(pose) + behind


def eye_positions_world(pose: SubjectPose) -> dict[str, np.ndarray]:
    """Eyeball rotation centres in world metres: ``{"left": (3,), "right": (3,)}`` (the subject's own sides)."""
    rot = pose.head_R_world()
    pivot = neck_pivot_world_m(pose)
    # Head-frame offsets of each eye from the pivot: the left eye is at -x (the subject's left).
    from_pivot = np.array([0.0, NECK_BELOW_EYES_M, -NECK_BEHIND_EYES_M])
    return {
        "left": pivot + rot @ (from_pivot + np.array([-IPD_M / 2, 0.0, 0.0])),
        "right": pivot + rot @ (from_pivot + np.array([IPD_M / 2, 0.0, 0.0])),
    }


@dataclass(frozen=True)
class PhonePose:
    """Rigid pose of the phone: ``R_world`` is world-from-phone, ``C_world_m`` the body's centre.

    Phone frame: x to the right as the subject sees the screen, y up along the long side (portrait),
    z out of the screen towards the subject. The front camera looks along +z_phone, the rear along -z_phone.
    Camera rotations below are world-from-camera in the OpenCV convention (x right in the image, y down,
    z along the optical axis), for the unmirrored portrait image.
    """

    R_world: np.ndarray
    C_world_m: np.ndarray
    width_m: float = PHONE_WIDTH_M
    height_m: float = PHONE_HEIGHT_M

    def __post_init__(self) -> None:
        rot = np.asarray(self.R_world, dtype=np.float64)
        if (
            rot.shape != (3, 3)
            or not np.allclose(rot.T @ rot, np.eye(3), atol=1e-6)
            or np.linalg.det(rot) < 0
        ):
            raise GeometryError(f"R_world: expected a 3x3 rotation matrix, got {rot!r}")
        centre = np.asarray(self.C_world_m, dtype=np.float64).reshape(-1)
        if centre.shape != (3,):
            raise GeometryError(f"C_world_m: expected 3 numbers, got {self.C_world_m!r}")
        object.__setattr__(self, "R_world", rot)
        object.__setattr__(self, "C_world_m", centre)

    def to_world(self, p_phone_m: np.ndarray) -> np.ndarray:
        """Points (..., 3) from the phone frame to world metres."""
        return np.asarray(p_phone_m) @ self.R_world.T + self.C_world_m

    @property
    def up_world(self) -> np.ndarray:
        return self.R_world[:, 1]

    @property
    def screen_normal_world(self) -> np.ndarray:
        """Out of the screen, towards the subject: the front camera's viewing direction."""
        return self.R_world[:, 2]

    def corners_world_m(self) -> np.ndarray:
        """Body rectangle (4, 3): bottom-left, bottom-right, top-right, top-left as seen from the screen side."""
        hw, hh = self.width_m / 2, self.height_m / 2
        return self.to_world(np.array([[-hw, -hh, 0.0], [hw, -hh, 0.0], [hw, hh, 0.0], [-hw, hh, 0.0]]))

    def front_camera_world_m(self) -> np.ndarray:
        return self.to_world(np.array([0.0, self.height_m / 2 - FRONT_CAMERA_FROM_TOP_M, 0.0]))

    def front_camera_R_world(self) -> np.ndarray:
        """World-from-camera (3, 3) of the selfie camera: image x = -x_phone, y = -y_phone, z = +z_phone."""
        return self.R_world @ np.diag([-1.0, -1.0, 1.0])

    def rear_camera_world_m(self) -> np.ndarray:
        ox, oy, oz = REAR_CAMERA_OFFSET_M
        return self.to_world(np.array([ox, self.height_m / 2 + oy, oz]))

    def rear_camera_R_world(self) -> np.ndarray:
        """World-from-camera (3, 3) of the rear camera: image x = +x_phone, y = -y_phone, z = -z_phone."""
        return self.R_world @ np.diag([1.0, -1.0, -1.0])


# Phone-from-held-sideways rotation: a quarter turn about the screen normal, top to the subject's left.
LANDSCAPE_TURN = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def selfie_phone_pose(
    pose: SubjectPose,
    rng: np.random.Generator | None = None,
    distance_m: float = 0.35,
    target_world_m: np.ndarray | tuple[float, float, float] | None = None,
    *,
    landscape: bool = False,
) -> PhonePose:
    """Where the subject holds the phone for the selfie and, without moving it, for the tag photo.

    The subject faces the highlight and holds the phone on the line from the zero-pose eyes to
    ``target_world_m`` (the highlight's centre, where the protocol's AprilTag is shown): ``distance_m``
    along that line and ``PHONE_BELOW_EYES_M`` below it, the screen facing the subject, the rear camera
    aimed at the target and the phone's up (its long side; its left with ``landscape``) as near world up
    as that allows. So the tag photo, taken with the phone where it was for the selfie, has the tag in the
    middle. Without ``target_world_m`` the target is the wall point straight ahead of the eyes. The head
    pose does not move the phone. With ``rng``: 1 cm of position jitter (s.d., clipped at 3 cm), after
    which the subject still aims at the target, and a tilt of about 2 degrees (s.d., per axis in the phone
    frame, clipped at 6) on top of the aim.
    """
    eyes = eye_midpoint_zero_pose_m(pose)
    target = (
        np.array([eyes[0], eyes[1], 0.0])
        if target_world_m is None
        else np.asarray(target_world_m, dtype=np.float64).reshape(3)
    )
    if target[2] >= eyes[2] - 1e-6:
        raise GeometryError(f"the target {target.tolist()} is not between the subject and the wall")
    line = _unit(target - eyes)
    centre = eyes + distance_m * line - PHONE_BELOW_EYES_M * _unit(_up_perpendicular(line))
    tilt = np.zeros(3)
    if rng is not None:
        tilt = np.clip(rng.normal(0.0, 2.0, size=3), -6.0, 6.0)
        centre = centre + np.clip(rng.normal(0.0, 0.01, size=3), -0.03, 0.03)
    if centre[2] <= 0.01:
        raise GeometryError(
            f"the phone {distance_m} m in front of a subject at z = {pose.position_z_m} m would be behind the wall"
        )
    turn = LANDSCAPE_TURN if landscape else np.eye(3)
    rot = _aim_rear_camera(centre, target, turn) @ head_rotation(*tilt)
    return PhonePose(R_world=rot, C_world_m=centre)


def _up_perpendicular(direction: np.ndarray) -> np.ndarray:
    """World up made perpendicular to ``direction`` (a unit vector that is not vertical)."""
    up = np.array([0.0, 1.0, 0.0])
    return up - (up @ direction) * direction


def _aim_rear_camera(centre_m: np.ndarray, target_m: np.ndarray, turn: np.ndarray) -> np.ndarray:
    """World-from-phone rotation whose rear camera (at its offset from ``centre_m``) looks at ``target_m``.

    The screen normal (+z_phone) points away from the target; ``turn`` (about that normal) says which of
    the phone's sides is held up, made as vertical as the normal allows. The rear camera sits centimetres
    from the centre, so the aim is refined from the camera's own position (a few steps converge: the
    offset is small next to the distance to the wall).
    """
    ox, oy, oz = REAR_CAMERA_OFFSET_M
    offset = np.array([ox, PHONE_HEIGHT_M / 2 + oy, oz])
    camera = centre_m
    rot = np.eye(3)
    for _ in range(6):
        z = _unit(camera - target_m)
        y = _unit(_up_perpendicular(z))
        rot = np.stack([np.cross(y, z), y, z], axis=1) @ turn
        camera = centre_m + rot @ offset
    return rot


def _unit(v: np.ndarray) -> np.ndarray:
    norm = float(np.linalg.norm(v))
    if norm < 1e-12:
        raise GeometryError("zero-length direction")
    return v / norm


def gaze_rotation(
    head_R: np.ndarray,
    eye_world_m: np.ndarray,
    target_world_m: np.ndarray,
    max_eye_in_head_deg: float | None = None,
) -> np.ndarray:
    """World-from-eye rotation (3, 3) that points the eye's optical axis (-z_eye) at the target.

    The eye's up (y) is the head's up made perpendicular to the axis; at primary gaze the eye frame equals
    the head frame. ``max_eye_in_head_deg`` limits how far the eye turns from the head's forward (a real
    eye manages about 45-50 degrees): beyond it the eye stops at the limit on the way to the target.
    """
    head_R = np.asarray(head_R, dtype=np.float64)
    gaze = _unit(np.asarray(target_world_m, dtype=np.float64) - np.asarray(eye_world_m, dtype=np.float64))
    forward = -head_R[:, 2]
    if max_eye_in_head_deg is not None:
        angle = math.acos(float(np.clip(gaze @ forward, -1.0, 1.0)))
        limit = math.radians(max_eye_in_head_deg)
        if angle > limit:
            side = gaze - (gaze @ forward) * forward
            gaze = math.cos(limit) * forward + math.sin(limit) * _unit(side)
    z = -gaze
    up = head_R[:, 1] - (head_R[:, 1] @ z) * z
    if np.linalg.norm(up) < 1e-6:  # looking straight up or down the head's vertical
        up = head_R[:, 2] - (head_R[:, 2] @ z) * z
    y = _unit(up)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def apex_world_m(eye_world_m: np.ndarray, eye_R_world: np.ndarray) -> np.ndarray:
    """Corneal apex (3,): 13 mm from the rotation centre along the gaze."""
    return np.asarray(eye_world_m) - eye_R_world[:, 2] * (APEX_TO_ROTATION_CENTRE_MM / 1000.0)


def limbus_centre_world_m(eye_world_m: np.ndarray, eye_R_world: np.ndarray) -> np.ndarray:
    """Centre of the iris (limbus circle) in world metres (3,)."""
    depth_m = (APEX_TO_ROTATION_CENTRE_MM - CAP_DEPTH_MM) / 1000.0
    return np.asarray(eye_world_m) - eye_R_world[:, 2] * depth_m


def eye_target_path(
    pose: SubjectPose, phone: PhonePose, n_frames: int, rng: np.random.Generator, fps: float = 60.0
) -> np.ndarray:
    """Gaze targets (n_frames, 3) in world metres: free eye rotation around the phone.

    Fixations of 0.4-2 s at points within 15 degrees of the screen centre (seen from the eyes), joined by
    saccades whose duration follows the main sequence (about 21 ms + 2.2 ms per degree, smoothstep
    profile), plus a slow drift of a few tenths of a degree. Targets lie on the sphere through the phone
    centre around the zero-pose eyes, so both eyes converge on them. Deterministic for the rng.
    """
    if n_frames < 1:
        raise GeometryError(f"n_frames must be positive, got {n_frames}")
    eyes = eye_midpoint_zero_pose_m(pose)
    to_phone = phone.C_world_m - eyes
    dist = float(np.linalg.norm(to_phone))
    base = to_phone / dist
    # An orthonormal basis around the direction to the phone: right (horizontal) and up.
    right = _unit(np.cross(base, np.array([0.0, 1.0, 0.0])))
    up = np.cross(right, base)
    offsets = np.zeros((n_frames, 2))
    current = _disc_point(rng, 15.0)
    frame = 0
    while frame < n_frames:
        hold = int(rng.uniform(0.4, 2.0) * fps)
        offsets[frame : frame + hold] = current
        frame += hold
        if frame >= n_frames:
            break
        nxt = _disc_point(rng, 15.0)
        amp = float(np.linalg.norm(nxt - current))
        dur = max(2, int(round((0.021 + 0.0022 * amp) * fps)))
        s = (np.arange(1, dur + 1) / dur)[:, None]
        s = s * s * (3.0 - 2.0 * s)
        offsets[frame : frame + dur] = (current + s * (nxt - current))[: n_frames - frame]
        frame += dur
        current = nxt
    # Drift: a random walk low-passed over about half a second, about 0.3 degrees in size.
    walk = np.cumsum(rng.normal(0.0, 1.0, size=(n_frames, 2)), axis=0)
    width = max(1, min(n_frames, int(fps / 2)))  # "same" convolution needs the kernel no longer than the walk
    kernel = np.ones(width) / width
    drift = np.stack([np.convolve(walk[:, i], kernel, mode="same") for i in range(2)], axis=1)
    drift -= drift.mean(axis=0)
    scale = float(np.abs(drift).max())
    if scale > 0:
        drift *= 0.3 / scale
    ang = np.radians(np.clip(offsets + drift, -15.0, 15.0))
    dirs = (
        np.cos(ang[:, :1]) * np.cos(ang[:, 1:]) * base
        + np.sin(ang[:, :1]) * np.cos(ang[:, 1:]) * right
        + np.sin(ang[:, 1:]) * up
    )
    return eyes + dist * dirs


def _disc_point(rng: np.random.Generator, radius_deg: float) -> np.ndarray:
    """(horizontal, vertical) angles uniform in a disc of the given radius."""
    r = radius_deg * math.sqrt(rng.uniform())
    a = rng.uniform(0.0, 2.0 * math.pi)
    return np.array([r * math.cos(a), r * math.sin(a)])


def build_eye_scene(
    pose: SubjectPose,
    phone: PhonePose,
    highlight_corners_world_m: np.ndarray,
    side: str,
    eye_R_world: np.ndarray,
    *,
    iris_seed: int = 0,
    pupil_radius_mm: float = 2.0,
) -> EyeScene:
    """The :class:`EyeScene` of one eye (``"left"``/``"right"``) seen by the phone's front camera.

    The crop is a window of the front camera's true image (``camera_forward_world`` set), so it pastes
    into a rendered frame without resampling error; see :func:`eye_crop_in_frame`.
    """
    if side not in EYES:
        raise GeometryError(f"side must be one of {EYES}, got {side!r}")
    centre = eye_positions_world(pose)[side]
    cam_R = phone.front_camera_R_world()
    return EyeScene(
        eye_R_world=eye_R_world,
        apex_world_m=apex_world_m(centre, eye_R_world),
        camera_world_m=phone.front_camera_world_m(),
        camera_up_world=-cam_R[:, 1],
        highlight_corners_world_m=np.asarray(highlight_corners_world_m, dtype=np.float64),
        phone_corners_world_m=phone.corners_world_m(),
        iris_seed=iris_seed,
        pupil_radius_mm=pupil_radius_mm,
        camera_forward_world=cam_R[:, 2],
    )


def eye_crop_in_frame(
    scene: EyeScene, camera_R_world: np.ndarray, K: np.ndarray, crop_mm: float = 14.0
) -> tuple[float, float, float]:
    """Where a :func:`render_eye` crop of ``scene`` lands in the camera's frame: (u, v, side_px).

    ``K`` (3, 3) are the frame's intrinsics (OpenCV, pixel centres at integers) and ``camera_R_world``
    the world-from-camera rotation whose z is ``scene.camera_forward_world``. (u, v) is the projection of
    the limbus centre (the crop's centre pixel) and ``side_px = f * crop_mm / depth`` the crop's width in
    frame pixels, ``depth`` being the limbus centre's depth along the optical axis.
    """
    cam_R = np.asarray(camera_R_world, dtype=np.float64)
    p_cam = cam_R.T @ (scene.limbus_centre_world_m() - scene.camera_world_m)
    if p_cam[2] <= 0:
        raise GeometryError("the eye is behind the camera")
    uvw = np.asarray(K, dtype=np.float64) @ p_cam
    side_px = float(K[0, 0]) * (crop_mm / 1000.0) / float(p_cam[2])
    return float(uvw[0] / uvw[2]), float(uvw[1] / uvw[2]), side_px
