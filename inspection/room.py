"""The room in 3D, in metres, in a field's world frame (protocols.schema conventions).

Entities (under ``room/``): ``wall`` and ``floor`` outlines, ``highlight`` (the bright rectangle L, filled),
``apriltag``, ``regions`` (the floor grid, coloured by a value in 0..1 when one is given), ``subjects/<id>``
(head points at standing height, with a line down to the floor), ``phones/<take_id>`` (the phone's rear
camera from the AprilTag photo, as a transform plus a pinhole frustum) and ``phone_centres`` (their
positions, labelled with the take id).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import rerun as rr

from protocols import FieldSpec, Protocol

ROOM = "room"
WALL_HEIGHT_M = 2.6
# The AprilTag photo's intrinsics are not part of the ingest record, so frusta are drawn with a typical
# phone rear camera (4:3, ~66 degrees across); only their orientation and apex are measured.
NOMINAL_REAR_CAMERA = (4032, 3024, 3100.0)
FRUSTUM_DEPTH_M = 0.15
NO_VALUE_RGBA = (150, 150, 150, 60)


@dataclass(frozen=True)
class PhonePose:
    """World-from-rear-camera pose of the phone for one take: R (3x3, camera x right, y down, z forward)."""

    take_id: str
    R_world: np.ndarray
    C_world_m: np.ndarray

    def __post_init__(self) -> None:
        r = np.asarray(self.R_world, dtype=np.float64).reshape(3, 3)
        c = np.asarray(self.C_world_m, dtype=np.float64).reshape(3)
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-3):
            raise ValueError(f"take {self.take_id}: phone_R_world is not a rotation matrix: {r.tolist()}")
        object.__setattr__(self, "R_world", r)
        object.__setattr__(self, "C_world_m", c)


@dataclass(frozen=True)
class Standing:
    """Where a subject stood for a take: floor position and standing height, metres."""

    subject: str
    take_id: str
    x_m: float
    z_m: float
    height_m: float


def head_forward(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """Unit forward vector of a head pose: R_y(yaw) R_x(pitch) (0, 0, -1), shape (3,)."""
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    return np.array([-math.sin(y) * math.cos(p), math.sin(p), -math.cos(y) * math.cos(p)])


def share_rgba(value: float | None) -> tuple[int, int, int, int]:
    """Red (0) through yellow to green (1); grey for no value."""
    if value is None or not math.isfinite(value):
        return NO_VALUE_RGBA
    v = min(1.0, max(0.0, float(value)))
    r = 220 if v < 0.5 else int(220 * (1 - v) * 2)
    g = int(200 * v * 2) if v < 0.5 else 200
    return (r, g, 40, 200)


def grid_extent_m(fld: FieldSpec, protocol: Protocol) -> tuple[float, float, float, float]:
    """(x_min, x_max, z_min, z_max) of the floor grid."""
    half = protocol.grid.cols * fld.region_side_m / 2
    z0 = fld.grid_near_m
    return (-half, half, z0, z0 + protocol.grid.rows * fld.region_side_m)


def log_room(
    rec: rr.RecordingStream,
    protocol: Protocol,
    field: str,
    *,
    region_values: Mapping[tuple[int, int], float] | None = None,
    region_labels: Mapping[tuple[int, int], str] | None = None,
    root: str = ROOM,
) -> None:
    """Log the static room of ``field``: wall, highlight, AprilTag and the coloured floor regions."""
    fld = protocol.field_spec(field)
    rec.log(root, rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
    x0, x1, z0, z1 = grid_extent_m(fld, protocol)
    wall_half = max(abs(x0), fld.highlight.width_m / 2) + 0.5
    wall = [
        [-wall_half, 0, 0],
        [wall_half, 0, 0],
        [wall_half, WALL_HEIGHT_M, 0],
        [-wall_half, WALL_HEIGHT_M, 0],
        [-wall_half, 0, 0],
    ]
    rec.log(f"{root}/wall", rr.LineStrips3D([wall], colors=[(120, 120, 120)], radii=0.004), static=True)
    floor = [[x0, 0, z0], [x1, 0, z0], [x1, 0, z1], [x0, 0, z1], [x0, 0, z0]]
    rec.log(f"{root}/floor", rr.LineStrips3D([floor], colors=[(90, 90, 90)], radii=0.004), static=True)

    corners = np.array(fld.highlight.corners_world_m(), dtype=np.float32)
    rec.log(
        f"{root}/highlight",
        rr.Mesh3D(
            vertex_positions=corners,
            triangle_indices=[[0, 1, 2], [0, 2, 3]],
            vertex_colors=[(255, 250, 220)] * 4,
        ),
        rr.LineStrips3D([np.vstack([corners, corners[:1]])], colors=[(255, 200, 0)], radii=0.008),
        static=True,
    )
    tag = fld.apriltag
    h = tag.size_m / 2
    cx, cy, cz = tag.centre_world_m
    tag_strip = [[cx - h, cy - h, cz], [cx + h, cy - h, cz], [cx + h, cy + h, cz], [cx - h, cy + h, cz]]
    rec.log(
        f"{root}/apriltag",
        rr.LineStrips3D([[*tag_strip, tag_strip[0]]], colors=[(20, 20, 20)], radii=0.006),
        static=True,
    )

    regions = protocol.grid.regions()
    side = fld.region_side_m
    centres, colours, labels = [], [], []
    for row, col in regions:
        x, z = fld.region_centre_m(row, col, protocol.grid)
        centres.append((x, 0.0, z))
        value = None if region_values is None else region_values.get((row, col))
        colours.append(share_rgba(value))
        extra = (region_labels or {}).get((row, col))
        if extra is None and value is not None:
            extra = f"{value:.0%}"
        labels.append(f"R({row},{col})" + (f" {extra}" if extra else ""))
    rec.log(
        f"{root}/regions",
        rr.Boxes3D(
            centers=centres,
            half_sizes=[(side * 0.47, 0.002, side * 0.47)] * len(regions),
            colors=colours,
            fill_mode="solid",
            labels=labels,
            show_labels=region_values is not None,
        ),
        static=True,
    )


def log_subjects(rec: rr.RecordingStream, standings: Sequence[Standing], *, root: str = ROOM) -> None:
    """Each subject's standing positions: a head point at their height and a line down to the floor."""
    by_subject: dict[str, dict[tuple[float, float], Standing]] = {}
    for s in standings:
        by_subject.setdefault(s.subject, {})[(round(s.x_m, 3), round(s.z_m, 3))] = s
    for subject, spots in sorted(by_subject.items()):
        pts = [(s.x_m, s.height_m, s.z_m) for s in spots.values()]
        rec.log(
            f"{root}/subjects/{subject}",
            rr.Points3D(
                pts,
                radii=0.05,
                colors=[(60, 120, 230)],
                labels=[f"{subject} {s.height_m:.2f} m" for s in spots.values()],
                show_labels=False,
            ),
            rr.LineStrips3D(
                [[(s.x_m, 0.0, s.z_m), (s.x_m, s.height_m, s.z_m)] for s in spots.values()],
                colors=[(60, 120, 230)],
                radii=0.01,
            ),
            static=True,
        )


def log_phone_poses(rec: rr.RecordingStream, poses: Sequence[PhonePose], *, root: str = ROOM) -> None:
    """The phone's rear camera for each take as a frustum (OpenCV camera axes, x right, y down, z forward)."""
    if not poses:
        return
    w, hgt, f = NOMINAL_REAR_CAMERA
    for pose in poses:
        path = f"{root}/phones/{rr.escape_entity_path_part(pose.take_id)}"
        rec.log(path, rr.Transform3D(translation=pose.C_world_m, mat3x3=pose.R_world), static=True)
        rec.log(
            path,
            rr.Pinhole(
                focal_length=f,
                width=w,
                height=hgt,
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=FRUSTUM_DEPTH_M,
                color=(230, 90, 30),
            ),
            static=True,
        )
    rec.log(
        f"{root}/phone_centres",
        rr.Points3D(
            [p.C_world_m for p in poses],
            radii=0.02,
            colors=[(230, 90, 30)],
            labels=[p.take_id for p in poses],
            show_labels=False,
        ),
        static=True,
    )
