"""Render one take: the selfie video frame by frame, its AprilTag photo, and per-frame ground truth.

The per-take function :func:`simulate_take` is pure: a :class:`TakeJob` (and the located face) in, files
written atomically, a JSON-able truth record out; its random numbers come only from the job's seed.

Speed: the head is still during a take, so the warped, blurred face is made once and each frame only
redraws two small eye boxes. The gaze is quantised into states of 0.6 degrees and every state's eyes are
ray-traced once, at the pixel size the eye really has in the frame.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from capture.simulate.cornea import LIMBUS_RADIUS_MM, EyeScene, render_eye
from capture.simulate.face import (
    EYES,
    EventRates,
    EyeOpening,
    FaceModel,
    InjectedEvent,
    blink_openness,
    composite_eye,
    face_brow_px,
    face_homography,
    plan_events,
    stroke_mask,
    warp_face,
)
from capture.simulate.geometry import (
    PhonePose,
    SubjectPose,
    apex_world_m,
    eye_crop_in_frame,
    eye_positions_world,
    eye_target_path,
    gaze_rotation,
    limbus_centre_world_m,
    selfie_phone_pose,
)
from capture.simulate.tagphoto import (
    REAR_CAMERA,
    PinholeCamera,
    encode_jpeg,
    render_tag_photo,
    world_to_camera,
)
from capture.simulate.video import PlanarFrame, SensorNoise, VideoSpec, VideoWriter, motion_blur_frame
from protocols import PlannedTake, Protocol, atomic_path, write_bytes_atomic

log = logging.getLogger(__name__)

FRONT_HFOV_DEG = 80.0  # across the long side of the front camera's frame
GAZE_STEP_DEG = 0.6
MAX_EYE_IN_HEAD_DEG = 45.0
LID_FOLLOW_DEG = 20.0
SELFIE_DISTANCE_M = 0.35
WALL_CLEARANCE_M = 0.10  # the phone stays this far (less 3 cm of jitter) from the wall

TRUTH_SCHEMA = pa.schema(
    [
        pa.field("frame_index", pa.int32(), nullable=False),
        pa.field("time_s", pa.float64(), nullable=False),
        pa.field("eye", pa.string(), nullable=False),  # left | right, the subject's own
        pa.field("iris_x_px", pa.float32(), nullable=False),  # full-resolution, display orientation
        pa.field("iris_y_px", pa.float32(), nullable=False),
        pa.field("iris_radius_px", pa.float32(), nullable=False),  # limbus radius
        pa.field("inter_ocular_px", pa.float32(), nullable=False),  # between the two iris centres
        pa.field("eye_in_frame", pa.bool_(), nullable=False),
        pa.field("openness", pa.float32(), nullable=False),  # lid aperture / natural aperture: 1 open, 0 shut
        pa.field("lid_aperture_px", pa.float32(), nullable=False),
        pa.field("blink", pa.bool_(), nullable=False),  # inside an injected blink
        pa.field("motion_blur", pa.bool_(), nullable=False),  # inside an injected motion blur
        pa.field("blur_length_px", pa.float32(), nullable=False),  # 0 without motion blur
        pa.field("occluded", pa.bool_(), nullable=False),  # inside an injected occlusion of this eye
        pa.field("occluded_fraction", pa.float32(), nullable=False),  # of the spot, by lids/lashes/hair
        pa.field("spot_area_mm2", pa.float32(), nullable=False),  # whole spot at the limbus plane
        pa.field("spot_area_px", pa.float32(), nullable=False),  # visible spot in frame pixels
        pa.field("spot_area_unoccluded_px", pa.float32(), nullable=False),
        pa.field("phone_hole_fraction", pa.float32(), nullable=False),
        pa.field("gaze_state", pa.int32(), nullable=False),  # index of the rendered eye state
    ]
)


@dataclass(frozen=True)
class TakeJob:
    """Everything one take needs; picklable, so a process pool can run it."""

    protocol: Protocol
    session_id: str
    subject: str
    height_m: float
    take: PlannedTake
    video: VideoSpec
    events: EventRates
    seed: int
    session_dir: Path
    truth_dir: Path
    iris_seed: int = 0
    pupil_radius_mm: float = 2.0
    blur_sigma_px: float = 0.8
    noise_sigma: float = 2.0
    photo_blur_sigma_px: float = 1.0
    supersample: int = 2

    def rng(self, purpose: int) -> np.random.Generator:
        """An independent stream per purpose, so changing one knob (e.g. event rates) keeps the others."""
        return np.random.default_rng(
            np.random.SeedSequence([self.seed, _crc(self.session_id), _crc(self.take.take_id), purpose])
        )


def _crc(text: str) -> int:
    return zlib.crc32(text.encode("utf-8"))


RNG_PHONE, RNG_GAZE, RNG_EVENTS, RNG_NOISE, RNG_PHOTO, RNG_TIMES = range(6)


def front_camera(spec: VideoSpec) -> PinholeCamera:
    """The selfie camera in display orientation: FRONT_HFOV_DEG across the long side, square pixels."""
    w, h = spec.display_size
    f = (max(w, h) / 2) / math.tan(math.radians(FRONT_HFOV_DEG) / 2)
    return PinholeCamera(w, h, f, f, (w - 1) / 2, (h - 1) / 2)


def upright(R_world_cam: np.ndarray) -> tuple[np.ndarray, int]:
    """Turn a camera about its axis by k * 90 degrees so image y points down the world; (R, k)."""
    best, best_k = R_world_cam, 0
    for k in range(4):
        c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][k]
        R = R_world_cam @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)
        if -R[1, 1] > -best[1, 1] + 1e-9:
            best, best_k = R, k
    return best, best_k


@dataclass(frozen=True)
class TakeGeometry:
    pose: SubjectPose
    head_R: np.ndarray
    eyes_world_m: dict[str, np.ndarray]
    phone: PhonePose
    front_R: np.ndarray
    front_C: np.ndarray
    front_K: PinholeCamera
    rear_R: np.ndarray
    rear_C: np.ndarray
    rear_camera: PinholeCamera

    def view_angle_deg(self) -> float:
        """How obliquely the selfie camera sees the face (see :func:`view_angle_deg`)."""
        return _view_angle_deg(
            self.head_R, np.mean([self.eyes_world_m[s] for s in EYES], axis=0), self.front_C
        )


def _view_angle_deg(head_R: np.ndarray, eye_midpoint_m: np.ndarray, camera_m: np.ndarray) -> float:
    """Angle between the head's forward direction and the line from the eye midpoint to the camera."""
    forward = np.asarray(head_R, dtype=np.float64) @ np.array([0.0, 0.0, -1.0])
    to_camera = np.asarray(camera_m, dtype=np.float64) - eye_midpoint_m
    cos = float(forward @ to_camera / np.linalg.norm(to_camera))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def take_geometry(job: TakeJob) -> TakeGeometry:
    """Subject, phone and both cameras of a take, from the protocol and the job's seed."""
    proto, t = job.protocol, job.take
    fs = proto.field_spec(t.field)
    x, z = fs.position_m(t.region_row, t.region_col, t.position, proto.grid, proto.positions)
    pose = SubjectPose(
        x, z, job.height_m, t.yaw_deg, t.pitch_deg, proto.poses.roll_deg, proto.facing_yaw_deg(x, z)
    )
    # Arm's length is 35 cm, but nobody holds a phone against the screen: near the wall it comes closer.
    distance = min(SELFIE_DISTANCE_M, pose.position_z_m - WALL_CLEARANCE_M)
    w, h = job.video.display_size
    # The subject faces the highlight and photographs the tag on it without moving the phone; a landscape
    # clip is filmed with the phone held sideways, its top (and cameras) to the subject's left.
    phone = selfie_phone_pose(
        pose,
        job.rng(RNG_PHONE),
        distance_m=distance,
        target_world_m=fs.apriltag.centre_world_m,
        landscape=w > h,
    )
    front_R, _ = upright(phone.front_camera_R_world())
    rear_R, k = upright(phone.rear_camera_R_world())
    # PhonePose's rear frame is a portrait image; an odd quarter turn makes the upright photo landscape.
    rear_cam = REAR_CAMERA if k % 2 else REAR_CAMERA.transposed()
    return TakeGeometry(
        pose=pose,
        head_R=pose.head_R_world(),
        eyes_world_m=eye_positions_world(pose),
        phone=phone,
        front_R=front_R,
        front_C=phone.front_camera_world_m(),
        front_K=front_camera(job.video),
        rear_R=rear_R,
        rear_C=phone.rear_camera_world_m(),
        rear_camera=rear_cam,
    )


