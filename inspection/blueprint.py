"""Default layouts: what the viewer shows when a recording opens, before anyone clicks.

Every blueprint turns automatic views off (a Pinhole per phone would otherwise add a 2D view each) and
collapses the side panels, so the views below fill the window.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun as rr
import rerun.blueprint as rrb

from inspection.room import ROOM, WALL_HEIGHT_M
from inspection.take import take_root
from protocols import Protocol

EYES = ("left", "right")


def room_view(
    protocol: Protocol, field: str, *, name: str = "Room (metres, world frame)", origin: str = ROOM
) -> rrb.View:
    """The room from behind the grid, above head height, looking at the highlight wall."""
    fld = protocol.field_spec(field)
    depth = fld.grid_near_m + protocol.grid.rows * fld.region_side_m
    width = protocol.grid.cols * fld.region_side_m
    return rrb.Spatial3DView(
        origin=origin,
        name=name,
        eye_controls=rrb.EyeControls3D(
            position=(0.35 * width, WALL_HEIGHT_M + 0.4 * depth, depth + 0.6 * max(width, depth)),
            look_target=(0.0, 0.8, 0.45 * depth),
            eye_up=(0.0, 1.0, 0.0),
        ),
        line_grid=rrb.LineGrid3D(visible=False),
    )


def _panels(timeline: str) -> list[rrb.BlueprintPart]:
    return [
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=timeline, state="collapsed"),
    ]


def take_views(take_id: str) -> rrb.Container:
    """The frame, both crops, the validity timeline and the reasons of one take."""
    base = take_root(take_id)
    return rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial2DView(origin=f"{base}/frame", name="Selfie frame"),
            rrb.Vertical(
                rrb.Spatial2DView(origin=f"{base}/eyes/left", name="Left eye crop"),
                rrb.Spatial2DView(origin=f"{base}/eyes/right", name="Right eye crop"),
            ),
            column_shares=[3, 1],
        ),
        rrb.Horizontal(
            rrb.TimeSeriesView(
                origin=f"{base}/validity",
                contents=[f"+ $origin/{eye}/valid" for eye in EYES],
                name="Valid (1) or not (0), per eye",
                axis_y=rrb.ScalarAxis(range=(-0.05, 1.05)),
                plot_legend=rrb.PlotLegend(corner="RightBottom", visible=True),
            ),
            rrb.TimeSeriesView(
                origin=f"{base}/validity",
                contents=["+ $origin/**", *[f"- $origin/{eye}/valid" for eye in EYES]],
                name="Reason scores (higher: more clearly the problem)",
                axis_y=rrb.ScalarAxis(range=(-0.05, 1.05)),
                plot_legend=rrb.PlotLegend(corner="LeftTop", visible=True),
            ),
            column_shares=[1, 2],
        ),
        rrb.Horizontal(
            rrb.TextLogView(origin=f"{base}/reasons", name="Why frames are invalid"),
            rrb.TextDocumentView(origin=f"{base}/info", name="Take"),
        ),
        row_shares=[5, 3, 2],
        name=take_id,
    )


def session_blueprint(protocol: Protocol, field: str, take_ids: Sequence[str]) -> rrb.Blueprint:
    """Room on the left; on the right the selected takes (a tab each), or the session card alone."""
    right: rrb.Container | rrb.View
    if not take_ids:
        right = rrb.TextDocumentView(origin="session", name="Session")
    elif len(take_ids) == 1:
        right = take_views(take_ids[0])
    else:
        right = rrb.Tabs(*[take_views(t) for t in take_ids])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                room_view(protocol, field),
                rrb.TextDocumentView(origin="session", name="Session"),
                row_shares=[3, 1],
            ),
            right,
            column_shares=[2, 3],
        ),
        *_panels("frame"),
        auto_views=False,
    )


def dataset_blueprint(protocol: Protocol | None, fields: Sequence[str]) -> rrb.Blueprint:
    """Per field: the room with regions coloured by count, counts per pose, sample mosaics."""
    tabs = []
    for f in fields:
        base = f"dataset/{rr.escape_entity_path_part(f)}"
        room: list[rrb.View] = []
        if protocol is not None and f in protocol.fields:
            room = [
                room_view(protocol, f, name=f"{f}: crops per region (colour: count)", origin=f"{base}/room")
            ]
        tabs.append(
            rrb.Horizontal(
                rrb.Vertical(
                    *room,
                    rrb.BarChartView(origin=f"{base}/per_pose", name=f"{f}: crops per pose"),
                    rrb.TextDocumentView(origin=f"{base}/counts", name=f"{f}: counts"),
                    row_shares=[3, 2, 2] if room else [1, 1],
                ),
                rrb.Vertical(
                    rrb.Spatial2DView(origin=f"{base}/samples_by_region", name=f"{f}: samples per region"),
                    rrb.Spatial2DView(origin=f"{base}/samples_by_pose", name=f"{f}: samples per pose"),
                ),
                column_shares=[1, 1],
                name=f,
            )
        )
    return rrb.Blueprint(rrb.Tabs(*tabs) if len(tabs) > 1 else tabs[0], *_panels("sample"), auto_views=False)


def run_blueprint(protocol: Protocol, field: str) -> rrb.Blueprint:
    """Truth and predictions in the room, with the per-take errors beside them."""
    return rrb.Blueprint(
        rrb.Horizontal(
            room_view(protocol, field, name="Truth (green) and predictions in the room"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="run/errors/position_m", name="Per-take position error (m)"),
                rrb.TimeSeriesView(
                    origin="run/errors/pose_deg", name="Per-take facing-direction error (deg)"
                ),
                rrb.TextDocumentView(origin="run/summary", name="Run"),
            ),
            column_shares=[3, 2],
        ),
        *_panels("take"),
        auto_views=False,
    )
