"""The validity report: one self-contained HTML file (figures and crops embedded as data URIs, no network).

Sections follow the paper: valid share overall (paper: 82.48 %), per field, subject and reason; valid
share per region as a grid heatmap per field (Fig. 7); example crops for every reason and for valid crops
(Fig. 6); phone orientation at the AprilTag photos (Fig. 3); subject heights (Fig. 5); protocol coverage;
spot area against distance from the highlight (Fig. 8 trend).
"""

from __future__ import annotations

import base64
import html
import logging
import math
import time
from collections import defaultdict
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from labeling import LabelingError, figures, source
from labeling.checks import mirror_evidence_of
from labeling.labels import ProtocolCache
from labeling.schema import REASONS
from labeling.store import read_labels
from protocols import Protocol, plan_takes, write_text_atomic

log = logging.getLogger(__name__)

PAPER_VALID = "82.48 %, 34,209,294 of 41,472,000"  # as the paper states it
REASON_TEXT = {
    "motion_blur": "motion blur or defocus",
    "eye_closed": "blink or eye closed",
    "spot_missing": "reflected spot missing",
    "spot_occluded": "spot partly hidden (eyelid, lashes, hair) or cut by the cornea's edge",
    "overexposed": "over-exposed",
    "underexposed": "under-exposed",
    "no_face": "no face found",
    "eye_out_of_frame": "eye out of frame",
    "phone_pose_unknown": "phone pose unknown (AprilTag photo unusable)",
}
LABEL_COLUMNS = [
    "take_id",
    "session_id",
    "frame_index",
    "eye",
    "crop_id",
    "subject",
    "field",
    "kind",
    "region_row",
    "region_col",
    "position_z_m",
    "valid",
    "reasons",
    *[f"score_{r}" for r in REASONS],
]
CSS = """body{font-family:system-ui,sans-serif;margin:24px;max-width:1200px;color:#222}
h1{font-size:22px}h2{font-size:18px;border-bottom:1px solid #ccc;padding-top:8px}h3{font-size:15px}
table{border-collapse:collapse;margin:6px 0 12px}td,th{border:1px solid #bbb;padding:2px 8px;font-size:13px}
th{background:#eee}td.n{text-align:right}.big{font-size:28px;font-weight:bold}
.crops{display:flex;flex-wrap:wrap;gap:8px}.crop{width:132px;font-size:10px;word-break:break-all}
.crop img,.crop .none{width:128px;height:128px;border:1px solid #999;display:block}
.crop .none{background:#eee;line-height:128px;text-align:center;color:#888}
.fig{display:inline-block;vertical-align:top;margin:4px 12px 12px 0}"""


def _img(png: bytes, alt: str, mime: str = "image/png") -> str:
    return f'<img alt="{html.escape(alt)}" src="data:{mime};base64,{base64.b64encode(png).decode()}">'


