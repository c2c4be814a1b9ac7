"""protocols: the capture protocol as versioned files, capture plans, and shared conventions.

Public face: :func:`load_protocol`, :class:`Protocol` and its parts, :func:`plan_takes`, :func:`write_plan`,
take ids, and the atomic write helpers every stage uses.
"""

from protocols.atomic import atomic_path, write_bytes_atomic, write_text_atomic
from protocols.loader import load_protocol, parse_protocol, resolve_protocol_path, shipped_protocols
from protocols.plan import PlannedTake, make_take_id, parse_take_id, plan_takes, plan_to_csv, write_plan
from protocols.schema import (
    POSITION_CENTRE,
    AprilTagSpec,
    FieldSpec,
    GridSpec,
    Highlight,
    PoseSpec,
    PositionSpec,
    Protocol,
    ProtocolError,
    RunSpec,
    TakeSpec,
    pose_orientation_angle_deg,
)

__all__ = [
    "POSITION_CENTRE",
    "AprilTagSpec",
    "FieldSpec",
    "GridSpec",
    "Highlight",
    "PlannedTake",
    "PoseSpec",
    "PositionSpec",
    "Protocol",
    "ProtocolError",
    "RunSpec",
    "TakeSpec",
    "atomic_path",
    "load_protocol",
    "make_take_id",
    "parse_protocol",
    "parse_take_id",
    "plan_takes",
    "plan_to_csv",
    "pose_orientation_angle_deg",
    "resolve_protocol_path",
    "shipped_protocols",
    "write_bytes_atomic",
    "write_plan",
    "write_text_atomic",
]
