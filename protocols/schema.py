"""The capture protocol as typed, frozen records, validated on load.

Conventions (written down once, used everywhere):

* Units: metres and degrees; names carry them (``side_m``, ``yaw_deg``).
* World frame O_w of a field: origin on the floor at the foot of the highlight wall, directly below the
  centre of the bright rectangle L. ``x`` runs along the wall to the right of a person facing it, ``y`` up,
  ``z`` from the wall into the room (right-handed). L lies in the plane ``z = 0`` with normal ``+z``.
* Floor grid: ``rows x cols`` square regions. Row 1 is nearest the wall (the paper's distance index ``i``),
  column 1 is at the smallest ``x``. Regions are 1-based as in the paper: ``R(4, 4)``.
* Head pose: ``R_head = R_y(facing) @ R_y(yaw) @ R_x(pitch) @ R_z(roll)``. ``facing`` is where the zero
  pose looks, set by the protocol's ``poses.zero_faces``: ``wall`` looks along ``-z`` (facing 0), and
  ``highlight`` turns the body about the vertical to face the bright rectangle's centre (facing
  ``atan2(x, z)`` at floor position ``(x, z)``; see :meth:`Protocol.facing_yaw_deg`). Pitch stays
  level with the floor either way. Positive yaw turns the face to the subject's left (towards ``-x``),
  positive pitch looks up. Labels carry yaw and pitch as planned, relative to the zero pose.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

POSITION_CENTRE = "centre"


class ProtocolError(ValueError):
    """A protocol file is malformed; the message names the file, the field and the bad value."""

    def __init__(self, source: str, field_path: str, problem: str):
        self.source = source
        self.field_path = field_path
        self.problem = problem
        super().__init__(f"{source}: field '{field_path}': {problem}")


@dataclass(frozen=True)
class Highlight:
    """The bright rectangle L on the wall (a window or a projected screen)."""

    kind: str
    width_m: float
    height_m: float
    centre_height_m: float

    @property
    def area_m2(self) -> float:
        return self.width_m * self.height_m

    def corners_world_m(self) -> list[tuple[float, float, float]]:
        """Corners in O_w, counter-clockwise seen from the room: bottom-left, bottom-right, top-right, top-left."""
        hw, hh, cy = self.width_m / 2, self.height_m / 2, self.centre_height_m
        return [(-hw, cy - hh, 0.0), (hw, cy - hh, 0.0), (hw, cy + hh, 0.0), (-hw, cy + hh, 0.0)]


@dataclass(frozen=True)
class AprilTagSpec:
    """The AprilTag shown on the screen for the phone-pose photo: its family, id, printed size and centre."""

    family: str
    tag_id: int
    size_m: float
    centre_world_m: tuple[float, float, float]


@dataclass(frozen=True)
class FieldSpec:
    """One experimental field S_k: its highlight, its floor grid, and the regions that cannot be told apart."""

    name: str
    highlight: Highlight
    region_side_m: float
    grid_near_m: float
    apriltag: AprilTagSpec
    indistinguishable_rows: tuple[int, ...] = ()

    def region_centre_m(self, row: int, col: int, grid: GridSpec) -> tuple[float, float]:
        """(x, z) of the centre of region R(row, col) on the floor, in metres."""
        grid.check_region(row, col)
        x0 = -grid.cols * self.region_side_m / 2
        x = x0 + (col - 0.5) * self.region_side_m
        z = self.grid_near_m + (row - 0.5) * self.region_side_m
        return (x, z)

    def position_m(
        self, row: int, col: int, position: str, grid: GridSpec, positions: PositionSpec
    ) -> tuple[float, float]:
        """(x, z) of a named standing position inside region R(row, col)."""
        cx, cz = self.region_centre_m(row, col, grid)
        fx, fz = positions.offset(position)
        return (cx + fx * self.region_side_m, cz + fz * self.region_side_m)


@dataclass(frozen=True)
class GridSpec:
    rows: int
    cols: int

    def check_region(self, row: int, col: int) -> None:
        if not (1 <= row <= self.rows and 1 <= col <= self.cols):
            raise ValueError(f"region R({row}, {col}) is outside the {self.rows}x{self.cols} grid")

    def regions(self) -> list[tuple[int, int]]:
        return [(r, c) for r in range(1, self.rows + 1) for c in range(1, self.cols + 1)]


ZERO_FACES = ("highlight", "wall")  # what a subject at zero head pose faces (poses.zero_faces)


@dataclass(frozen=True)
class PoseSpec:
    yaw_deg: tuple[float, ...]
    pitch_deg: tuple[float, ...]
    roll_deg: float = 0.0
    zero_faces: str = "wall"

    def all_poses(self) -> list[tuple[float, float]]:
        """Every (yaw, pitch) pair, yaw-major."""
        return [(y, p) for y in self.yaw_deg for p in self.pitch_deg]


@dataclass(frozen=True)
class PositionSpec:
    """Named standing positions inside a region, as offsets from its centre in units of the region side."""

    training: Mapping[str, tuple[float, float]]

    def names(self) -> list[str]:
        return [*self.training.keys(), POSITION_CENTRE]

    def offset(self, name: str) -> tuple[float, float]:
        if name == POSITION_CENTRE:
            return (0.0, 0.0)
        if name not in self.training:
            raise ValueError(f"unknown position {name!r}; expected one of {self.names()}")
        return self.training[name]

    @staticmethod
    def split_role(name: str) -> str:
        """'test' for the region centre, 'train' for the training positions (the paper's split)."""
        return "test" if name == POSITION_CENTRE else "train"


@dataclass(frozen=True)
class TakeSpec:
    """What every selfie video must be."""

    min_duration_s: float
    fps: float
    width: int
    height: int
    fps_tolerance: float = 0.5
    # Portrait videos are accepted: the size check compares the unordered pair (width, height).


@dataclass(frozen=True)
class RunSpec:
    """Which takes a subject records: position runs at one pose, pose runs at one region."""

    position_pose_deg: tuple[float, float]
    pose_region: tuple[int, int]
    pose_positions: tuple[str, ...]


@dataclass(frozen=True)
class Protocol:
    """A versioned capture protocol. Load with :func:`protocols.load_protocol`."""

    name: str
    version: int
    description: str
    fields: Mapping[str, FieldSpec]
    grid: GridSpec
    poses: PoseSpec
    positions: PositionSpec
    take: TakeSpec
    runs: RunSpec
    validity: Mapping[str, float]
    phone_pose: Mapping[str, float]
    source: str = ""
    sha256: str = ""
    subject_heights_m: tuple[float, float] = (1.50, 1.95)
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def ref(self) -> str:
        return f"{self.name}@v{self.version}"

    def field_spec(self, name: str) -> FieldSpec:
        if name not in self.fields:
            raise KeyError(f"protocol {self.ref} has no field {name!r}; fields are {sorted(self.fields)}")
        return self.fields[name]

    def facing_yaw_deg(self, x_m: float, z_m: float) -> float:
        """Yaw of the zero head pose at floor position (x, z), about world y: 0 where the zero pose faces
        the wall, else the turn that faces the highlight's centre (x = 0 on the wall)."""
        if self.poses.zero_faces == "wall":
            return 0.0
        # forward R_y(b) (0, 0, -1) = (-sin b, 0, -cos b) points from (x, z) to (0, 0)
        return math.degrees(math.atan2(x_m, z_m))


def pose_orientation_angle_deg(yaw_deg: float, pitch_deg: float) -> float:
    """Angle between the face's forward vector and the highlight normal (the paper's orientation angle)."""
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    # forward = R_y(yaw) R_x(pitch) (0, 0, -1); its angle to -z is acos(cos(yaw) cos(pitch)).
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(y) * math.cos(p)))))