def _table(header: list[str], rows: Iterable[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = []
    for row in rows:
        cells = []
        for v in row:
            num = isinstance(v, (int, float)) and not isinstance(v, bool)
            cells.append(f"<td{' class=n' if num else ''}>{html.escape(_fmt(v))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:,.2f}"
    if isinstance(v, int) and not isinstance(v, bool):
        return f"{v:,}"
    return str(v)


def _share_by(labels: pa.Table, keys: list[str]) -> list[dict[str, Any]]:
    """Crops, valid crops and valid share per group of ``keys``, sorted by the keys."""
    t = labels.select(keys).append_column("v", labels["valid"].cast(pa.int64()))
    g = t.group_by(keys).aggregate([("v", "sum"), ("v", "count")]).to_pylist()
    out = [{**{k: r[k] for k in keys}, "crops": r["v_count"], "valid": r["v_sum"]} for r in g]
    for r in out:
        r["share"] = r["valid"] / r["crops"] if r["crops"] else float("nan")
    return sorted(out, key=lambda r: tuple(r[k] for k in keys))


def _reason_rows(labels: pa.Table) -> list[int]:
    """Row index of every (crop, reason) pair, aligned with the flattened reason names."""
    return pc.list_parent_indices(labels["reasons"]).to_numpy(zero_copy_only=False)


def _section_summary(labels: pa.Table, take_count: int) -> str:
    n = labels.num_rows
    valid = int(pc.sum(labels["valid"].cast(pa.int64())).as_py() or 0)
    share = valid / n if n else float("nan")
    fields = _share_by(labels, ["field"])
    subjects = _share_by(labels, ["subject"])
    parts = [
        "<h2 id=summary>Valid crops</h2>",
        f"<p><span class=big>{100 * share:.2f} %</span> valid: {valid:,} of {n:,} eye crops from "
        f"{take_count:,} labelled takes (paper: {PAPER_VALID}).</p>",
        "<div class=fig><h3>per field</h3>",
        _table(
            ["field", "crops", "valid", "valid %"],
            [[r["field"], r["crops"], r["valid"], 100 * r["share"]] for r in fields],
        ),
        "</div><div class=fig><h3>per subject</h3>",
        _table(
            ["subject", "crops", "valid", "valid %"],
            [[r["subject"], r["crops"], r["valid"], 100 * r["share"]] for r in subjects],
        ),
        "</div>",
    ]
    if len(subjects) > 1:
        parts.append(
            "<div class=fig>"
            + _img(
                figures.bar_chart(
                    [r["subject"] for r in subjects],
                    [100 * r["share"] for r in subjects],
                    "valid share per subject",
                    "valid crops %",
                ),
                "valid share per subject",
            )
            + "</div>"
        )
    flat = pc.list_flatten(labels["reasons"]).to_numpy(zero_copy_only=False)
    counts = {r: int((flat == r).sum()) for r in REASONS}
    only = np.asarray(pc.list_value_length(labels["reasons"]).to_numpy(zero_copy_only=False)) == 1
    sole = {r: int((flat[only[_reason_rows(labels)]] == r).sum()) for r in REASONS}
    pct = {r: 100 * counts[r] / n if n else 0.0 for r in REASONS}
    rows = [[r, REASON_TEXT[r], counts[r], pct[r], sole[r]] for r in REASONS]
    parts += [
        "<h3 id=reasons>per reason</h3><p>A crop may have several reasons; a reason that follows from another "
        "(a closed eye hides its spot) is not listed again. Every crop keeps all its scores.</p>",
        _table(["reason", "meaning", "crops", "% of all crops", "as the only reason"], rows),
        _img(
            figures.bar_chart(
                list(REASONS), [pct[r] for r in REASONS], "crops per reason", "% of all crops", xmax=None
            ),
            "crops per reason",
        ),
    ]
    return "\n".join(parts)


def _section_heatmaps(labels: pa.Table, protos: Mapping[str, Protocol]) -> str:
    parts = [
        "<h2 id=regions>Valid share per region</h2><p>Position runs only (pose runs all stand in one region). "
        "Row 1 is nearest the highlight wall; grey: no crops (paper Fig. 7).</p>"
    ]
    pos = labels.filter(pc.equal(labels["kind"], "position"))
    by = _share_by(pos, ["field", "region_row", "region_col"])
    for fname in sorted(protos):
        grid = protos[fname].grid
        share = np.full((grid.rows, grid.cols), np.nan)
        counts = np.zeros((grid.rows, grid.cols), dtype=int)
        for r in by:
            i, j = r["region_row"] - 1, r["region_col"] - 1
            if r["field"] == fname and 0 <= i < grid.rows and 0 <= j < grid.cols:
                share[i, j], counts[i, j] = r["share"], r["crops"]
        title = f"field {fname}: valid crops % per region ({grid.rows}x{grid.cols})"
        cells = [
            [f"row {i + 1}"]
            + [
                f"{100 * share[i, j]:.1f} % of {counts[i, j]}" if counts[i, j] else "-"
                for j in range(grid.cols)
            ]
            for i in range(grid.rows)
        ]
        header = ["", *[f"col {j + 1}" for j in range(grid.cols)]]
        parts.append(
            f"<div class=fig id=heatmap-{html.escape(fname)}>{_img(figures.region_heatmap(share, title), title)}"
            f"<details><summary>as a table</summary>{_table(header, cells)}</details></div>"
        )
    return "\n".join(parts)


def _pick_examples(labels: pa.Table, rows: np.ndarray, score: np.ndarray, n: int) -> list[int]:
    """Up to ``n`` rows, highest score first, at most one per take until every take has given one."""
    order = rows[np.argsort(-score, kind="stable")]
    takes = labels["take_id"].to_numpy(zero_copy_only=False)
    picked: list[int] = []
    seen: set[str] = set()
    for i in order:
        if takes[i] not in seen:
            picked.append(int(i))
            seen.add(takes[i])
            if len(picked) == n:
                return picked
    rest = [int(i) for i in order if int(i) not in set(picked)]
    return picked + rest[: n - len(picked)]


def _section_examples(work: Path, labels: pa.Table, n: int) -> str:
    flat = pc.list_flatten(labels["reasons"]).to_numpy(zero_copy_only=False)
    parent = _reason_rows(labels)
    picks: dict[str, list[int]] = {}
    for r in REASONS:
        rows = parent[flat == r]
        if len(rows):
            picks[r] = _pick_examples(labels, rows, labels[f"score_{r}"].to_numpy()[rows], n)
    valid_rows = np.flatnonzero(labels["valid"].to_numpy(zero_copy_only=False))
    if len(valid_rows):
        worst = np.max(np.stack([labels[f"score_{r}"].to_numpy()[valid_rows] for r in REASONS]), axis=0)
        picks["valid"] = _pick_examples(labels, valid_rows, -worst, n)

    wanted: dict[tuple[str, str], set[tuple[int, str]]] = defaultdict(set)
    keys = labels.select(["session_id", "take_id", "frame_index", "eye"]).to_pylist()
    for rows in picks.values():
        for i in rows:
            k = keys[i]
            wanted[(k["session_id"], k["take_id"])].add((k["frame_index"], k["eye"]))
    jpeg: dict[tuple[str, str, int, str], bytes | None] = {}
    shards = {(s, t): p for s, t, p in source.crop_shards(work)}
    for (s, t), frames in wanted.items():
        if (s, t) not in shards:
            continue
        tab = source.read_crops(shards[(s, t)], columns=["frame_index", "eye", "crop_jpeg"]).to_pylist()
        for rec in tab:
            if (rec["frame_index"], rec["eye"]) in frames:
                jpeg[(s, t, rec["frame_index"], rec["eye"])] = rec["crop_jpeg"]

    parts = [
        "<h2 id=examples>Example crops</h2><p>The clearest cases of every reason (highest score), one per take "
        "first; valid crops are those furthest from every threshold (paper Fig. 6).</p>"
    ]
    for name in [*REASONS, "valid"]:
        if name not in picks:
            continue
        score_col = None if name == "valid" else f"score_{name}"
        cells = []
        for i in picks[name]:
            k = keys[i]
            data = jpeg.get((k["session_id"], k["take_id"], k["frame_index"], k["eye"]))
            pic = _img(data, f"{name} crop", "image/jpeg") if data else "<div class=none>no crop</div>"
            extra = f"<br>score {labels[score_col][i].as_py():.2f}" if score_col else ""
            cid = html.escape(str(labels["crop_id"][i].as_py()))
            cells.append(f"<div class=crop>{pic}{cid}{extra}</div>")
        title = "valid" if name == "valid" else f"{name}: {REASON_TEXT[name]}"
        parts.append(f"<h3>{html.escape(title)}</h3><div class=crops>{''.join(cells)}</div>")
    if len(parts) == 1:
        parts.append("<p>No crops.</p>")
    return "\n".join(parts)


def phone_axis_angles(r_world: list[float]) -> tuple[float, float, float]:
    """(yaw, pitch, tilt) in degrees of the rear camera's optical axis, from world-from-camera R (row-major).

    Facing the screen the axis is -z; yaw is positive to the right (+x), pitch positive up (+y), tilt the
    angle to the screen normal.
    """
    axis = np.asarray(r_world, dtype=float).reshape(3, 3)[:, 2]
    yaw = math.degrees(math.atan2(axis[0], -axis[2]))
    pitch = math.degrees(math.atan2(axis[1], math.hypot(axis[0], axis[2])))
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, -axis[2] / (np.linalg.norm(axis) or 1.0)))))
    return yaw, pitch, tilt


