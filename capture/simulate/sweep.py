"""Spot size over a field's floor grid and over the head poses (the paper's Eq. 5 and Fig. 11).

For every region centre at the position-run pose (``kind = grid``) and for every pose at the pose-run
region (``kind = pose``), both eyes of a subject of mid height are traced with :func:`measure_spot`;
the row holds the mean over the eyes. ``spot_fraction`` is the paper's ratio p = Omega_L / Omega_C, taken
as the bright-pattern area over the whole visible cornea in the camera's image.
"""

from __future__ import annotations

import io
import logging
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from capture.simulate.cornea import measure_spot
from capture.simulate.geometry import (
    EYES,
    GeometryError,
    SubjectPose,
    build_eye_scene,
    eye_positions_world,
    gaze_rotation,
    selfie_phone_pose,
)
from protocols import Protocol, pose_orientation_angle_deg, write_bytes_atomic, write_text_atomic

log = logging.getLogger(__name__)

# A spot smaller than this (about 4 pixels of a 128 px, 14 mm crop) counts as not visible.
VISIBLE_MIN_MM2 = 0.05
GAZES = ("head", "camera")


class SweepError(ValueError):
    """A sweep table on disk is not what :func:`write_sweep` writes; the message names the file."""


SWEEP_COLUMNS = {
    "kind": "str",
    "region_row": "int64",
    "region_col": "int64",
    "x_m": "float64",
    "z_m": "float64",
    "yaw_deg": "float64",
    "pitch_deg": "float64",
    "orientation_deg": "float64",
    "spot_area_mm2": "float64",
    "spot_fraction": "float64",
    "phone_hole_fraction": "float64",
    "visible": "bool",
    "spot_area_left_mm2": "float64",
    "spot_area_right_mm2": "float64",
    "unoccluded_area_mm2": "float64",
    "cornea_area_mm2": "float64",
}


def _measure_pose(
    pose: SubjectPose, highlight: np.ndarray, gaze: str, size_px: int, supersample: int
) -> dict[str, float]:
    # As in a take: the phone on the line from the eyes to the highlight's centre, aimed at it.
    phone = selfie_phone_pose(pose, target_world_m=highlight.mean(axis=0))
    head_R = pose.head_R_world()
    centres = eye_positions_world(pose)
    per_eye = {}
    for side in EYES:
        if gaze == "head":
            eye_R = head_R  # primary position: the optical axis is the head's forward
        else:
            eye_R = gaze_rotation(head_R, centres[side], phone.front_camera_world_m())
        scene = build_eye_scene(pose, phone, highlight, side, eye_R)
        per_eye[side] = measure_spot(scene, size_px=size_px, supersample=supersample)
    spot = float(np.mean([m.spot_area_mm2 for m in per_eye.values()]))
    hole = float(np.mean([m.hole_area_mm2 for m in per_eye.values()]))
    cornea = float(np.mean([m.cornea_area_mm2 for m in per_eye.values()]))
    return {
        "spot_area_mm2": spot,
        "spot_fraction": spot / cornea if cornea > 0 else 0.0,
        "phone_hole_fraction": hole / (spot + hole) if spot + hole > 0 else 0.0,
        "visible": spot >= VISIBLE_MIN_MM2,
        "spot_area_left_mm2": per_eye["left"].spot_area_mm2,
        "spot_area_right_mm2": per_eye["right"].spot_area_mm2,
        "unoccluded_area_mm2": spot + hole,
        "cornea_area_mm2": cornea,
    }


def spot_sweep(
    protocol: Protocol,
    field_name: str,
    *,
    size_px: int = 128,
    supersample: int = 2,
    gaze: str = "head",
    height_m: float | None = None,
    progress: bool = False,
) -> pd.DataFrame:
    """Spot area and fraction for every region centre (``kind = grid``) and every pose (``kind = pose``).

    ``gaze = "head"`` keeps the eyes in their primary position (optical axis along the head's forward, the
    paper's model where the corneal apex normal follows the pose); ``"camera"`` makes both eyes fixate the
    front camera, which cancels most of the pose's effect (see docs/simulator-physics.md). ``height_m``
    defaults to the mean of ``protocol.subject_heights_m``. Columns: :data:`SWEEP_COLUMNS`.
    """
    if gaze not in GAZES:
        raise GeometryError(f"gaze must be one of {GAZES}, got {gaze!r}")
    spec = protocol.field_spec(field_name)
    highlight = np.asarray(spec.highlight.corners_world_m(), dtype=np.float64)
    height = float(np.mean(protocol.subject_heights_m)) if height_m is None else height_m
    jobs: list[tuple[str, int, int, float, float]] = []
    yaw0, pitch0 = protocol.runs.position_pose_deg
    for row, col in protocol.grid.regions():
        jobs.append(("grid", row, col, float(yaw0), float(pitch0)))
    pose_row, pose_col = protocol.runs.pose_region
    for yaw, pitch in protocol.poses.all_poses():
        jobs.append(("pose", pose_row, pose_col, float(yaw), float(pitch)))
    iterator = jobs
    if progress:
        from tqdm import tqdm

        iterator = tqdm(jobs, desc=f"sweep {protocol.ref} {field_name}", unit="pose")
    rows = []
    for kind, row, col, yaw, pitch in iterator:
        x_m, z_m = spec.region_centre_m(row, col, protocol.grid)
        facing = protocol.facing_yaw_deg(x_m, z_m)
        pose = SubjectPose(x_m, z_m, height, yaw, pitch, protocol.poses.roll_deg, facing)
        rows.append(
            {
                "kind": kind,
                "region_row": row,
                "region_col": col,
                "x_m": x_m,
                "z_m": z_m,
                "yaw_deg": yaw,
                "pitch_deg": pitch,
                "orientation_deg": pose_orientation_angle_deg(yaw, pitch),
                **_measure_pose(pose, highlight, gaze, size_px, supersample),
            }
        )
    log.info("swept %s %s: %d poses", protocol.ref, field_name, len(rows))
    return pd.DataFrame(rows, columns=list(SWEEP_COLUMNS)).astype(SWEEP_COLUMNS)


