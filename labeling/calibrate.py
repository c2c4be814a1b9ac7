"""Fit validity thresholds to a small hand-labelled CSV and say what precision and recall they reach.

The CSV has a header ``crop_id,verdict``; a verdict is ``valid`` or one reason name (the main problem a
person saw). For each reason with thresholds, the crops judged that reason are its positives and the
crops judged valid its negatives (crops judged another reason say nothing about this one: a crop may
have several problems); its thresholds are chosen from the measured values to maximise F1, ties going to
the values nearest the current ones. Reasons are fitted one after another, the others held fixed, in
two passes; a crop judged a reason that another would hide (blurred, not closed) is a negative of that
other one, since people name the root cause.
"""

from __future__ import annotations

import csv
import itertools
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from labeling import LabelingError, source
from labeling.labels import ProtocolCache
from labeling.schema import REASONS
from labeling.validity import (
    MASKS,
    REASON_THRESHOLDS,
    SHARD_COLUMNS,
    Thresholds,
    score_crops,
    thresholds_from_protocol,
    with_take_measures,
)
from protocols import Protocol

log = logging.getLogger(__name__)

# The measurement each threshold is compared with (CROP_SCHEMA names).
THRESHOLD_MEASUREMENT = {
    "sharpness_min": "sharpness",
    "motion_blur_max": "motion_blur",
    "openness_min": "openness",
    "spot_area_min_px": "spot_area_px",
    "spot_occluded_max": "spot_under_lid",
    "spot_edge_cut_max": "spot_edge_cut",
    "spot_hidden_max": "spot_hidden",
    "spot_area_rel_min": "spot_area_rel",
    "sharpness_rel_min": "sharpness_rel",
    "exposure_over_max": "exposure_over",
    "exposure_under_max": "exposure_under",
    "face_score_min": "face_score",
}
MAX_CANDIDATES = 24


@dataclass(frozen=True)
class ReasonFit:
    """One reason: its hand-labelled positives and negatives, and precision/recall before and after."""

    reason: str
    positives: int
    negatives: int
    before: tuple[float, float]  # precision, recall with the starting thresholds
    after: tuple[float, float]
    thresholds: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Calibration:
    """Fitted threshold overrides and what they reach on the hand-labelled crops."""

    overrides: dict[str, float]
    fits: list[ReasonFit]
    crops: int
    accuracy_before: float  # share of crops whose valid/invalid decision matches the verdict
    accuracy_after: float
    unmatched: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        out = [
            f"calibrated on {self.crops} hand-labelled crops ({len(self.unmatched)} crop ids not found); "
            f"valid/invalid agreement {100 * self.accuracy_before:.1f} % -> {100 * self.accuracy_after:.1f} %",
            f"  {'reason':<20}{'pos':>5}{'neg':>5}  {'P before':>9}{'R before':>9}  {'P after':>8}{'R after':>8}"
            "  thresholds",
        ]
        for f in self.fits:
            thr = ", ".join(f"{k}={v:.4g}" for k, v in f.thresholds.items())
            out.append(
                f"  {f.reason:<20}{f.positives:>5}{f.negatives:>5}  {_pct(f.before[0]):>9}{_pct(f.before[1]):>9}"
                f"  {_pct(f.after[0]):>8}{_pct(f.after[1]):>8}  {thr}"
            )
        if self.overrides:
            out.append("  reuse with: " + " ".join(f"--set {k}={v:.6g}" for k, v in self.overrides.items()))
        return out


def _pct(v: float) -> str:
    return "n/a" if math.isnan(v) else f"{100 * v:.1f}%"