def _section_subjects(takes: list[dict[str, Any]], protos: Mapping[str, Protocol]) -> str:
    parts = ["<h2 id=subjects>Phone orientation and subjects</h2>"]
    per_subject: dict[str, list[tuple[float, float, float]]] = defaultdict(list)
    for t in takes:
        if t["status"] == "ok" and t["phone_pose_ok"] and t["phone_R_world"] is not None:
            per_subject[t["subject"]].append(phone_axis_angles(t["phone_R_world"]))
    if per_subject:
        arrays = {s: np.asarray(v) for s, v in per_subject.items()}
        tilts = np.concatenate([a[:, 2] for a in arrays.values()])
        parts.append(
            f"<p>Rear-camera axis at the AprilTag photo of {len(tilts)} takes: median tilt from the screen normal "
            f"{np.median(tilts):.1f} deg (90th percentile {np.percentile(tilts, 90):.1f} deg); the paper found the "
            "imaging plane basically parallel to the screen (Fig. 3).</p>"
        )
        parts.append(f"<div class=fig>{_img(figures.phone_orientation(arrays), 'phone orientation')}</div>")
    else:
        parts.append("<p>No take has a phone pose.</p>")
    heights = {t["subject"]: t["height_m"] for t in takes}
    if heights:
        limits = next(iter(protos.values())).subject_heights_m if protos else (1.5, 1.95)
        parts.append(
            f"<div class=fig>{_img(figures.heights_histogram(list(heights.values()), limits), 'subject heights')}</div>"
        )
    return "\n".join(parts)


