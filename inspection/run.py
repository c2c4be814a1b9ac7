"""A training run's predictions in the room: truth and every model's estimate, position and head pose.

Reads training's predictions table (``RUN/eval/predictions.parquet``: keys, ``truth_<target>`` and
``pred_<model>_<target>`` for position_x_m, position_z_m, height_m, yaw_deg, pitch_deg).

Entities: the room of the run's field under ``room/``; ``room/run/all/truth`` and
``room/run/all/<model>/est`` (every take's mean estimate, the paper's Est, with error lines);
on the ``take`` timeline (one step per take): ``room/run/take/truth`` (point and head-pose arrow),
``room/run/take/<model>/frames`` (each crop's prediction) and ``room/run/take/<model>/est``;
``run/errors/position_m/<model>`` (distance of Est to truth) and ``run/errors/pose_deg/<model>`` (angle
between the true and estimated facing directions) per take; ``run/summary``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import rerun as rr

from inspection.blueprint import run_blueprint
from inspection.recording import InspectionError, recording_file
from inspection.room import ROOM, head_forward, log_room
from inspection.session import RecordSummary
from protocols import Protocol, load_protocol, shipped_protocols

log = logging.getLogger(__name__)

TARGETS = ("position_x_m", "position_z_m", "height_m", "yaw_deg", "pitch_deg")
PREDICTIONS = ("eval/predictions.parquet", "predictions.parquet")
MODEL_COLOURS = [(230, 60, 60), (60, 120, 230), (200, 120, 20), (160, 60, 200), (20, 160, 160)]
TRUTH_COLOUR = (40, 190, 60)
ARROW_M = 0.35


def predictions_file(run_dir: Path) -> Path | None:
    """The predictions table of a run folder (or of its eval folder)."""
    for rel in PREDICTIONS:
        if (Path(run_dir) / rel).is_file():
            return Path(run_dir) / rel
    return None


def is_run_dir(path: Path) -> bool:
    return predictions_file(path) is not None


def read_run_predictions(path: Path) -> tuple[pa.Table, list[str]]:
    """The predictions table and its model names, read through training's public face when it has one."""
    try:
        from training import read_predictions
    except ImportError:  # training's public face is optional for looking at a finished run
        import pyarrow.parquet as pq

        table = pq.read_table(path)
    else:
        table = read_predictions(path)
    raw = (table.schema.metadata or {}).get(b"ciskit.predictions.models", b"")
    models = [m for m in raw.decode().split(",") if m]
    if not models:
        suffix = f"_{TARGETS[0]}"
        models = [
            c[5 : -len(suffix)] for c in table.column_names if c.startswith("pred_") and c.endswith(suffix)
        ]
    missing = [f"truth_{t}" for t in TARGETS if f"truth_{t}" not in table.column_names]
    missing += [f"pred_{m}_{t}" for m in models for t in TARGETS if f"pred_{m}_{t}" not in table.column_names]
    if not models or missing or "take_id" not in table.column_names:
        raise InspectionError(f"{path}: not a predictions table (models {models}, missing columns {missing})")
    return table, models


def _protocol_for(fields: Sequence[str], protocol: Protocol | str | None) -> Protocol:
    if isinstance(protocol, Protocol):
        return protocol
    candidates = [protocol] if protocol else list(shipped_protocols())
    for cand in candidates:
        p = load_protocol(cand)
        if all(f in p.fields for f in fields):
            return p
    raise InspectionError(f"no protocol among {candidates} has the field(s) {list(fields)}: pass --protocol")


def _xyz(cols: dict[str, np.ndarray], prefix: str) -> np.ndarray:
    return np.stack(
        [cols[f"{prefix}position_x_m"], cols[f"{prefix}height_m"], cols[f"{prefix}position_z_m"]], 1
    )


def _pose_vectors(
    yaw: np.ndarray, pitch: np.ndarray, proto: Protocol | None = None, at_xyz: np.ndarray | None = None
) -> np.ndarray:
    """Head-forward arrows; with ``proto`` and ``at_xyz`` (n, 3) in the world, turned by the protocol's
    zero-pose facing at each arrow's floor point (labels carry yaw relative to it)."""
    facing = np.zeros(len(yaw))
    if proto is not None and at_xyz is not None:
        facing = np.array([proto.facing_yaw_deg(float(x), float(z)) for x, z in at_xyz[:, [0, 2]]])
    return np.stack([head_forward(float(f + y), float(p)) for f, y, p in zip(facing, yaw, pitch)]) * ARROW_M


