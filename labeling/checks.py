"""Session-level consistency checks on what ingest found, against what the plan asked for.

A phone that saves its selfies mirrored (iPhone: Mirror Front Camera) writes a mirror image that no
display matrix records; unless ``session.yaml`` declares it (``phone.selfies_mirrored``), ingest finds
the eyes as each other (left for right) and the spot's geometry mirrored, and nothing else says so. The
pose takes do: a head turned by the plan's yaw brings one eye nearer the camera, which then looks bigger
(the simulator's yaw +-30 takes: the nearer eye's iris radius 1.09-1.17 times the farther's, 4K and
1080p; at yaw 0 the two within 4 %). In a mirrored take the eye the plan brings nearer looks the smaller.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc

from labeling import source

MIRROR_MIN_YAW_DEG = 20.0  # pose takes turned at least this far are judged
# a take speaks when its eyes' median radii differ by more than this ratio (yaw 0 takes: within 0.96-1.04)
MIRROR_MIN_RATIO = 1.04


@dataclass(frozen=True)
class MirrorEvidence:
    """One session's pose takes: how many show which eye nearer, and each judged take's radius ratio
    (the eye the plan's yaw brings nearer over the other)."""

    session_id: str
    takes_judged: int
    takes_mirrored: int
    ratios: tuple[tuple[str, float], ...]  # (take_id, nearer / farther iris radius)

    @property
    def looks_mirrored(self) -> bool:
        return self.takes_judged > 0 and 2 * self.takes_mirrored > self.takes_judged

    def message(self) -> str:
        worst = ", ".join(f"{t} {r:.2f}" for t, r in self.ratios[:4])
        return (
            f"{self.session_id}: in {self.takes_mirrored} of {self.takes_judged} pose takes the eye the plan's "
            f"head turn brings nearer the camera looks the smaller ({worst}; nearer over farther iris "
            "radius): the selfies look mirrored. If the phone saves selfies mirrored (Mirror Front Camera), "
            "add selfies_mirrored: true under phone: in session.yaml and run ciskit ingest again"
        )


def mirror_evidence(work_dir: Path | str) -> list[MirrorEvidence]:
    """Per session with judged pose takes, what its eyes' sizes say of a mirror (see the module's text)."""
    work = Path(work_dir)
    shards = {(s, t): p for s, t, p in source.crop_shards(work)}
    return mirror_evidence_of(source.read_takes(work).to_pylist(), shards)


def mirror_evidence_of(
    take_rows: Iterable[Mapping[str, Any]], shards: Mapping[tuple[str, str], Path]
) -> list[MirrorEvidence]:
    """:func:`mirror_evidence` from take rows (TAKE_SCHEMA) and their crop shards by (session, take), for a
    caller that has read them already.

    Left is the subject's own; a positive yaw turns the head so that the right eye comes nearer the
    camera (the protocol's convention, as the simulator renders it)."""
    by_session: dict[str, list[tuple[str, float]]] = {}
    for row in take_rows:
        yaw = row.get("yaw_deg")
        key = (row["session_id"], row["take_id"])
        if row["status"] != "ok" or yaw is None or abs(yaw) < MIRROR_MIN_YAW_DEG or key not in shards:
            continue
        crops = source.read_crops(shards[key], ["eye", "iris_radius_px", "eye_in_frame"])
        crops = crops.filter(pc.field("eye_in_frame"))
        radius = {}
        for eye in ("left", "right"):
            values = crops.filter(pc.field("eye") == eye).column("iris_radius_px").drop_null().to_numpy()
            if values.size:
                radius[eye] = float(np.median(values))
        if len(radius) < 2 or min(radius.values()) <= 0:
            continue
        nearer, farther = ("right", "left") if yaw > 0 else ("left", "right")
        by_session.setdefault(row["session_id"], []).append(
            (row["take_id"], radius[nearer] / radius[farther])
        )
    out = []
    for sid, ratios in sorted(by_session.items()):
        judged = [(t, r) for t, r in ratios if max(r, 1 / r) > MIRROR_MIN_RATIO]
        mirrored = [(t, r) for t, r in judged if r < 1]
        shown = tuple(sorted(mirrored or judged, key=lambda tr: tr[1]))
        out.append(MirrorEvidence(sid, len(judged), len(mirrored), shown))
    return out
