"""Arrow schema that labelling owns: per crop, its labels and its validity decision with reasons.

One row per (take_id, frame_index, eye), the same key as capture's CROP_SCHEMA; crops themselves are not
copied here, so thresholds can be re-applied in seconds. Coordinates follow protocols.schema conventions.
"""

from __future__ import annotations

import pyarrow as pa

LABEL_SCHEMA_VERSION = 1

# Every reason a crop can be invalid. A crop may carry several; each has a score in [0, 1] where higher
# means "more clearly this problem", and the reason is set when the score crosses its threshold.
REASONS = (
    "motion_blur",  # motion blur or defocus
    "eye_closed",  # blink or eye closed
    "spot_missing",  # no reflected spot
    "spot_occluded",  # spot partly hidden by eyelid, lashes or hair, or cut by the cornea's edge
    "overexposed",
    "underexposed",
    "no_face",
    "eye_out_of_frame",
    "phone_pose_unknown",
)

LABEL_SCHEMA = pa.schema(
    [
        # key (joins capture's CROP_SCHEMA)
        pa.field("take_id", pa.string(), nullable=False),
        pa.field("frame_index", pa.int32(), nullable=False),
        pa.field("eye", pa.string(), nullable=False),
        pa.field("crop_id", pa.string(), nullable=False),  # "<session_id>/<take_id>/<frame_index>/<eye>"
        # labels
        pa.field("session_id", pa.string(), nullable=False),
        pa.field("video_id", pa.string(), nullable=False),  # sha256 of the video file, first 16 hex digits
        pa.field("subject", pa.string(), nullable=False),
        pa.field("height_m", pa.float32(), nullable=False),
        pa.field("field", pa.string(), nullable=False),
        pa.field("highlight_width_m", pa.float32(), nullable=False),
        pa.field("highlight_height_m", pa.float32(), nullable=False),
        pa.field("highlight_area_m2", pa.float32(), nullable=False),
        pa.field("kind", pa.string(), nullable=False),  # position | pose
        pa.field("region_row", pa.int16(), nullable=False),
        pa.field("region_col", pa.int16(), nullable=False),
        pa.field("region_centre_x_m", pa.float32(), nullable=False),
        pa.field("region_centre_z_m", pa.float32(), nullable=False),
        pa.field("position", pa.string(), nullable=False),
        pa.field("position_x_m", pa.float32(), nullable=False),
        pa.field("position_z_m", pa.float32(), nullable=False),  # distance from the highlight plane
        pa.field("yaw_deg", pa.float32(), nullable=False),
        pa.field("pitch_deg", pa.float32(), nullable=False),
        pa.field("roll_deg", pa.float32(), nullable=False),
        pa.field("time_s", pa.float64(), nullable=False),
        pa.field(
            "split_role", pa.string(), nullable=False
        ),  # train (t1..) | test (centre): the paper's split
        # validity
        pa.field("valid", pa.bool_(), nullable=False),
        pa.field("reasons", pa.list_(pa.string()), nullable=False),  # empty when valid
        *[pa.field(f"score_{r}", pa.float32(), nullable=False) for r in REASONS],
        pa.field("thresholds_sha256", pa.string(), nullable=False),  # which thresholds made this decision
    ]
)