def read_sweep(path: Path) -> pd.DataFrame:
    """Read a ``sweep.csv`` written by :func:`write_sweep` with its column types."""
    df = pd.read_csv(path)
    missing = sorted(set(SWEEP_COLUMNS) - set(df.columns))
    if missing:
        raise SweepError(f"{path}: not a sweep table, missing columns {missing}")
    return df[list(SWEEP_COLUMNS)].astype(SWEEP_COLUMNS)


def _png_bytes(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def plot_grid(df: pd.DataFrame, title: str) -> bytes:
    """Heatmaps (rows x cols) of spot area and spot fraction, row 1 (nearest the highlight) on top."""
    grid = df[df["kind"] == "grid"]
    area = grid.pivot(index="region_row", columns="region_col", values="spot_area_mm2")
    frac = grid.pivot(index="region_row", columns="region_col", values="spot_fraction")
    fig = Figure(figsize=(11, 4.8))
    for ax, table, label, fmt in (
        (fig.add_subplot(1, 2, 1), area, "spot area (mm$^2$)", "{:.2f}"),
        (fig.add_subplot(1, 2, 2), frac, "spot fraction p (Eq. 5)", "{:.3f}"),
    ):
        values = table.to_numpy()
        positive = values[np.isfinite(values) & (values > 0)]
        # Area falls about as distance^-2, so a log scale keeps the far rows readable.
        norm = LogNorm(vmin=positive.min(), vmax=positive.max()) if positive.size else None
        im = ax.imshow(values, cmap="magma", origin="upper", norm=norm)
        ax.set_xticks(range(len(table.columns)), [str(c) for c in table.columns])
        ax.set_yticks(range(len(table.index)), [str(r) for r in table.index])
        ax.set_xlabel("column (x)")
        ax.set_ylabel("row (distance from the highlight)")
        ax.set_title(label)
        bright = np.nanquantile(values, 0.8) if np.isfinite(values).any() else 1.0
        for (i, j), v in np.ndenumerate(values):
            colour = "black" if v > bright else "white"
            ax.text(j, i, fmt.format(v), ha="center", va="center", fontsize=6.5, color=colour)
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle(title)
    return _png_bytes(fig)


def plot_pose(df: pd.DataFrame, title: str) -> bytes:
    """Spot area against yaw, one line per pitch, at the pose-run region."""
    poses = df[df["kind"] == "pose"]
    fig = Figure(figsize=(6.5, 4.2))
    ax = fig.add_subplot(1, 1, 1)
    for i, (pitch, part) in enumerate(poses.groupby("pitch_deg")):
        part = part.sort_values("yaw_deg")
        colour = f"C{i}"
        ax.plot(
            part["yaw_deg"], part["spot_area_mm2"], marker="o", color=colour, label=f"pitch {pitch:+.0f}°"
        )
        ax.plot(part["yaw_deg"], part["unoccluded_area_mm2"], ls="--", color=colour, alpha=0.6)
    ax.plot([], [], ls="--", color="grey", label="without the phone's hole")
    ax.set_xlabel("yaw (deg)")
    ax.set_ylabel("spot area (mm$^2$)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.0, 0.5))
    ax.set_title(title)
    return _png_bytes(fig)


def write_sweep(
    protocol: Protocol,
    field_name: str,
    out_dir: Path,
    *,
    size_px: int = 128,
    supersample: int = 2,
    gaze: str = "head",
    progress: bool = False,
) -> dict[str, Path]:
    """Run :func:`spot_sweep` and write ``sweep.csv``, ``sweep-grid.png`` and ``sweep-pose.png`` atomically.

    Returns ``{"csv": ..., "grid_png": ..., "pose_png": ...}``.
    """
    out_dir = Path(out_dir)
    df = spot_sweep(
        protocol, field_name, size_px=size_px, supersample=supersample, gaze=gaze, progress=progress
    )
    paths = {
        "csv": out_dir / "sweep.csv",
        "grid_png": out_dir / "sweep-grid.png",
        "pose_png": out_dir / "sweep-pose.png",
    }
    yaw0, pitch0 = protocol.runs.position_pose_deg
    row, col = protocol.runs.pose_region
    write_text_atomic(paths["csv"], df.to_csv(index=False))
    write_bytes_atomic(
        paths["grid_png"],
        plot_grid(df, f"{protocol.ref} {field_name}: pose ({yaw0:g}, {pitch0:g}), gaze {gaze}"),
    )
    write_bytes_atomic(
        paths["pose_png"], plot_pose(df, f"{protocol.ref} {field_name}: region R({row}, {col}), gaze {gaze}")
    )
    return paths