def record_run(
    run_dir: Path,
    out: Path,
    *,
    protocol: Protocol | str | None = None,
    max_takes: int | None = None,
    frames_per_take: int = 120,
) -> RecordSummary:
    """Write a recording of a run's predictions: truth and estimates in the room, per take and overall.

    Per take, at most ``frames_per_take`` crop predictions are drawn (evenly spaced), all are averaged.
    """
    path = predictions_file(run_dir)
    if path is None:
        raise InspectionError(f"{run_dir}: no {' or '.join(PREDICTIONS)}")
    table, models = read_run_predictions(path)
    if table.num_rows == 0:
        raise InspectionError(f"{path}: the predictions table is empty")
    fields = sorted(set(table.column("field").to_pylist())) if "field" in table.column_names else []
    proto = _protocol_for(fields, protocol)
    fld = fields[0] if fields else next(iter(proto.fields))
    if len(fields) > 1:
        log.warning("%s spans fields %s; the room shows %s only", path, fields, fld)
        table = table.filter(pc.equal(table.column("field"), fld))

    df = table.to_pandas()
    numeric = [f"truth_{t}" for t in TARGETS] + [f"pred_{m}_{t}" for m in models for t in TARGETS]
    per_take = df.groupby("take_id", sort=True)[numeric].mean()
    if max_takes is not None:
        per_take = per_take.iloc[:max_takes]
    take_ids = list(per_take.index)
    est = {c: per_take[c].to_numpy(np.float64) for c in numeric}
    truth = _xyz(est, "truth_")
    colours = {m: MODEL_COLOURS[i % len(MODEL_COLOURS)] for i, m in enumerate(models)}

    summary = [
        f"## Run {Path(run_dir).name}",
        f"- predictions: {path}",
        f"- field {fld}, {len(take_ids)} takes",
        "",
        "| model | mean position error (m) | mean facing-direction error (deg) |",
        "|---|---|---|",
    ]
    with recording_file(out, f"run {Path(run_dir).name}", run_blueprint(proto, fld)) as rec:
        log_room(rec, proto, fld)
        rec.log(
            f"{ROOM}/run/all/truth",
            rr.Points3D(truth, radii=0.03, colors=[TRUTH_COLOUR], labels=take_ids, show_labels=False),
            static=True,
        )
        frames_idx = rr.TimeColumn("take", sequence=np.arange(len(take_ids)))
        for m in models:
            pred = _xyz(est, f"pred_{m}_")
            rec.log(
                f"{ROOM}/run/all/{m}/est",
                rr.Points3D(pred, radii=0.025, colors=[colours[m]], labels=take_ids, show_labels=False),
                rr.LineStrips3D(np.stack([truth, pred], axis=1), colors=[colours[m]], radii=0.004),
                static=True,
            )
            pos_err = np.linalg.norm(pred - truth, axis=1)
            # Pose error: the angle between the true and the estimated head directions, both relative to
            # the zero pose (labels and estimates are).
            f_true = _pose_vectors(est["truth_yaw_deg"], est["truth_pitch_deg"]) / ARROW_M
            f_pred = _pose_vectors(est[f"pred_{m}_yaw_deg"], est[f"pred_{m}_pitch_deg"]) / ARROW_M
            pose_err = np.degrees(np.arccos(np.clip(np.sum(f_true * f_pred, axis=1), -1.0, 1.0)))
            for name, values in (("position_m", pos_err), ("pose_deg", pose_err)):
                rec.log(f"run/errors/{name}/{m}", rr.SeriesLines(colors=[colours[m]], names=[m]), static=True)
                rec.send_columns(
                    f"run/errors/{name}/{m}", indexes=[frames_idx], columns=rr.Scalars.columns(scalars=values)
                )
            summary.append(f"| {m} | {pos_err.mean():.3f} | {pose_err.mean():.2f} |")
        grouped = df.groupby("take_id", sort=True)
        for i, tid in enumerate(take_ids):
            rec.set_time("take", sequence=i)
            rec.log(
                f"{ROOM}/run/take/truth",
                rr.Points3D(truth[i : i + 1], radii=0.05, colors=[TRUTH_COLOUR], labels=[tid]),
                rr.Arrows3D(
                    origins=truth[i : i + 1],
                    vectors=_pose_vectors(
                        est["truth_yaw_deg"][i : i + 1],
                        est["truth_pitch_deg"][i : i + 1],
                        proto,
                        truth[i : i + 1],
                    ),
                    colors=[TRUTH_COLOUR],
                ),
            )
            rows = grouped.get_group(tid)
            if len(rows) > frames_per_take:
                rows = rows.iloc[np.linspace(0, len(rows) - 1, frames_per_take).astype(int)]
            for m in models:
                cols = {c: rows[c].to_numpy(np.float64) for c in numeric if c.startswith(f"pred_{m}_")}
                rec.log(
                    f"{ROOM}/run/take/{m}/frames",
                    rr.Points3D(_xyz(cols, f"pred_{m}_"), radii=0.008, colors=[colours[m] + (110,)]),
                )
                pred = _xyz(est, f"pred_{m}_")[i : i + 1]
                rec.log(
                    f"{ROOM}/run/take/{m}/est",
                    rr.Points3D(pred, radii=0.04, colors=[colours[m]], labels=[m]),
                    rr.Arrows3D(
                        origins=pred,
                        vectors=_pose_vectors(
                            est[f"pred_{m}_yaw_deg"][i : i + 1],
                            est[f"pred_{m}_pitch_deg"][i : i + 1],
                            proto,
                            pred,
                        ),
                        colors=[colours[m]],
                    ),
                )
        rec.reset_time()
        rec.log("run/summary", rr.TextDocument("\n".join(summary), media_type="text/markdown"), static=True)
    return RecordSummary(Path(out), "run", tuple(take_ids), notes=(f"models {models}",))