def read_hand_labels(path: Path | str) -> list[tuple[str, str]]:
    """(crop_id, verdict) rows of a hand-labelled CSV; errors name the file and line."""
    p = Path(path)
    allowed = {"valid", *REASONS}
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise LabelingError(f"{p}: cannot read hand labels: {exc}") from exc
    reader = csv.DictReader(text.splitlines())
    if not reader.fieldnames or not {"crop_id", "verdict"} <= set(reader.fieldnames):
        raise LabelingError(f"{p}:1: expected a header with crop_id,verdict, found {reader.fieldnames}")
    rows: list[tuple[str, str]] = []
    seen: set[str] = set()
    for line, rec in enumerate(reader, start=2):
        cid, verdict = (rec.get("crop_id") or "").strip(), (rec.get("verdict") or "").strip()
        if cid.count("/") != 3:
            raise LabelingError(f"{p}:{line}: crop_id {cid!r} is not <session>/<take>/<frame>/<eye>")
        if verdict not in allowed:
            raise LabelingError(f"{p}:{line}: verdict {verdict!r} is not one of {sorted(allowed)}")
        if cid in seen:
            raise LabelingError(f"{p}:{line}: crop_id {cid} is labelled twice")
        seen.add(cid)
        rows.append((cid, verdict))
    if not rows:
        raise LabelingError(f"{p}: no hand labels")
    return rows


def _measurements(
    work_dir: Path, crop_ids: list[str], thresholds: Thresholds
) -> tuple[pa.Table, np.ndarray, list[str]]:
    """Measurement rows for ``crop_ids`` (in that order where found), their phone_pose_ok, unmatched ids."""
    wanted: dict[tuple[str, str], set[tuple[int, str]]] = {}
    for cid in crop_ids:
        s, t, fr, eye = cid.split("/")
        try:
            wanted.setdefault((s, t), set()).add((int(fr), eye))
        except ValueError:
            continue
    takes = source.read_takes(work_dir).to_pylist()
    pose_ok = {(r["session_id"], r["take_id"]): bool(r["phone_pose_ok"]) for r in takes}
    shards = {(s, t): p for s, t, p in source.crop_shards(work_dir)}
    cols = list(dict.fromkeys(["session_id", "take_id", "frame_index", "eye", *SHARD_COLUMNS]))
    parts, poses = [], []
    for key, frames in wanted.items():
        if key not in shards:
            continue
        # relative measures need the whole take: derive them before keeping the hand-labelled crops
        tab = with_take_measures(source.read_crops(shards[key], columns=cols), thresholds)
        ids = pc.binary_join_element_wise(
            pa.repeat(pa.scalar(key[0]), tab.num_rows),
            tab.column("take_id"),
            tab.column("frame_index").cast(pa.string()),
            tab.column("eye"),
            "/",
        )
        tab = tab.append_column("crop_id", ids)
        mask = [(int(f), e) in frames for f, e in zip(tab["frame_index"].to_pylist(), tab["eye"].to_pylist())]
        tab = tab.filter(pa.array(mask))
        parts.append(tab)
        poses.append(np.full(tab.num_rows, pose_ok.get(key, False)))
    if not parts:
        return pa.table({"crop_id": pa.array([], pa.string())}), np.zeros(0, bool), list(crop_ids)
    table = pa.concat_tables(parts)
    found = set(table["crop_id"].to_pylist())
    return table, np.concatenate(poses), [c for c in crop_ids if c not in found]


def _candidates(values: np.ndarray, current: float, kind: str, limit: int = MAX_CANDIDATES) -> list[float]:
    """Thresholds worth trying: midpoints between measured values, the current one, and 'never fires'."""
    v = np.unique(values[np.isfinite(values)])
    mids = (v[:-1] + v[1:]) / 2 if len(v) > 1 else v
    if len(mids) > limit:
        mids = np.quantile(mids, np.linspace(0, 1, limit))
    off = (
        (float(v.min()) / 2 if len(v) and v.min() > 0 else 1e-6)
        if kind == "min"
        else (float(v.max()) * 2 + 1 if len(v) else 1e6)
    )
    return sorted({float(current), off, *(float(m) for m in mids if m > 0)})