def _section_coverage(takes: list[dict[str, Any]], errors: pa.Table, cache: ProtocolCache) -> str:
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for t in takes:
        groups[(t["session_id"], t["subject"], t["field"])].append(t)
    rows = []
    for (session, subject, fname), ts in sorted(groups.items()):
        planned = [p.take_id for p in plan_takes(cache.for_take(ts[0]), fname)]
        ok = {t["take_id"] for t in ts if t["status"] == "ok"}
        failed = sorted(t["take_id"] for t in ts if t["status"] != "ok")
        missing = [p for p in planned if p not in ok and p not in failed]
        extra = sorted(ok - set(planned))
        listed = ", ".join(missing[:8]) + (f" ... (+{len(missing) - 8})" if len(missing) > 8 else "")
        rows.append(
            [
                subject,
                session,
                fname,
                len(planned),
                len(ok),
                len(failed),
                len(missing),
                listed or "-",
                ", ".join(failed[:8]) or "-",
                ", ".join(extra) or "-",
            ]
        )
    parts = [
        "<h2 id=coverage>Protocol coverage</h2><p>Takes of the capture plan per subject and field: ingested ok, "
        "failed at ingest, and missing (never ingested).</p>",
        _table(
            [
                "subject",
                "session",
                "field",
                "planned",
                "ok",
                "failed",
                "missing",
                "missing takes",
                "failed takes",
                "not in plan",
            ],
            rows,
        ),
    ]
    sessions_with_takes = {k[0] for k in groups}
    if errors.num_rows:
        err = errors.select(["session", "stage", "reason"]).to_pylist()
        counts: dict[tuple[str, str, str], int] = defaultdict(int)
        for e in err:
            counts[(e["session"], e["stage"], e["reason"])] += 1
        parts.append("<h3>ingest errors</h3>")
        parts.append(
            _table(
                ["session", "stage", "reason", "errors", "note"],
                [
                    [
                        s,
                        st,
                        r,
                        c,
                        ""
                        if Path(s).name in sessions_with_takes or s in sessions_with_takes
                        else "no takes ingested",
                    ]
                    for (s, st, r), c in sorted(counts.items())
                ],
            )
        )
    return "\n".join(parts)