def _project(geo: TakeGeometry, pts_world: np.ndarray) -> np.ndarray:
    return geo.front_K.project(world_to_camera(geo.front_R, geo.front_C, pts_world))


def face_targets_px(geo: TakeGeometry, face: FaceModel) -> dict[str, np.ndarray]:
    """Where the photo's iris centres, mouth and brow must land: the head's eye openings, mouth and the
    mouth's mirror image through the eyes (:func:`face_brow_px`), projected; the four span the face plane.

    The lids sit on the cornea and follow the gaze, so each opening is centred on the limbus centre of the
    eye looking at the phone, the eye's turn in the head limited to LID_FOLLOW_DEG (the photo's subject
    looked into the camera; the lids do not follow an eye that turns far within the head).
    """
    lim = {}
    for s in EYES:
        centre = geo.eyes_world_m[s]
        eye_R = gaze_rotation(geo.head_R, centre, geo.phone.C_world_m, LID_FOLLOW_DEG)
        lim[s] = limbus_centre_world_m(centre, eye_R)
    mid = (lim["left"] + lim["right"]) / 2
    ipd = float(np.linalg.norm(lim["left"] - lim["right"]))
    # Head frame: y up, z out of the back; the mouth sits below the eyes and about 1 cm in front of them.
    mouth = mid + geo.head_R @ np.array([0.0, -face.mouth_below_eyes_ratio * ipd, -0.01])
    brow = face_brow_px(lim["left"], lim["right"], mouth)
    pts = _project(geo, np.vstack([lim["left"], lim["right"], mouth, brow]))
    return {"left": pts[0], "right": pts[1], "mouth": pts[2], "brow": pts[3]}


