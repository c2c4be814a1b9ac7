"""A session (or a work dir's session) as one recording: the room, the subject, the phone poses, and the
selected takes in full (frames, crops, validity).

Sources, each optional: the session folder (videos, subject, plan), the work dir (ingest's take records
with phone poses and crops; labelling's labels). What is missing is left out and said in the session card.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from inspection import sources
from inspection.blueprint import session_blueprint
from inspection.recording import InspectionError, RecordingOptions, recording_file
from inspection.room import PhonePose, Standing, log_phone_poses, log_room, log_subjects
from inspection.take import log_crops, log_frames, log_validity, take_card, take_root
from protocols import Protocol, load_protocol

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecordSummary:
    """What a recording holds: its file, what it shows, selfie frames logged per take."""

    path: Path
    kind: str
    takes: tuple[str, ...] = ()
    frames: dict[str, int] = field(default_factory=dict)
    crops: dict[str, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    @property
    def size_bytes(self) -> int:
        return self.path.stat().st_size


@dataclass(frozen=True)
class _TakeInfo:
    take_id: str
    position: str
    region: tuple[int, int]
    video: Path | None
    row: dict[str, Any] | None


def _protocol_from_ref(ref: str) -> Protocol:
    name, _, version = ref.partition("@v")
    proto = load_protocol(name)
    if version and str(proto.version) != version:
        raise InspectionError(f"take records use protocol {ref}, but the shipped {name} is {proto.ref}")
    return proto


def _pick_session(rows: list[dict[str, Any]], session_id: str | None, work_dir: Path) -> str:
    ids = sorted({r["session_id"] for r in rows})
    if session_id is not None:
        if session_id not in ids:
            raise InspectionError(f"{work_dir}: no ingested session {session_id!r}; sessions are {ids}")
        return session_id
    if not ids:
        raise InspectionError(f"{work_dir}: ingest has written no take records yet")
    if len(ids) > 1:
        log.warning("%s holds %d sessions; showing %s (choose with --session)", work_dir, len(ids), ids[0])
    return ids[0]


def record_session(
    out: Path,
    *,
    session_dir: Path | None = None,
    work_dir: Path | None = None,
    session_id: str | None = None,
    take_ids: Sequence[str] | None = None,
    session_dirs: Sequence[Path] = (),
    options: RecordingOptions | None = None,
) -> RecordSummary:
    """Write a recording of one session: the room and every phone pose, and ``take_ids`` in full.

    ``take_ids`` None shows the first take in full; an empty sequence shows none. Give ``session_dir``,
    ``work_dir`` or both; with only a work dir, videos are looked for in ``session_dirs``.
    """
    from capture.session import load_session

    opts = options or RecordingOptions()
    if session_dir is None and work_dir is None:
        raise InspectionError("nothing to inspect: give a session folder or a work dir")
    notes: list[str] = []
    session = load_session(session_dir) if session_dir is not None else None
    rows: list[dict[str, Any]] = []
    if work_dir is not None:
        all_rows = sources.take_rows(work_dir)
        sid = session.info.session_id if session else _pick_session(all_rows, session_id, work_dir)
        rows = [r for r in all_rows if r["session_id"] == sid]
        if session is None:
            # Beside the work dir, as `make demo` lays them out (DEMO_OUT/work, DEMO_OUT/sessions/...).
            near = [work_dir.parent, work_dir.parent / "sessions"]
            found = sources.find_session_dir([*session_dirs, *near], sid)
            if found is not None:
                session = load_session(found)
            else:
                notes.append(f"session folder of {sid} not found: no selfie frames (give --sessions DIR)")
    else:
        assert session is not None
        sid = session.info.session_id
        notes.append("no work dir: no phone poses, crops or validity (give --work WORK_DIR)")

    if session is not None:
        protocol, fld = session.protocol, session.info.field
        subject, height = session.info.subject, session.info.height_m
    else:
        if not rows:
            raise InspectionError(f"{work_dir}: no take records for session {sid}")
        protocol, fld = _protocol_from_ref(rows[0]["protocol"]), rows[0]["field"]
        subject, height = rows[0]["subject"], float(rows[0]["height_m"])

    by_id = {r["take_id"]: r for r in rows}
    takes: list[_TakeInfo] = []
    if session is not None:
        for st in session.takes:
            p = st.planned
            takes.append(
                _TakeInfo(
                    st.take_id, p.position, (p.region_row, p.region_col), st.video, by_id.get(st.take_id)
                )
            )
    known = {t.take_id for t in takes}
    for r in rows:
        if r["take_id"] not in known:
            takes.append(_TakeInfo(r["take_id"], r["position"], (r["region_row"], r["region_col"]), None, r))
    if not takes:
        raise InspectionError(f"session {sid} has no takes")

    selected = [takes[0].take_id] if take_ids is None else list(take_ids)
    unknown = [t for t in selected if t not in {x.take_id for x in takes}]
    if unknown:
        raise InspectionError(
            f"session {sid} has no take(s) {unknown}; takes are {[t.take_id for t in takes][:10]}..."
        )

    grid, spec = protocol.grid, protocol.field_spec(fld)
    standings = []
    for t in takes:
        x, z = spec.position_m(t.region[0], t.region[1], t.position, grid, protocol.positions)
        standings.append(Standing(subject, t.take_id, x, z, height))
    poses = [
        PhonePose(r["take_id"], np.asarray(r["phone_R_world"]), np.asarray(r["phone_C_world_m"]))
        for r in rows
        if r.get("phone_pose_ok") and r.get("phone_R_world") is not None
    ]
    shares = sources.valid_share_by_region(work_dir, fld, sid) if work_dir is not None else {}

    frames: dict[str, int] = {}
    crops: dict[str, int] = {}
    with recording_file(out, f"session {sid}", session_blueprint(protocol, fld, selected)) as rec:
        log_room(rec, protocol, fld, region_values=shares or None)
        log_subjects(rec, standings)
        log_phone_poses(rec, poses)
        info = {t.take_id: t for t in takes}
        mirror = bool(session and session.info.selfies_mirrored)
        for tid in selected:
            frames[tid], crops[tid] = _log_take(rec, info[tid], sid, work_dir, opts, notes, mirror)
        rec.log(
            "session",
            rr.TextDocument(
                _session_card(sid, subject, height, protocol, fld, takes, poses, shares, selected, notes),
                media_type="text/markdown",
            ),
            static=True,
        )
    return RecordSummary(Path(out), "session", tuple(selected), frames, crops, tuple(notes))


def _unmirrored(take: _TakeInfo) -> bool:
    """Whether ingest flipped this take's pixels back for a session that declared its selfies mirrored."""
    version = str((take.row or {}).get("ingest_version") or "")
    return "unmirrored" in version.split("/")


