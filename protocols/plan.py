"""Capture plans: the list of takes a subject records, as records, CSV and a printable HTML checklist."""

from __future__ import annotations

import csv
import html
import io
import re
from dataclasses import asdict, dataclass
from pathlib import Path

from protocols.schema import Protocol

TAKE_KINDS = ("position", "pose")
_TAKE_ID = re.compile(
    r"^(?P<field>[A-Za-z0-9]+)-r(?P<row>\d+)c(?P<col>\d+)-(?P<position>[a-z0-9]+)-y(?P<yaw>[+-]\d+)-p(?P<pitch>[+-]\d+)$"
)


@dataclass(frozen=True)
class PlannedTake:
    """One take of a capture plan; its id encodes field, region, position and pose."""

    take_id: str
    kind: str
    field: str
    region_row: int
    region_col: int
    position: str
    yaw_deg: float
    pitch_deg: float
    video_file: str
    apriltag_file: str

    def __post_init__(self) -> None:
        if self.kind not in TAKE_KINDS:
            raise ValueError(f"take {self.take_id}: kind must be one of {TAKE_KINDS}, found {self.kind!r}")
        if self.take_id != make_take_id(
            self.field, self.region_row, self.region_col, self.position, self.yaw_deg, self.pitch_deg
        ):
            raise ValueError(f"take id {self.take_id!r} does not match its own fields")


def make_take_id(field: str, row: int, col: int, position: str, yaw_deg: float, pitch_deg: float) -> str:
    """e.g. ``S2-r4c4-t1-y+15-p+00``: stable, sortable, readable on a clipboard."""
    return f"{field}-r{row}c{col}-{position}-y{int(round(yaw_deg)):+03d}-p{int(round(pitch_deg)):+03d}"


def parse_take_id(take_id: str) -> dict[str, str | int | float]:
    """Inverse of :func:`make_take_id`; raises ValueError on anything else."""
    m = _TAKE_ID.match(take_id)
    if not m:
        raise ValueError(f"{take_id!r} is not a take id like 'S2-r4c4-t1-y+15-p+00'")
    return {
        "field": m["field"],
        "region_row": int(m["row"]),
        "region_col": int(m["col"]),
        "position": m["position"],
        "yaw_deg": float(m["yaw"]),
        "pitch_deg": float(m["pitch"]),
    }


def plan_takes(protocol: Protocol, field: str | None = None) -> list[PlannedTake]:
    """Every take one subject records in ``field`` (or in every field), in capture order.

    Position runs: every region, every position, at the protocol's position pose. Pose runs: every other
    pose at the pose region (its zero-pose takes are already in the position run).
    """
    fields = [field] if field else list(protocol.fields)
    takes: list[PlannedTake] = []
    for fname in fields:
        protocol.field_spec(fname)
        yaw0, pitch0 = protocol.runs.position_pose_deg
        for row, col in protocol.grid.regions():
            for pos in protocol.positions.names():
                takes.append(_take(fname, "position", row, col, pos, yaw0, pitch0))
        prow, pcol = protocol.runs.pose_region
        for yaw, pitch in protocol.poses.all_poses():
            if (yaw, pitch) == (yaw0, pitch0):
                continue
            for pos in protocol.runs.pose_positions:
                takes.append(_take(fname, "pose", prow, pcol, pos, yaw, pitch))
    return takes


def _take(field: str, kind: str, row: int, col: int, pos: str, yaw: float, pitch: float) -> PlannedTake:
    tid = make_take_id(field, row, col, pos, yaw, pitch)
    return PlannedTake(
        tid,
        kind,
        field,
        row,
        col,
        pos,
        float(yaw),
        float(pitch),
        video_file=f"videos/{tid}.mp4",
        apriltag_file=f"apriltag/{tid}.jpg",
    )


PLAN_COLUMNS = [f for f in PlannedTake.__dataclass_fields__]


def plan_to_csv(takes: list[PlannedTake]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=PLAN_COLUMNS, lineterminator="\n")
    w.writeheader()
    for t in takes:
        w.writerow(asdict(t))
    return buf.getvalue()


def plan_to_html(protocol: Protocol, subject: str, takes: list[PlannedTake]) -> str:
    """A printable checklist: one row per take with a box to tick, grouped by field."""
    rows = []
    current = None
    for i, t in enumerate(takes, 1):
        if t.field != current:
            current = t.field
            f = protocol.field_spec(t.field)
            rows.append(
                f"<tr class='field'><th colspan='8'>Field {html.escape(t.field)}: highlight "
                f"{f.highlight.width_m * 100:.0f} x {f.highlight.height_m * 100:.0f} cm, regions of "
                f"{f.region_side_m * 100:.0f} cm</th></tr>"
            )
        rows.append(
            f"<tr><td>{i}</td><td class='box'>&#9744;</td><td><code>{html.escape(t.take_id)}</code></td>"
            f"<td>{t.kind}</td><td>R({t.region_row}, {t.region_col})</td><td>{html.escape(t.position)}</td>"
            f"<td>{t.yaw_deg:+.0f}&deg; / {t.pitch_deg:+.0f}&deg;</td><td><code>{html.escape(t.video_file)}</code></td></tr>"
        )
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>Capture plan {html.escape(subject)}</title>
<style>body{{font-family:sans-serif;font-size:11pt}} table{{border-collapse:collapse;width:100%}}
td,th{{border:1px solid #999;padding:2px 6px}} tr.field th{{background:#eee;text-align:left}}
td.box{{font-size:14pt;text-align:center}} @media print{{tr{{page-break-inside:avoid}}}}</style></head><body>
<h1>Capture plan for subject {html.escape(subject)}</h1>
<p>Protocol <b>{html.escape(protocol.ref)}</b>: {len(takes)} takes; each selfie video at least
{protocol.take.min_duration_s:g} s at {protocol.take.fps:g} fps, {protocol.take.width}x{protocol.take.height};
then the AprilTag photo with the rear camera, phone held still. Tick each take when both files are saved.</p>
<p>Before the first take: check whether the phone saves selfies mirrored (iPhone: Settings &gt; Camera &gt;
Mirror Front Camera; some Android phones: "save selfies as previewed"). Turn it off, or write
<code>selfies_mirrored: true</code> under <code>phone:</code> in the session's <code>session.yaml</code>:
a mirrored selfie otherwise swaps the subject's eyes and mirrors the reflection.</p>
<table><tr><th>#</th><th>done</th><th>take id</th><th>run</th><th>region</th><th>position</th><th>yaw / pitch</th><th>video file</th></tr>
{"".join(rows)}</table></body></html>
"""


def write_plan(
    protocol: Protocol, subject: str, out_dir: Path, field: str | None = None
) -> tuple[Path, Path]:
    """Write ``plan-<subject>.csv`` and ``plan-<subject>.html`` atomically; returns their paths."""
    from protocols.atomic import write_text_atomic

    takes = plan_takes(protocol, field)
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / f"plan-{subject}.csv"
    html_path = out_dir / f"plan-{subject}.html"
    write_text_atomic(csv_path, plan_to_csv(takes))
    write_text_atomic(html_path, plan_to_html(protocol, subject, takes))
    return csv_path, html_path