def _section_spot_area(work: Path, labels: pa.Table, max_per_take: int) -> str:
    pos = labels.filter(pc.and_(pc.equal(labels["kind"], "position"), labels["valid"]))
    by_take: dict[str, tuple[str, float]] = {}
    for r in pos.group_by(["take_id", "field", "position_z_m"]).aggregate([]).to_pylist():
        by_take[r["take_id"]] = (r["field"], r["position_z_m"])
    valid_keys = set(zip(pos["take_id"].to_pylist(), pos["frame_index"].to_pylist(), pos["eye"].to_pylist()))
    per_field: dict[str, tuple[list[float], list[float]]] = defaultdict(lambda: ([], []))
    cols = ["take_id", "frame_index", "eye", "spot_present", "spot_area_px", "crop_px_per_mm"]
    for _, take_id, path in source.crop_shards(work):
        if take_id not in by_take:
            continue
        tab = source.read_crops(path, columns=cols)
        step = max(1, math.ceil(tab.num_rows / max_per_take))
        fname, z = by_take[take_id]
        for rec in tab.take(pa.array(np.arange(0, tab.num_rows, step))).to_pylist():
            if (rec["take_id"], rec["frame_index"], rec["eye"]) not in valid_keys:
                continue
            if rec["spot_present"] and rec["spot_area_px"] and rec["crop_px_per_mm"]:
                per_field[fname][0].append(z)
                per_field[fname][1].append(rec["spot_area_px"] / rec["crop_px_per_mm"] ** 2)
    parts = [
        "<h2 id=spot>Spot area against distance</h2><p>Area of the reflected spot in the eye crop, converted to "
        "mm with the crop's scale, for valid crops of position runs (paper Fig. 8: the spot shrinks quickly "
        "with distance, which is why far rows are hard to tell apart).</p>"
    ]
    if per_field:
        arrays = {f: (np.asarray(z), np.asarray(a)) for f, (z, a) in per_field.items()}
        parts.append(
            f"<div class=fig>{_img(figures.spot_area_vs_distance(arrays), 'spot area vs distance')}</div>"
        )
    else:
        parts.append("<p>No valid crop with a spot.</p>")
    return "\n".join(parts)


def _section_checks(work: Path, takes: list[dict[str, Any]]) -> str:
    """A warning at the top for each session whose pose takes look mirrored (labeling.checks); else nothing."""
    shards = {(s, t): p for s, t, p in source.crop_shards(work)}
    doubts = [e for e in mirror_evidence_of(takes, shards) if e.looks_mirrored]
    if not doubts:
        return ""
    items = "".join(f"<li>{html.escape(e.message())}</li>" for e in doubts)
    return f"<div id=checks style='border:2px solid #c33;padding:4px 12px'><b>Check these sessions</b><ul>{items}</ul></div>"


def write_report(
    work_dir: Path | str,
    out_dir: Path | str,
    *,
    protocol: Protocol | None = None,
    examples_per_reason: int = 6,
    max_spot_points_per_take: int = 100,
) -> Path:
    """Write ``out_dir/report.html`` for a labelled work dir and return its path."""
    work, out = Path(work_dir), Path(out_dir)
    t0 = time.perf_counter()
    labels = read_labels(work, columns=LABEL_COLUMNS)
    takes = source.read_takes(work).to_pylist()
    if not takes:
        raise LabelingError(f"{work}: no ingested takes; run `ciskit ingest` and `ciskit label` first")
    if labels.num_rows == 0:
        raise LabelingError(f"{work}: no labels; run `ciskit label {work}` first")
    cache = ProtocolCache(protocol)
    protos: dict[str, Protocol] = {}
    for t in takes:
        protos.setdefault(t["field"], cache.for_take(t))
    # every subject records the same take ids: a take is (session, take id)
    labelled_takes = len(
        set(zip(labels["session_id"].to_pylist(), labels["take_id"].to_pylist(), strict=True))
    )
    refs = sorted({p.ref for p in protos.values()})
    body = [
        f"<h1>ciskit validity report</h1><p>Work dir <code>{html.escape(str(work))}</code>, protocol "
        f"{html.escape(', '.join(refs))}, generated {time.strftime('%Y-%m-%d %H:%M:%S')}.</p>",
        "<p><a href=#summary>valid crops</a> | <a href=#reasons>reasons</a> | <a href=#regions>regions</a> | "
        "<a href=#examples>examples</a> | <a href=#subjects>phone and subjects</a> | "
        "<a href=#coverage>coverage</a> | <a href=#spot>spot area</a></p>",
        _section_checks(work, takes),
        _section_summary(labels, labelled_takes),
        _section_heatmaps(labels, protos),
        _section_examples(work, labels, examples_per_reason),
        _section_subjects(takes, protos),
        _section_coverage(takes, source.read_errors(work), cache),
        _section_spot_area(work, labels, max_spot_points_per_take),
    ]
    doc = (
        '<!doctype html><html lang="en"><head><meta charset="utf-8"><title>ciskit validity report</title>'
        f"<style>{CSS}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )
    path = out / "report.html"
    write_text_atomic(path, doc)
    log.info("wrote %s (%d crops, %.1f s)", path, labels.num_rows, time.perf_counter() - t0)
    return path