def _log_take(
    rec: rr.RecordingStream,
    take: _TakeInfo,
    session_id: str,
    work_dir: Path | None,
    opts: RecordingOptions,
    notes: list[str],
    mirror: bool,
) -> tuple[int, int]:
    crops = labels = None
    if work_dir is not None:
        crops = sources.read_take_crops(work_dir, session_id, take.take_id)
        labels = sources.read_take_labels(work_dir, session_id, take.take_id)
        if crops is None:
            notes.append(f"{take.take_id}: ingest wrote no crops")
        if labels is None:
            notes.append(f"{take.take_id}: not labelled yet")
    n_frames = 0
    if opts.log_frames and take.video is not None:
        if take.video.is_file():
            try:
                n_frames = log_frames(
                    rec, take.take_id, take.video, opts, crops, mirror=mirror or _unmirrored(take)
                )
            except InspectionError as exc:
                # One broken video costs its frames, not the rest of the recording.
                log.warning("%s", exc)
                notes.append(f"{take.take_id}: no selfie frames: {exc}")
        else:
            notes.append(f"{take.take_id}: video {take.video} is missing")
    n_crops = 0
    if crops is not None and crops.num_rows:
        n_crops = sum(log_crops(rec, take.take_id, crops, opts).values())
    shares = log_validity(rec, take.take_id, labels, opts) if labels is not None and labels.num_rows else {}
    rec.log(
        f"{take_root(take.take_id)}/info",
        rr.TextDocument(take_card(take.take_id, take.row, shares, n_frames), media_type="text/markdown"),
        static=True,
    )
    return n_frames, n_crops


def _session_card(
    sid: str,
    subject: str,
    height: float,
    protocol: Protocol,
    fld: str,
    takes: list[_TakeInfo],
    poses: list[PhonePose],
    shares: dict[tuple[int, int], float],
    selected: list[str],
    notes: list[str],
) -> str:
    lines = [
        f"## Session {sid}",
        f"- subject **{subject}**, {height:.2f} m, field **{fld}** of {protocol.ref}",
        f"- takes: {len(takes)}; phone poses from the AprilTag photo: {len(poses)}",
    ]
    if shares:
        lines.append(
            f"- regions coloured by valid share (red 0 %, green 100 %), {len(shares)} regions with labels"
        )
    lines.append(f"- in full here: {', '.join(selected) or 'none'} (others: `ciskit inspect ... --take ID`)")
    lines += [f"- note: {n}" for n in notes]
    return "\n".join(lines)
