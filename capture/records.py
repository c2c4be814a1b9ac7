"""Arrow schemas that capture owns: what ingest writes for every take and for every eye crop.

Labelling reads these; nothing downstream reads capture's internals. Coordinates are in the video's display
orientation (after rotation), in full-resolution pixels; crop coordinates are in crop pixels.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import pyarrow as pa

if TYPE_CHECKING:
    from protocols import PlannedTake, Protocol

SCHEMA_VERSION = 2  # 2: TAKE_SCHEMA's mirrored

EYES = ("left", "right")  # the subject's own left and right eye

# One row per take: its identity, the labels the plan gives it, what the probe found, the phone pose.
TAKE_SCHEMA = pa.schema(
    [
        pa.field("session_id", pa.string(), nullable=False),
        pa.field("subject", pa.string(), nullable=False),
        pa.field("height_m", pa.float32(), nullable=False),
        pa.field("field", pa.string(), nullable=False),
        pa.field("protocol", pa.string(), nullable=False),  # name@vN
        pa.field("take_id", pa.string(), nullable=False),
        pa.field("kind", pa.string(), nullable=False),  # position | pose
        pa.field("region_row", pa.int16(), nullable=False),
        pa.field("region_col", pa.int16(), nullable=False),
        pa.field("position", pa.string(), nullable=False),  # t1.. | centre
        pa.field("yaw_deg", pa.float32(), nullable=False),
        pa.field("pitch_deg", pa.float32(), nullable=False),
        pa.field("roll_deg", pa.float32(), nullable=False),
        pa.field("video_path", pa.string(), nullable=False),  # relative to the session folder
        pa.field("video_sha256", pa.string(), nullable=False),
        pa.field("apriltag_path", pa.string(), nullable=False),
        pa.field("apriltag_sha256", pa.string()),  # null when the photo is missing
        # probe
        pa.field("codec", pa.string()),
        pa.field("bit_depth", pa.int8()),
        pa.field("width", pa.int32()),  # display orientation
        pa.field("height", pa.int32()),
        pa.field("fps", pa.float32()),  # mean rate from timestamps
        pa.field("variable_frame_rate", pa.bool_()),
        pa.field("duration_s", pa.float32()),
        pa.field("rotation_deg", pa.int16()),  # counter-clockwise, stored -> display
        # display orientation flips the stored pixels left to right, after the rotation: the display matrix
        # says so, or session.yaml's phone.selfies_mirrored (not both)
        pa.field("mirrored", pa.bool_()),
        pa.field("frame_count", pa.int32()),
        # phone pose in the field's world frame (protocols.schema conventions); null when unknown
        pa.field("phone_pose_ok", pa.bool_(), nullable=False),
        pa.field("phone_pose_reason", pa.string()),  # why not ok
        pa.field("phone_R_world", pa.list_(pa.float64(), 9)),  # row-major, world-from-phone-rear-camera
        pa.field("phone_C_world_m", pa.list_(pa.float64(), 3)),
        pa.field("phone_reprojection_px", pa.float32()),
        pa.field("phone_ambiguity_ratio", pa.float32()),
        pa.field("status", pa.string(), nullable=False),  # ok | failed
        pa.field("error", pa.string()),
        pa.field("ingest_version", pa.string(), nullable=False),
    ]
)


def planned_take_columns(
    protocol: Protocol,
    take: PlannedTake,
    session_id: str,
    subject: str,
    height_m: float,
    *,
    video_path: str | None = None,
    apriltag_path: str | None = None,
) -> dict[str, Any]:
    """The TAKE_SCHEMA columns that the plan and the session fix before any file is read: the take's
    identity, its labels (region, position, head pose) and its files (relative to the session folder; by
    default the plan's names). Ingest, the synthetic work dirs and the tests build take rows from this."""
    return {
        "session_id": session_id,
        "subject": subject,
        "height_m": height_m,
        "field": take.field,
        "protocol": protocol.ref,
        "take_id": take.take_id,
        "kind": take.kind,
        "region_row": take.region_row,
        "region_col": take.region_col,
        "position": take.position,
        "yaw_deg": take.yaw_deg,
        "pitch_deg": take.pitch_deg,
        "roll_deg": protocol.poses.roll_deg,
        "video_path": take.video_file if video_path is None else video_path,
        "apriltag_path": take.apriltag_file if apriltag_path is None else apriltag_path,
    }


# One row per frame and eye: where the eye is, its crop, and the measurements labelling needs.
CROP_SCHEMA = pa.schema(
    [
        pa.field("take_id", pa.string(), nullable=False),
        pa.field("session_id", pa.string(), nullable=False),
        pa.field("frame_index", pa.int32(), nullable=False),
        pa.field("time_s", pa.float64(), nullable=False),  # presentation time from the stream
        pa.field("eye", pa.string(), nullable=False),  # left | right (the subject's)
        pa.field("face_found", pa.bool_(), nullable=False),
        pa.field("face_score", pa.float32()),
        pa.field("eye_in_frame", pa.bool_(), nullable=False),
        pa.field("tracked", pa.bool_(), nullable=False),  # True: position from tracking, not a full detection
        pa.field("iris_x_px", pa.float32()),
        pa.field("iris_y_px", pa.float32()),
        pa.field("iris_radius_px", pa.float32()),
        pa.field("inter_ocular_px", pa.float32()),
        pa.field("openness", pa.float32()),  # eyelid opening / iris diameter; ~1 open, ~0 closed
        pa.field("blink_score", pa.float32()),  # the locator's own blink score where it has one
        # the iris centre is a limbus fit's (this frame's or tracked from one); false: the fit was tried and
        # failed, so it is the face model's own (often half a radius off at oblique views); null: no eye,
        # or an iris too small to fit (capture.eyes.REFINE_MIN_RADIUS_PX)
        pa.field("iris_fitted", pa.bool_()),
        # the crop: square, centred on the iris, side = CROP_IRIS_RADII iris radii, resampled to crop_px
        pa.field("crop_jpeg", pa.binary()),  # null when no crop could be cut
        pa.field("crop_px", pa.int16()),
        pa.field("crop_px_per_mm", pa.float32()),
        # measurements on the crop
        pa.field("sharpness", pa.float32()),
        pa.field("motion_blur", pa.float32()),
        pa.field("exposure_over", pa.float32()),  # fraction of saturated pixels
        pa.field("exposure_under", pa.float32()),  # fraction of near-black pixels
        pa.field("mean_luma", pa.float32()),
        pa.field("spot_present", pa.bool_()),
        pa.field("spot_area_px", pa.float32()),  # in crop pixels
        pa.field("spot_cx_px", pa.float32()),
        pa.field("spot_cy_px", pa.float32()),
        pa.field("spot_bbox", pa.list_(pa.float32(), 4)),  # x0, y0, x1, y1 in crop pixels
        pa.field("spot_under_lid", pa.float32()),  # share of the expected spot hidden by the eyelid
        pa.field("spot_edge_cut", pa.float32()),  # share of the spot's boundary on the cornea's edge
        pa.field(
            "spot_hidden", pa.float32()
        ),  # share of the spot's outline hidden by lashes, hair (capture.measure)
        # edge steepness at 0, 90, 45 and 135 degrees (sharpness is the least); labelling compares it per take
        pa.field("edge_steepness", pa.list_(pa.float32(), 4)),
    ]
)

# One row per problem of a take (or of a session): what went wrong, where and why; the run goes on.
# ``fatal`` True: the take (or session) failed because of it. False: the take is kept and the row is a
# warning, e.g. a photo without a tag (the take's phone pose is unknown) or a probe check under --lenient.
ERROR_SCHEMA = pa.schema(
    [
        pa.field("session", pa.string(), nullable=False),
        pa.field("take_id", pa.string()),  # null for a session-level failure
        pa.field("stage", pa.string(), nullable=False),  # session | probe | decode | apriltag | ...
        pa.field("path", pa.string()),
        pa.field("reason", pa.string(), nullable=False),
        pa.field("message", pa.string(), nullable=False),
        pa.field("fatal", pa.bool_(), nullable=False),
        pa.field("time_utc", pa.string(), nullable=False),
    ]
)

# Crops span this many iris radii: the limbus is ~5.5 mm in every adult, so every crop covers the same
# millimetres whatever the camera distance.
CROP_IRIS_RADII = 2.6
LIMBUS_RADIUS_MM = 5.5


class CaptureError(Exception):
    """A capture input or step failed; ``stage`` and ``reason`` are the short codes of the errors table.

    The message names the file and the problem; the CLI prints it, ingest records it and goes on.
    """

    stage = "capture"

    def __init__(self, message: str, *, reason: str, path: str | None = None, stage: str | None = None):
        super().__init__(message)
        self.reason = reason
        self.path = path
        if stage is not None:
            self.stage = stage


class ProbeError(CaptureError):
    """The video is missing, unreadable, or breaks the protocol (too short, wrong rate or size)."""

    stage = "probe"


class DecodeError(CaptureError):
    """Decoding stopped early or failed (a truncated or corrupt video)."""

    stage = "decode"


class LocatorError(CaptureError):
    """The face/eye locator cannot start (its model file is missing or not a FaceLandmarker bundle)."""

    stage = "eyes"


class PhonePoseError(CaptureError):
    """The AprilTag photo gives no trustworthy phone pose; ``reason`` says why."""

    stage = "apriltag"


class CalibrationError(CaptureError):
    """Camera intrinsics cannot be read or computed (bad camera.yaml, board file, or too few views)."""

    stage = "calibration"