def _precision_recall(pred: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    tp = float((pred & truth).sum())
    p = tp / pred.sum() if pred.sum() else float("nan")
    r = tp / truth.sum() if truth.sum() else float("nan")
    return p, r


def calibrate(
    work_dir: Path | str,
    hand_csv: Path | str,
    protocol: Protocol | None = None,
    overrides: Mapping[str, float] | None = None,
) -> Calibration:
    """Fit validity thresholds to the hand labels in ``hand_csv`` for crops of ``work_dir``.

    Starts from the thresholds labelling would use (``protocol`` or the one the takes name, with
    ``overrides``); the result's ``overrides`` hold every threshold that changed, ready for ``--set``.
    """
    work = Path(work_dir)
    thresholds = _starting_thresholds(work, protocol, overrides)
    hand = read_hand_labels(hand_csv)
    table, pose_ok, unmatched = _measurements(work, [c for c, _ in hand], thresholds)
    if table.num_rows == 0:
        raise LabelingError(f"{hand_csv}: none of its {len(hand)} crop ids is in {work}")
    verdict_of = dict(hand)
    verdicts = np.array([verdict_of[c] for c in table["crop_id"].to_pylist()], dtype=object)
    idx = {r: i for i, r in enumerate(REASONS)}

    def flags(thr: Thresholds) -> np.ndarray:
        return score_crops(table, thr, phone_pose_ok=pose_ok).flags

    start = thresholds
    current = dict(thresholds.values)

    def judged(reason: str) -> tuple[np.ndarray, np.ndarray]:
        """Crops that say something about ``reason`` and, among them, its positives.

        Judged valid: negative. Judged a reason that ``reason`` would hide (a person names the root cause,
        so a crop judged blurred was not judged closed): negative too. Any other verdict: no evidence.
        """
        neg = (verdicts == "valid") | np.isin(verdicts, list(MASKS.get(reason, ())))
        rel = (verdicts == reason) | neg
        return rel, verdicts[rel] == reason

    for _ in range(2):  # a second pass settles reasons that hide one another (closed eye, blur)
        for reason in REASONS:
            keys = REASON_THRESHOLDS[reason]
            rel, truth = judged(reason)
            if not keys or truth.sum() == 0:
                continue
            grids = [
                _candidates(
                    table[THRESHOLD_MEASUREMENT[k]].cast(pa.float64()).to_numpy(zero_copy_only=False)[rel],
                    current[k],
                    "min" if k.endswith("_min") or k.endswith("_min_px") else "max",
                    # a reason with three thresholds tries fewer values of each: the grid stays ~24^2
                    max(4, int(MAX_CANDIDATES ** (2 / len(keys)))),
                )
                for k in keys
            ]
            best: tuple[float, float, tuple[float, ...]] | None = None
            for combo in itertools.product(*grids):
                trial = Thresholds({**current, **dict(zip(keys, combo))})
                p, r = _precision_recall(flags(trial)[rel, idx[reason]], truth)
                f1 = 0.0 if not (p + r) or math.isnan(p) else 2 * p * r / (p + r)
                dist = sum(abs(math.log(c / current[k])) for k, c in zip(keys, combo))
                if best is None or (f1, -dist) > (best[0], -best[1]):
                    best = (f1, dist, combo)
            assert best is not None
            current.update(dict(zip(keys, best[2])))

    fits: list[ReasonFit] = []
    before_flags, after_flags = flags(start), flags(Thresholds(current))
    for reason in REASONS:
        rel, truth = judged(reason)
        if truth.sum():
            fits.append(
                ReasonFit(
                    reason,
                    int(truth.sum()),
                    int((~truth).sum()),
                    _precision_recall(before_flags[rel, idx[reason]], truth),
                    _precision_recall(after_flags[rel, idx[reason]], truth),
                    {k: current[k] for k in REASON_THRESHOLDS[reason]},
                )
            )
    fitted = Thresholds(current)
    is_valid = verdicts == "valid"
    acc_before = float((~flags(start).any(axis=1) == is_valid).mean())
    acc_after = float((~flags(fitted).any(axis=1) == is_valid).mean())
    changed = {k: v for k, v in current.items() if v != start.values.get(k)}
    return Calibration(changed, fits, table.num_rows, acc_before, acc_after, unmatched)


def _starting_thresholds(
    work: Path, protocol: Protocol | None, overrides: Mapping[str, float] | None
) -> Thresholds:
    if protocol is None:
        takes = source.read_takes(work).to_pylist()
        if not takes:
            raise LabelingError(f"{work}: no ingested takes to calibrate on")
        refs = sorted({str(t["protocol"]) for t in takes})
        if len(refs) > 1:
            log.warning("takes name several protocols %s; calibrating from %s", refs, refs[0])
        protocol = ProtocolCache().for_take(next(t for t in takes if t["protocol"] == refs[0]))
    return thresholds_from_protocol(protocol, overrides)