def quantise_gaze(targets_world_m: np.ndarray, distance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(state_targets (S, 3), state_of_frame (N,)): targets snapped to a grid of GAZE_STEP_DEG."""
    step = distance_m * math.tan(math.radians(GAZE_STEP_DEG))
    keys = np.round(targets_world_m / step).astype(np.int64)
    uniq, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # number states by first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return uniq[order] * step, rank[inverse.reshape(-1)]


@dataclass
class _EyeState:
    eyeball: np.ndarray  # (h, w, 3) float32 display values in the eye box
    spot: np.ndarray  # (h, w) float32 spot coverage in the eye box
    iris_px: tuple[float, float]
    iris_radius_px: float
    spot_area_mm2: float
    phone_hole_fraction: float
    lid_lift_px: float  # how far this gaze moves the lids (EyeOpening.lift_px)


def _to_display(rgb_linear: np.ndarray) -> np.ndarray:
    return (np.clip(rgb_linear, 0.0, 1.0) ** (1 / 2.2) * 255.0).astype(np.float32)


def _render_state(
    job: TakeJob,
    geo: TakeGeometry,
    field_corners: np.ndarray,
    side: str,
    target: np.ndarray,
    opening: EyeOpening,
    lids_iris_px: np.ndarray,
) -> _EyeState:
    centre = geo.eyes_world_m[side]
    eye_R = gaze_rotation(geo.head_R, centre, target, MAX_EYE_IN_HEAD_DEG)
    scene = EyeScene(
        eye_R_world=eye_R,
        apex_world_m=apex_world_m(centre, eye_R),
        camera_world_m=geo.front_C,
        camera_up_world=-geo.front_R[:, 1],
        highlight_corners_world_m=field_corners,
        phone_corners_world_m=geo.phone.corners_world_m(),
        iris_seed=job.iris_seed,
        pupil_radius_mm=job.pupil_radius_mm,
        camera_forward_world=geo.front_R[:, 2],
    )
    u, v, side10 = eye_crop_in_frame(scene, geo.front_R, geo.front_K.K, 10.0)
    px_per_mm = side10 / 10.0
    x0, y0, x1, y1 = opening.box
    # The lids follow the eye up and down (they were placed around the eye looking at the phone).
    lift = opening.lift_px((u, v), lids_iris_px)
    # The eyeball only shows through the lids: trace the opening (plus the blur's reach), not the box.
    lids = np.vstack([opening.upper_at(1.0, lift), opening.lower_at(lift)])
    half = float(np.max(np.abs(lids - (u, v)))) + 3.0 * job.blur_sigma_px + 2.0
    size = 2 * int(math.ceil(half)) + 1
    # Crop exactly `size` frame pixels wide: the render pastes at scale 1, shifted by a sub-pixel amount.
    render = render_eye(scene, size_px=size, crop_mm=size / px_per_mm, supersample=job.supersample)
    c = (size - 1) / 2.0
    M = np.array([[1.0, 0.0, u - c - x0], [0.0, 1.0, v - c - y0]])
    box = (x1 - x0, y1 - y0)
    eyeball = cv2.warpAffine(
        _to_display(render.rgb), M, box, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    spot = cv2.warpAffine(
        render.spot_mask, M, box, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )
    return _EyeState(
        eyeball=eyeball,
        spot=spot,
        iris_px=(u, v),
        iris_radius_px=LIMBUS_RADIUS_MM * px_per_mm,
        spot_area_mm2=render.spot_area_mm2,
        phone_hole_fraction=render.phone_hole_fraction,
        lid_lift_px=lift,
    )


class _Eye:
    """One eye of a take: its lid box, the face under it and its rendered gaze states."""

    def __init__(
        self, side: str, opening: EyeOpening, face_sharp: np.ndarray, states: list[_EyeState], pad: int
    ):
        self.side = side
        self.opening = opening
        x0, y0, x1, y1 = opening.box
        self.face_box = face_sharp[y0:y1, x0:x1].astype(np.float32)
        self.states = states
        self.spot_full = [float(s.spot.sum()) for s in states]
        # The part of the box that is pasted each frame: inside the blur's reach, on even pixels (4:2:0).
        p = pad
        ix0, iy0 = x0 + p + (x0 + p) % 2, y0 + p + (y0 + p) % 2
        ix1, iy1 = x1 - p - (x1 - p) % 2, y1 - p - (y1 - p) % 2
        self.inner = (ix0, iy0, max(ix0, ix1), max(iy0, iy1))

    def lid_openness_for(self, state: int, hide: float) -> float:
        """The openness at which the upper lid hides about ``hide`` of this state's spot (bisection)."""
        full = self.spot_full[state]
        if full <= 0:
            return 0.5
        lo, hi = 0.0, 1.0
        for _ in range(7):
            mid = (lo + hi) / 2
            opening = self.opening.masks(mid, self.states[state].lid_lift_px)[0]
            hidden = 1.0 - float((self.states[state].spot * opening).sum()) / full
            lo, hi = (mid, hi) if hidden > hide else (lo, mid)
        return (lo + hi) / 2


def _events_for_eye(
    events: list[InjectedEvent], frame: int, side: str
) -> tuple[float, InjectedEvent | None, bool]:
    """(openness, active occlusion of this eye, in a blink) at ``frame``."""
    openness, occl, blink = 1.0, None, False
    for ev in events:
        if not ev.covers(frame):
            continue
        if ev.kind == "blink":
            openness = min(openness, blink_openness(ev.phase(frame)))
            blink = True
        elif ev.kind == "occlusion" and ev.eye == side:
            occl = ev
    return openness, occl, blink


def simulate_take(job: TakeJob, face: FaceModel) -> dict[str, Any]:
    """Render the take's video, tag photo and truth table; returns the take's truth record (JSON-able)."""
    spec = job.video
    geo = take_geometry(job)
    fs = job.protocol.field_spec(job.take.field)
    corners = np.array(fs.highlight.corners_world_m(), dtype=np.float64)
    W, H = spec.display_size
    times = spec.frame_times_s(job.rng(RNG_TIMES))
    n = len(times)

    targets_px = face_targets_px(geo, face)
    homography = face_homography(face, targets_px)
    face_sharp = warp_face(face, homography, (W, H))
    static = cv2.GaussianBlur(face_sharp, (0, 0), job.blur_sigma_px)
    pad = int(math.ceil(3 * job.blur_sigma_px)) + 1
    iod_frame = float(np.linalg.norm(targets_px["left"] - targets_px["right"]))
    # room around the lids for lashes, strokes and the lids' travel with the gaze (15 degrees up or down
    # moves the iris about 3 mm, 0.05 of the inter-ocular distance)
    margin = pad + 3 + int(math.ceil(0.11 * iod_frame))
    openings = {s: EyeOpening(face, s, homography, (W, H), margin) for s in EYES}

    targets = eye_target_path(geo.pose, geo.phone, n, job.rng(RNG_GAZE), fps=spec.fps)
    dist = float(
        np.linalg.norm(geo.phone.C_world_m - (geo.eyes_world_m["left"] + geo.eyes_world_m["right"]) / 2)
    )
    state_targets, state_of = quantise_gaze(targets, dist)
    eyes = {
        s: _Eye(
            s,
            openings[s],
            face_sharp,
            [_render_state(job, geo, corners, s, t, openings[s], targets_px[s]) for t in state_targets],
            pad,
        )
        for s in EYES
    }
    events = plan_events(job.events, times, iod_frame, job.rng(RNG_EVENTS))
    rng_ev = job.rng(RNG_EVENTS + 100)
    occl_cache: dict[tuple[int, str], tuple[float, np.ndarray | None]] = {}

    sensor = SensorNoise(W, H, spec.bit_depth, job.noise_sigma, job.rng(RNG_NOISE))
    static_frame = PlanarFrame.from_rgb(static, spec.bit_depth)
    del static

    rows: dict[str, list[Any]] = {f.name: [] for f in TRUTH_SCHEMA}
    video_path = job.session_dir / job.take.video_file
    with atomic_path(video_path) as tmp, VideoWriter(tmp, spec) as writer:
        for i in range(n):
            frame = static_frame.copy()
            st = int(state_of[i])
            blur = next((ev for ev in events if ev.kind == "motion_blur" and ev.covers(i)), None)
            blur_len = max(2.0, blur.strength * math.sin(math.pi * blur.phase(i))) if blur else 0.0
            iris = {}
            for s in EYES:
                eye, state = eyes[s], eyes[s].states[st]
                openness, occl, blink = _events_for_eye(events, i, s)
                strokes = None
                if occl is not None:
                    key = (occl.start_frame, s)
                    if key not in occl_cache:
                        occl_cache[key] = _occluder(eye, st, occl, rng_ev)
                    lid_open, strokes = occl_cache[key]
                    openness = min(openness, lid_open)
                opening, shade, lashes = eye.opening.masks(openness, state.lid_lift_px)
                comp = composite_eye(eye.face_box, state.eyeball, opening, shade, lashes, strokes, state.spot)
                blurred = cv2.GaussianBlur(comp, (0, 0), job.blur_sigma_px)
                ix0, iy0, ix1, iy1 = eye.inner
                x0, y0 = eye.opening.box[:2]
                frame.paste_rgb(blurred[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0], ix0, iy0)
                seen = opening * (1.0 - lashes)
                if strokes is not None:
                    seen = seen * (1.0 - strokes)
                visible = float((state.spot * seen).sum())
                full = eye.spot_full[st]
                iris[s] = state.iris_px
                rows["frame_index"].append(i)
                rows["time_s"].append(float(times[i]))
                rows["eye"].append(s)
                rows["iris_x_px"].append(state.iris_px[0])
                rows["iris_y_px"].append(state.iris_px[1])
                rows["iris_radius_px"].append(state.iris_radius_px)
                rows["eye_in_frame"].append(
                    _in_frame(state.iris_px, state.iris_radius_px, W, H) and eye.opening.in_frame
                )
                rows["openness"].append(openness)
                rows["lid_aperture_px"].append(eye.opening.aperture_px(openness, state.lid_lift_px))
                rows["blink"].append(blink)
                rows["motion_blur"].append(blur is not None)
                rows["blur_length_px"].append(blur_len)
                rows["occluded"].append(occl is not None)
                rows["occluded_fraction"].append(1.0 - visible / full if full > 0 else 0.0)
                rows["spot_area_mm2"].append(state.spot_area_mm2)
                rows["spot_area_px"].append(visible)
                rows["spot_area_unoccluded_px"].append(full)
                rows["phone_hole_fraction"].append(state.phone_hole_fraction)
                rows["gaze_state"].append(st)
            iod = float(np.hypot(iris["left"][0] - iris["right"][0], iris["left"][1] - iris["right"][1]))
            rows["inter_ocular_px"] += [iod, iod]
            if blur is not None:
                motion_blur_frame(frame, blur_len, blur.angle_deg)
            sensor.add_to(frame)
            writer.write_planar(frame, float(times[i]))

    photo = render_tag_photo(
        geo.rear_camera, geo.rear_R, geo.rear_C, fs, job.rng(RNG_PHOTO), blur_sigma_px=job.photo_blur_sigma_px
    )
    write_bytes_atomic(job.session_dir / job.take.apriltag_file, encode_jpeg(photo.image))

    record = _truth_record(job, geo, times, events, len(state_targets), photo)
    table = pa.Table.from_pydict(rows, schema=TRUTH_SCHEMA)
    # Written last: a truth table with a matching fingerprint marks the take as finished (resume).
    write_truth_table(
        truth_table_path(job),
        table,
        {
            TRUTH_RECORD_KEY: json.dumps(record, sort_keys=True).encode(),
            FINGERPRINT_KEY: job_fingerprint(job, face).encode(),
        },
    )
    return record


def _in_frame(xy: tuple[float, float], r: float, w: int, h: int) -> bool:
    return r <= xy[0] <= w - 1 - r and r <= xy[1] <= h - 1 - r


def _occluder(
    eye: _Eye, state: int, ev: InjectedEvent, rng: np.random.Generator
) -> tuple[float, np.ndarray | None]:
    """(lid openness, stroke mask) for an occlusion event, fixed at its first frame's gaze state."""
    if ev.occluder == "lid":
        return eye.lid_openness_for(state, ev.strength), None
    spot = eye.states[state].spot
    total = float(spot.sum())
    if total > 0:
        ys, xs = np.mgrid[0 : spot.shape[0], 0 : spot.shape[1]]
        centre = np.array([(spot * xs).sum() / total, (spot * ys).sum() / total])
    else:  # no spot to hide: cover the iris centre anyway, the truth then says 0
        x0, y0 = eye.opening.box[:2]
        centre = np.array(eye.states[state].iris_px) - (x0, y0)
    radius = math.sqrt(max(total, 1.0) / math.pi)
    x0, y0, x1, y1 = eye.opening.box
    lift = eye.states[state].lid_lift_px
    lid = eye.opening.upper_at(1.0, lift) - (x0, y0)
    mask = stroke_mask(
        (x1 - x0, y1 - y0), centre, radius, ev.occluder or "hair", ev.strength, ev.angle_deg, rng, lid
    )
    # Keep strokes on the eye: the box edge must stay untouched so the blurred paste is seamless.
    grow = cv2.dilate(eye.opening.masks(1.0, lift)[0], np.ones((5, 5), np.uint8))
    return 1.0, mask * np.clip(grow * 2, 0, 1)


def _mat(a: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(a)]


def _vec(a: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(a).reshape(-1)]


def view_angle_deg(take_record: dict[str, Any]) -> float:
    """How obliquely the selfie camera sees the face in a take of truth.json (:func:`_truth_record`): the
    angle between the head's forward direction and the line from the eye midpoint to the front camera."""
    eyes = np.mean([take_record["eye_positions_world_m"][s] for s in EYES], axis=0)
    return _view_angle_deg(take_record["head_R_world"], eyes, take_record["front_camera"]["C_world_m"])


def _truth_record(
    job: TakeJob, geo: TakeGeometry, times: np.ndarray, events: list[InjectedEvent], n_states: int, photo: Any
) -> dict[str, Any]:
    t = job.take
    spec = job.video
    return {
        "take_id": t.take_id,
        "kind": t.kind,
        "region": [t.region_row, t.region_col],
        "position": t.position,
        "position_world_m": [geo.pose.position_x_m, geo.pose.position_z_m],
        "head_pose_deg": {"yaw": geo.pose.yaw_deg, "pitch": geo.pose.pitch_deg, "roll": geo.pose.roll_deg},
        "facing_yaw_deg": geo.pose.facing_yaw_deg,
        "head_R_world": _mat(geo.head_R),
        "eye_positions_world_m": {s: _vec(geo.eyes_world_m[s]) for s in EYES},
        "phone": {
            "R_world": _mat(geo.phone.R_world),
            "C_world_m": _vec(geo.phone.C_world_m),
            "width_m": geo.phone.width_m,
            "height_m": geo.phone.height_m,
        },
        "front_camera": {"R_world": _mat(geo.front_R), "C_world_m": _vec(geo.front_C)},
        "rear_camera": {
            "R_world": _mat(geo.rear_R),
            "C_world_m": _vec(geo.rear_C),
            "width": geo.rear_camera.width,
            "height": geo.rear_camera.height,
            "K": _mat(geo.rear_camera.K),
        },
        "apriltag": {
            "file": t.apriltag_file,
            "pose_R": _mat(photo.pose_R),
            "pose_t_m": _vec(photo.pose_t),
            "corners_px": None if photo.corners_px is None else _mat(photo.corners_px),
            "in_view": photo.in_view,
        },
        "video": {
            "file": t.video_file,
            "codec": spec.codec,
            "width": spec.width,
            "height": spec.height,
            "display_width": spec.display_size[0],
            "display_height": spec.display_size[1],
            "fps": spec.fps,
            "rotation_deg": spec.rotation_deg,
            "mirrored": spec.mirrored,
            "vfr": spec.vfr,
            "frame_count": len(times),
            "duration_s": float(times[-1] + 1.0 / spec.fps),
        },
        "gaze_states": n_states,
        "events": [e.to_dict(times) for e in events],
        "truth_table": f"{t.take_id}.parquet",
    }


TRUTH_RECORD_KEY = b"ciskit.simulate.take"
FINGERPRINT_KEY = b"ciskit.simulate.fingerprint"
# Bump when the rendering changes, so that reruns redo old takes instead of resuming them.
# 2: the phone is held on the line to the highlight's centre; 3: lids follow the gaze; 4: the face photo is a
# plane in perspective (a homography), not an affine map, so its nearer side is drawn larger
RENDER_VERSION = 4


def truth_table_path(job: TakeJob) -> Path:
    return job.truth_dir / f"{job.take.take_id}.parquet"


def job_fingerprint(job: TakeJob, face: FaceModel) -> str:
    """A hash of everything that decides a take's files: same fingerprint, same bytes."""
    doc = {
        "render_version": RENDER_VERSION,
        "protocol": [job.protocol.name, job.protocol.version, job.protocol.sha256],
        "session": job.session_id,
        "subject": job.subject,
        "height_m": job.height_m,
        "take": dataclasses.asdict(job.take),
        "video": dataclasses.asdict(job.video),
        "events": dataclasses.asdict(job.events),
        "seed": job.seed,
        "face": face.sha256,
        "knobs": [
            job.iris_seed,
            job.pupil_radius_mm,
            job.blur_sigma_px,
            job.noise_sigma,
            job.photo_blur_sigma_px,
            job.supersample,
        ],
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def finished_take(job: TakeJob, face: FaceModel) -> dict[str, Any] | None:
    """The truth record of a take already simulated with the same fingerprint and files, else None."""
    path = truth_table_path(job)
    if not (
        path.is_file()
        and (job.session_dir / job.take.video_file).is_file()
        and (job.session_dir / job.take.apriltag_file).is_file()
    ):
        return None
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowInvalid):
        return None
    if meta.get(FINGERPRINT_KEY, b"").decode() != job_fingerprint(job, face):
        return None
    return json.loads(meta[TRUTH_RECORD_KEY])


def write_truth_table(path: Path, table: pa.Table, metadata: dict[bytes, bytes]) -> None:
    """The take's per-frame truth as Parquet, atomically, with the take's record in the schema metadata."""
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), **metadata})
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")
