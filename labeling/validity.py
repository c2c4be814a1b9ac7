"""Validity of eye crops: a score and a decision per reason, from capture's measurements and thresholds.

Scores: every reason r in :data:`labeling.schema.REASONS` gets ``score_r`` in [0, 1], higher meaning "more
clearly this problem". A measured quantity ``m`` with a threshold ``t`` is mapped scale-free so that the
score is exactly 0.5 at the threshold:

* a ``*_max`` threshold (too much is bad): ``m / (m + t)``
* a ``*_min`` threshold (too little is bad): ``t / (m + t)``

A reason whose evidence is a flag (no face, eye out of frame, phone pose unknown) scores 0 or 1. A reason
fed by two measurements (blur: sharpness and motion blur) takes the larger score. So every reason is set
exactly when its score exceeds 0.5, and scores of different reasons are comparable.

Reasons name root causes. A crop without a face cannot show an eye; an eye out of frame has no crop to
measure; a closed eye hides its spot (and its sharpness is the lid's). Those consequences (:data:`MASKS`) are not listed as reasons of
their own, though their scores are kept, so a filter can still be re-derived from the scores.

Everything is vectorised over the rows of an Arrow table or a mapping of numpy arrays; one crop's
measurements (a dict of scalars) go through the same code.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from labeling import LabelingError
from labeling.schema import REASONS

# Bump when a score's definition changes: it is part of the thresholds hash, so old labels are redone.
# 4: an eye narrower than it usually is in its take does not judge the frame's blur; spot_area_rel
# 5: the absolute sharpness floor yields to the take-relative blur in a take that is usually sharp;
#    spot_hidden needs the spot shrunk as well (the phone's reflection splits a clean spot)
# 6: a narrowed eye whose partner is closed on that frame is closing too (a blink; reverted in 8)
# 7: a spot far from its eye's usual place in the take is not the spot
# 8: no blink partner (it flagged open eyes beside a lowered lid on held-out seeds)
# 9: the reference sharpness is the eye's median within REFERENCE_WINDOW_S, not over the whole take
# 10: that window counted in frames (the same at a constant rate, its ends exact)
# 11: a spot far from its eye's usual place is spot_missing too (what was found is not the spot)
# 12: a spot at LID_CLEAR_AREA_REL of its usual size or more is not under the lid where the eye's spot is
#     usually clear of it (spot_lid_take)
# 13: an eye on a blink's edge does not speak for its frame's sharpness (BLINK_EDGE_S); a frame no eye
#     speaks for is not judged against the floor in a usually sharp take
# 14: a well resolved spot is occluded under a higher share of its usual area (RESOLVED_SPOT_PX)
# 15: RESOLVED_SPOT_PX 40 -> 50
# 16: ... only where the eye's spot area is steady over the take (STEADY_SPOT_AREA_MIN, spot_area_steady)
# 17: a narrowed eye's directional contrast is not judged where the frame's other eye finds it sharp
# 18: the take-relative sharpness is also judged against the steady frames just before or after a crop
#     (REFERENCE_SIDES)
SCORING_VERSION = 18

# Which thresholds feed each reason (names are protocols.loader.VALIDITY_KEYS); calibration fits these.
REASON_THRESHOLDS: dict[str, tuple[str, ...]] = {
    "motion_blur": ("sharpness_min", "sharpness_rel_min"),
    "eye_closed": ("openness_min",),
    "spot_missing": ("spot_area_min_px",),
    "spot_occluded": ("spot_occluded_max", "spot_edge_cut_max", "spot_hidden_max", "spot_area_rel_min"),
    "overexposed": ("exposure_over_max",),
    "underexposed": ("exposure_under_max",),
    "no_face": ("face_score_min",),
    "eye_out_of_frame": (),
    "phone_pose_unknown": (),
}

# A reason on the left hides the reasons on the right: they follow from it and are not causes of their own.
MASKS: dict[str, tuple[str, ...]] = {
    "no_face": tuple(r for r in REASONS if r not in ("no_face", "phone_pose_unknown")),
    "eye_out_of_frame": tuple(
        r for r in REASONS if r not in ("no_face", "eye_out_of_frame", "phone_pose_unknown")
    ),
    # A closed eye shows no cornea: its spot is hidden and its sharpness is the moving lid's, not the eye's.
    "eye_closed": ("spot_missing", "spot_occluded", "motion_blur"),
    # A blur smears the spot into the iris: its contrast (spot_missing) and outline (spot_occluded) go too.
    "motion_blur": ("spot_missing", "spot_occluded"),
}

# Inputs of with_take_measures (CROP_SCHEMA names).
TAKE_MEASURE_COLUMNS = (
    "frame_index",
    "eye",
    "eye_in_frame",
    "openness",
    "sharpness",
    "time_s",
    "edge_steepness",
    "spot_present",
    "spot_area_px",
    "spot_cx_px",
    "spot_cy_px",
    "iris_radius_px",
    "crop_px",
)
# Derived per take by :func:`with_take_measures` (not CROP_SCHEMA columns): see its docstring.
TAKE_RELATIVE_SHARPNESS = "sharpness_rel"
TAKE_SPOT_SHARE = "spot_share"
TAKE_SPOT_AREA = "spot_area_rel"
TAKE_SHARPNESS = "sharpness_take"
TAKE_SPOT_MOVED = "spot_moved_radii"
TAKE_SPOT_LID = "spot_lid_take"
TAKE_SPOT_USUAL = "spot_usual_px"
TAKE_SPOT_STEADY = "spot_area_steady"
TAKE_DERIVED_COLUMNS = (
    TAKE_RELATIVE_SHARPNESS,
    TAKE_SPOT_SHARE,
    TAKE_SPOT_AREA,
    TAKE_SHARPNESS,
    TAKE_SPOT_MOVED,
    TAKE_SPOT_LID,
    TAKE_SPOT_USUAL,
    TAKE_SPOT_STEADY,
)
# The spot's place on the cornea is fixed by the take's pose and field, and the subject looks at the phone
# throughout: a "spot" this far (limbus radii) from where the eye's spot usually lies in the take is a
# bright patch of iris, sclera or lid the search found because something hides the spot (simulated clean
# spots stay within 0.6 of their usual place, the locator's wander included).
SPOT_MOVED_RADII = 0.8
# the spot as the take shows it where nothing hides it: this percentile of an eye's spot areas (occluders
# and lids only ever shrink a spot, and at most a few crops of a take grow one with a bright neighbour)
USUAL_SPOT_AREA_PCT = 75.0
# ... over the crops whose spot lies this close (limbus radii) to where the eye's spot usually is: a bright
# patch of sclera or lid found where a lock hides the spot is elsewhere, and often bigger than the spot
USUAL_SPOT_PLACE_RADII = 0.5
USUAL_SPOT_SHARE = 0.2  # a spot seen on at least this share of an eye's open crops exists for the take's pose
# A spot in pieces (spot_hidden) is occluded only if its pieces are also this much smaller than the eye's
# usual spot (spot_area_rel): the phone's dark reflection splits a clean spot into pieces without taking its
# light away (simulated takes whose phone covers a quarter to a third of the spot: spot_hidden 0.7-0.85 on
# 10-45 % of clean frames, at 1.0-1.7 of the usual area), while a strand or lid that cuts it takes area
# with it (0.4-0.8 of the usual area). Where the take gives no usual area, the pieces decide alone.
SPLIT_SPOT_AREA_REL = 0.8
# ... and such a spot split wide apart (spot_hidden over this: 0.7-0.85 on those clean frames) reads as cut
# by the cornea's edge too (spot_edge_cut 0.4-0.43 there): its edge cut does not count either
PHONE_SPLIT_HIDDEN = 0.7
# A spot this close to its eye's usual area (spot_area_rel), of an eye whose spot is usually clear of the lid
# in the take (spot_lid_take), is not under the lid: the locator drew the lid through it
LID_CLEAR_AREA_REL = 0.7
# An eye whose usual spot (spot_usual_px) covers at least this many frame pixels keeps its clean spots'
# area within a few per cent, and a spot under spot_area_rel_min + RESOLVED_SPOT_AREA_REL_MARGIN of it is
# occluded: on simulated seeds 111-120 (4K, 1080p) and the paper protocol's 131-135, 1 clean spot of 50
# frame px and more in 25,616 read under 0.6 of the usual, while spots 35-45 % hidden kept
# 0.5-0.6 of it (25 of the 39 spot_occluded misses at 4K). A smaller spot moves by whole pixels, and the
# phone's reflection can cut it into pieces of which the search keeps one: clean 1080p spots of 25-30 px
# read 0.52-0.58 on one take-eye for whole gaze periods, and the paper protocol's 43-45 px ones down to
# 0.51 (chosen at 40 on seeds 111-120, whose 756 clean 1080p crops of 40-60 px all kept 0.6; moved to 50
# on the paper protocol's 8 false positives at 43-45 px).
RESOLVED_SPOT_PX = 50.0
RESOLVED_SPOT_AREA_REL_MARGIN = 0.1
# ... where the take shows that steadiness: the eye's median spot area over its judged crops is at least
# this share of its usual (upper-quartile) area (spot_area_steady). A spot's measured area also depends on
# what lies under it: the half-way threshold from the iris's level reaches further into a spot's blurred
# edge over the iris than over the dark pupil, and on one take-eye of the paper protocol's fresh seeds
# 136-140 a clean 59-64 px spot read 55 px where it lay on the pupil and 97-118 where it lay on the iris
# (median 0.65 of the usual): 58 spot_occluded false positives. The take-eyes whose occlusions the margin
# catches read 0.85-0.99 on every simulated set; the two with false positives 0.65 and 0.67.
STEADY_SPOT_AREA_MIN = 0.8
# Thresholds that shape the derived measures but are not compared with a measurement of their own.
DERIVATION_THRESHOLDS = ("blur_openness_min", "blur_openness_rel_min", "motion_blur_max")

# Crop measurements the scores read (CROP_SCHEMA names, and the derived sharpness_rel); the take's
# phone_pose_ok joins them per row.
MEASUREMENT_COLUMNS = (
    "face_found",
    "face_score",
    "eye_in_frame",
    "openness",
    "sharpness",
    "motion_blur",
    "exposure_over",
    "exposure_under",
    "spot_present",
    "spot_area_px",
    "spot_under_lid",
    "spot_edge_cut",
    "spot_hidden",
    *TAKE_DERIVED_COLUMNS,
)


@dataclass(frozen=True)
class Thresholds:
    """Validated validity thresholds (protocol values with overrides) and their hash."""

    values: Mapping[str, float]

    def __post_init__(self) -> None:
        needed = {k for keys in REASON_THRESHOLDS.values() for k in keys} | set(DERIVATION_THRESHOLDS)
        missing = sorted(needed - set(self.values))
        if missing:
            raise LabelingError(f"validity thresholds missing: {missing} (have {sorted(self.values)})")
        for name, value in self.values.items():
            if not np.isfinite(value) or value <= 0:
                raise LabelingError(f"validity threshold {name} must be a positive number, found {value!r}")

    def __getitem__(self, name: str) -> float:
        # Measurements are stored as float32: compare in float32 too, so a value equal to its threshold
        # is on the same side whether it came from a file or from memory.
        return float(np.float32(self.values[name]))

    @property
    def sha256(self) -> str:
        """Hash of the thresholds and the scoring version: labels made with another hash are stale."""
        doc = {
            "scoring_version": SCORING_VERSION,
            "thresholds": {k: float(v) for k, v in self.values.items()},
        }
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()

    def with_overrides(self, overrides: Mapping[str, float]) -> Thresholds:
        return Thresholds({**self.values, **{k: float(v) for k, v in overrides.items()}})


def thresholds_from_protocol(protocol: Any, overrides: Mapping[str, float] | None = None) -> Thresholds:
    """The protocol's ``validity:`` table with ``overrides`` (``--set name=value``) applied.

    An override for a name the protocol loader does not know is a typo and raises :class:`LabelingError`.
    """
    from protocols.loader import VALIDITY_KEYS

    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - VALIDITY_KEYS)
    if unknown:
        raise LabelingError(
            f"unknown validity threshold(s) {unknown}; known ones are {sorted(VALIDITY_KEYS)}"
        )
    return Thresholds(dict(protocol.validity)).with_overrides(overrides)


def parse_overrides(items: list[str] | None) -> dict[str, float]:
    """``["motion_blur_max=0.5", ...]`` -> ``{"motion_blur_max": 0.5}``; raises on a malformed item."""
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise LabelingError(f"--set {item!r}: expected name=number, e.g. motion_blur_max=0.5") from None
    return out


@dataclass(frozen=True)
class Validity:
    """Per-crop scores and decisions for n crops: ``scores[r]`` float32 (n,), ``flags`` bool (n, len(REASONS))."""

    scores: Mapping[str, np.ndarray]
    flags: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """bool (n,): no reason set."""
        return np.asarray(~self.flags.any(axis=1), dtype=bool)

    def reasons_array(self) -> pa.ListArray:
        """The ``reasons`` column: for each crop the names of its reasons, in REASONS order."""
        _, cols = np.nonzero(self.flags)  # row-major, so cols come grouped by crop
        offsets = np.zeros(len(self.flags) + 1, dtype=np.int32)
        np.cumsum(self.flags.sum(axis=1), out=offsets[1:])
        names = np.asarray(REASONS, dtype=object)[cols]
        return pa.ListArray.from_arrays(pa.array(offsets), pa.array(names, type=pa.string()))

    def reasons_of(self, i: int) -> list[str]:
        return [r for r, f in zip(REASONS, self.flags[i]) if f]


def _column(data: Mapping[str, Any] | pa.Table, name: str, n: int) -> np.ndarray:
    """A float64 column with nulls as NaN (booleans as 0/1); NaN everywhere when the column is absent."""
    if isinstance(data, pa.Table):
        if name not in data.column_names:
            return np.full(n, np.nan)
        col = data.column(name)
        if pa.types.is_boolean(col.type):
            col = col.cast(pa.int8())
        return col.cast(pa.float64()).to_numpy(zero_copy_only=False).astype(np.float64, copy=False)
    if name not in data:
        return np.full(n, np.nan)
    arr = np.asarray(data[name], dtype=object).reshape(-1)
    return np.array([np.nan if v is None else float(v) for v in arr], dtype=np.float64)


def _rows(data: Mapping[str, Any] | pa.Table) -> int:
    if isinstance(data, pa.Table):
        return data.num_rows
    for v in data.values():
        return int(np.asarray(v, dtype=object).reshape(-1).shape[0])
    return 0


def _max_score(m: np.ndarray, t: float) -> np.ndarray:
    """Too much is bad: 0.5 at the threshold, towards 1 above it; NaN (not measured) scores 0."""
    m = np.clip(m, 0.0, None)
    return np.where(np.isnan(m), 0.0, m / (m + t))


def _min_score(m: np.ndarray, t: float | np.ndarray) -> np.ndarray:
    """Too little is bad: 0.5 at the threshold, 1 at zero; NaN (not measured) scores 0."""
    m = np.clip(m, 0.0, None)
    return np.where(np.isnan(m), 0.0, t / (m + t))


def score_crops(
    data: Mapping[str, Any] | pa.Table, thresholds: Thresholds, phone_pose_ok: Any = True
) -> Validity:
    """Scores and reasons for every crop in ``data`` (CROP_SCHEMA measurement columns, n rows).

    ``phone_pose_ok``: a bool for all rows or a bool array (n,), from the take row. Missing columns and
    nulls count as "not measured": they never make a crop valid by themselves, because a crop whose spot
    was not measured is ``spot_missing``.
    """
    n = _rows(data)
    col = {name: _column(data, name, n) for name in MEASUREMENT_COLUMNS}
    t = thresholds
    s: dict[str, np.ndarray] = {}
    f: dict[str, np.ndarray] = {}

    face_found = col["face_found"] == 1
    s["no_face"] = np.where(face_found, _min_score(col["face_score"], t["face_score_min"]), 1.0)
    f["no_face"] = ~face_found | (col["face_score"] < t["face_score_min"])

    in_frame = col["eye_in_frame"] == 1
    s["eye_out_of_frame"] = np.where(in_frame, 0.0, 1.0)
    f["eye_out_of_frame"] = ~in_frame

    s["eye_closed"] = _min_score(col["openness"], t["openness_min"])
    f["eye_closed"] = col["openness"] < t["openness_min"]

    rel = col[TAKE_RELATIVE_SHARPNESS]
    # The absolute floor is for takes blurred throughout (the take-relative measure cannot see those). In a
    # take whose eye is usually above the floor, a frame the take-relative measure finds as sharp as usual
    # is not blurred: its low absolute sharpness is that eye's content (a lock of hair over the iris, a
    # narrowed eye), not a blur of the frame.
    # A frame on which no eye speaks (rel null: both narrowed, a blink on its way) shows too few edges of its
    # own for the floor as well: in a usually sharp take it is not judged (simulated narrowing eyes of sharp
    # 1080p takes read under sharpness_min: 9 of 40 motion_blur false positives on seeds 111-120).
    usually_sharp = col[TAKE_SHARPNESS] >= t["sharpness_min"]
    sharp_take = usually_sharp & ~(rel < t["sharpness_rel_min"])
    floor = np.where(sharp_take, np.nan, col["sharpness"])
    # An eye narrowed under blur_openness_min shows mostly its lids' long edges, one direction's: their
    # contrast across directions is no blur where the frame's other eye speaks for it and finds the frame
    # as sharp as usual (a lowered lid over the spot read 0.70-0.72 against motion_blur_max 0.7 on 35
    # crops of one paper-protocol take-eye, the other eye sharp)
    narrow_beside_sharp = (col["openness"] < t["blur_openness_min"]) & (rel >= t["sharpness_rel_min"])
    directional = np.where(narrow_beside_sharp, np.nan, col["motion_blur"])
    s["motion_blur"] = np.maximum.reduce(
        [
            _min_score(floor, t["sharpness_min"]),
            _max_score(directional, t["motion_blur_max"]),
            _min_score(rel, t["sharpness_rel_min"]),
        ]
    )
    f["motion_blur"] = (
        (floor < t["sharpness_min"]) | (directional > t["motion_blur_max"]) | (rel < t["sharpness_rel_min"])
    )

    present = col["spot_present"] == 1
    area = np.where(present, col["spot_area_px"], 0.0)
    area = np.where(np.isnan(area), 0.0, area)
    s["spot_missing"] = _min_score(area, t["spot_area_min_px"])
    f["spot_missing"] = area < t["spot_area_min_px"]

    # a spot well under the size this eye's spot has over the take: a strand or a lash hides most of it
    # and leaves one piece (spot_hidden sees only pieces cut apart)
    area_rel = np.where(present, col[TAKE_SPOT_AREA], np.nan)
    # pieces of a spot as big as the eye's usual spot: the phone's reflection split it, nothing hid it;
    # and where it split the spot wide apart, the pieces' outline is no measure of the cornea's edge
    whole = area_rel >= SPLIT_SPOT_AREA_REL
    pieces = np.where(whole, np.nan, col["spot_hidden"])
    edge_cut = np.where(whole & (col["spot_hidden"] > PHONE_SPLIT_HIDDEN), np.nan, col["spot_edge_cut"])
    # a spot at about its usual size, of an eye whose spot is usually clear of the lid in the take, lies on
    # the lid only as the locator drew the lid through it (clean simulated spots read 0.31-0.67 on the lid
    # at 0.74-1.2 of their usual area); a lid over the spot all take long (the usual area itself cut)
    # still counts
    lid_clear = (area_rel >= LID_CLEAR_AREA_REL) & (col[TAKE_SPOT_LID] <= t["spot_occluded_max"])
    under_lid = np.where(lid_clear, np.nan, col["spot_under_lid"])
    s["spot_occluded"] = np.maximum.reduce(
        [
            _max_score(under_lid, t["spot_occluded_max"]),
            _max_score(edge_cut, t["spot_edge_cut_max"]),
            _max_score(pieces, t["spot_hidden_max"]),
        ]
    )
    # a spot the frame resolves well keeps its area to within a few per cent where nothing hides it, so a
    # smaller share of it hidden already shows (RESOLVED_SPOT_PX)
    area_rel_min = np.where(
        (col[TAKE_SPOT_USUAL] >= RESOLVED_SPOT_PX) & (col[TAKE_SPOT_STEADY] >= STEADY_SPOT_AREA_MIN),
        t["spot_area_rel_min"] + RESOLVED_SPOT_AREA_REL_MARGIN,
        t["spot_area_rel_min"],
    )
    s["spot_occluded"] = np.maximum(s["spot_occluded"], _min_score(area_rel, area_rel_min))
    f["spot_occluded"] = (
        (under_lid > t["spot_occluded_max"])
        | (edge_cut > t["spot_edge_cut_max"])
        | (pieces > t["spot_hidden_max"])
        | (area_rel < area_rel_min)
    )
    # a spot this eye shows on most of the take's open crops cannot vanish by itself (pose and field are
    # fixed over a take): where it is missing, something hides it or it left the cornea
    hidden_away = ~present & (col[TAKE_SPOT_SHARE] >= USUAL_SPOT_SHARE)
    s["spot_occluded"] = np.where(
        hidden_away, np.maximum(s["spot_occluded"], col[TAKE_SPOT_SHARE]), s["spot_occluded"]
    )
    f["spot_occluded"] |= hidden_away
    # a spot found far from where this eye's spot lies all take long is something else: the spot is hidden
    moved_away = (
        present & (col[TAKE_SPOT_MOVED] > SPOT_MOVED_RADII) & (col[TAKE_SPOT_SHARE] >= USUAL_SPOT_SHARE)
    )
    moved_score = _max_score(col[TAKE_SPOT_MOVED], SPOT_MOVED_RADII)
    s["spot_occluded"] = np.where(moved_away, np.maximum(s["spot_occluded"], moved_score), s["spot_occluded"])
    f["spot_occluded"] |= moved_away
    # ... and what was found is not the spot: the spot itself is not found (at 4K a lock that hides the
    # whole spot left the search a patch of sclera or lid 124-130 px big, which read as present)
    s["spot_missing"] = np.where(moved_away, np.maximum(s["spot_missing"], moved_score), s["spot_missing"])
    f["spot_missing"] |= moved_away

    s["overexposed"] = _max_score(col["exposure_over"], t["exposure_over_max"])
    f["overexposed"] = col["exposure_over"] > t["exposure_over_max"]
    s["underexposed"] = _max_score(col["exposure_under"], t["exposure_under_max"])
    f["underexposed"] = col["exposure_under"] > t["exposure_under_max"]

    pose_ok = np.broadcast_to(np.asarray(phone_pose_ok, dtype=bool), (n,))
    s["phone_pose_unknown"] = np.where(pose_ok, 0.0, 1.0)
    f["phone_pose_unknown"] = ~pose_ok

    flags = np.stack([f[r] for r in REASONS], axis=1) if n else np.zeros((0, len(REASONS)), bool)
    idx = {r: i for i, r in enumerate(REASONS)}
    masked = flags.copy()
    for cause, hidden in MASKS.items():
        on = flags[:, idx[cause]]
        for r in hidden:
            masked[on, idx[r]] = False
    scores = {r: np.clip(s[r], 0.0, 1.0).astype(np.float32) for r in REASONS}
    return Validity(scores=scores, flags=masked)


# What labelling reads from a crop shard: the measurements and what with_take_measures derives from.
SHARD_COLUMNS = tuple(
    dict.fromkeys(
        [c for c in MEASUREMENT_COLUMNS if c not in TAKE_DERIVED_COLUMNS] + list(TAKE_MEASURE_COLUMNS)
    )
)

# A take's eye needs this many judged crops for its own reference sharpness (fewer: no relative measure).
MIN_REFERENCE_CROPS = 10
# ... and its reference is the median over its judged crops within this many seconds of the crop (the
# whole take's where the window holds fewer than MIN_REFERENCE_CROPS): the eyes' edges change with where
# they look (simulated gaze periods of 0.8 s read 0.74 of the take's median, all "blurred"), while a blur
# lasts 0.07-0.25 s, a small part of a 1 s window
REFERENCE_WINDOW_S = 0.5
# An eye this close in time (s) to one of its own crops too narrow to judge is on a blink's edge: its lids
# are moving and MediaPipe's lag behind them (simulated reopening eyes read 0.43-0.55 open where the truth
# has 0.49-0.63), so it shows fewer of its edges than the eye open (0.55-0.75 of its reference, which read
# as blurred on 12 of 14 motion_blur false positives on 4K seeds 111-120): it does not speak for the frame
BLINK_EDGE_S = 0.04
# The take-relative sharpness is the best of three: against the eye's frames within REFERENCE_WINDOW_S
# around the crop, and against those within it just before the crop and just after it (the crop included),
# each where it holds SIDE_MIN_CROPS judged crops and is steady: its lower quartile at least SIDE_STEADY_MIN
# of its upper one in every direction. A glance moves the iris under a lid and changes which edges the eye
# shows for as long as it lasts (the lateral limbus edges 0.55-0.7 of the steepness before it); against a
# window that holds more frames from before that step than after it (the take ends, a blink is left out)
# its first frames read as blurred: 52 of the paper protocol's 67 motion_blur false positives (seeds
# 136-140). A blur is a dip: a side that holds part of it is not steady, so it is still judged against the
# frames around it. Paper protocol 0.942/1.000 -> 0.976/0.996, 4K seeds 111-120 0.984/0.989 ->
# 0.995/0.989, 1080p 0.979/0.979 -> 1.000/0.979, dense stress 1.000/0.972 -> 1.000/0.970; SIDE_MIN_CROPS
# 7 or 10 (MIN_REFERENCE_CROPS) left 8 or 20 more false positives, and at 10 SIDE_STEADY_MIN 0.8 or 0.85
# missed 4 more blurred frames (docs/labeling.md, eleventh round).
REFERENCE_SIDES = {"around": (True, True), "before": (True, False), "after": (False, True)}
SIDE_STEADY_MIN = 0.9
SIDE_MIN_CROPS = 5


def with_take_measures(crops: pa.Table, thresholds: Thresholds) -> pa.Table:
    """``crops`` (one take's rows) with the derived columns ``sharpness_rel``, ``spot_share``,
    ``spot_area_rel``, ``sharpness_take``, ``spot_moved_radii``, ``spot_lid_take``, ``spot_usual_px`` and
    ``spot_area_steady`` appended (float32, null where not judged; ``spot_moved_radii``: see
    :data:`SPOT_MOVED_RADII`; ``spot_lid_take``: the eye's median ``spot_under_lid`` over its judged crops,
    see :data:`LID_CLEAR_AREA_REL`; ``spot_usual_px``: the eye's usual spot area in frame pixels, the one
    ``spot_area_rel`` divides by, see :data:`RESOLVED_SPOT_PX`; ``spot_area_steady``: the eye's median spot
    area over that usual area, see :data:`STEADY_SPOT_AREA_MIN`).

    ``sharpness_take``: the eye's median ``sharpness`` over its judged crops in the take (null with fewer
    than MIN_REFERENCE_CROPS, and where the eye has no take-relative reference: no ``edge_steepness``).
    Where it is at least ``sharpness_min`` the take is usually sharp, and the absolute floor
    ``sharpness_min`` does not flag a crop whose frame ``sharpness_rel`` finds as sharp as usual, nor one
    on a frame no eye speaks for (:func:`score_crops`): the floor is for takes blurred throughout.

    ``spot_share``: the share of this eye's judged crops (see below) in the take that show a spot; where
    it is over USUAL_SPOT_SHARE, a crop of that eye without a spot is ``spot_occluded`` as well as
    ``spot_missing`` (:func:`score_crops`).

    ``spot_area_rel``: a crop's spot area over its eye's usual spot area in the take, both in frame
    pixels (``spot_area_px`` times the crop's scale squared, from ``iris_radius_px`` and ``crop_px``:
    the locator's radius wavers, the spot does not). The usual area is the USUAL_SPOT_AREA_PCT
    percentile over the eye's judged crops that show a spot and are not blurred (``sharpness_rel`` not
    under ``sharpness_rel_min``), where the spot lies within USUAL_SPOT_PLACE_RADII of the median place
    (``spot_cx_px``, ``spot_cy_px``): an occluder only ever shrinks a spot, and a bright patch the
    search finds where a lock hides the spot lies elsewhere. Under ``spot_area_rel_min`` the
    crop is ``spot_occluded``: a strand or lash that hides most of the spot and leaves one piece. Null
    without a spot and for eyes with fewer than MIN_REFERENCE_CROPS such crops. It needs the take to
    show its spot clear on more than a quarter of its judged crops.

    An absolute sharpness does not carry across cameras, focus and eyes, so blur is also judged against
    the take itself: for each eye, the median of each of the four directional edge steepnesses
    (CROP_SCHEMA ``edge_steepness``) over its crops that can be judged (in frame, at least
    ``blur_openness_min`` open: a narrower eye shows too few edges of its own) within
    REFERENCE_WINDOW_S of the crop (``time_s``; over the whole take where the window holds fewer than
    MIN_REFERENCE_CROPS) is its reference: the edges change with where the eyes look. Per
    direction, the frame keeps the sharpest of its judged eyes' ratios to their references (a shake or a
    defocus blurs the whole frame, both eyes alike, while a strand or a lid over one eye only takes away
    that eye's edges; and a frame's open eye speaks for a narrow one), and the most blurred direction is
    taken; an eye speaks for its frame only at ``blur_openness_rel_min`` of its median openness over the
    take or more (a blink on its way narrows both eyes at once and takes their lids' edges away: on
    such a frame no eye speaks): ``sharpness_rel = min over directions``, about 1 on a frame as sharp as
    the take usually is, well under 1 across a blur. That against the window around the crop, and
    against the window's half before it and its half after it where those are steady: the best of the
    three (REFERENCE_SIDES; a glance changes the eye's edges for as long as it lasts, a blur is a dip).
    Null on frames where no eye speaks, for eyes with fewer than MIN_REFERENCE_CROPS judged crops, and
    when the shard has no ``edge_steepness`` (ingested before it existed). So a take that is blurred
    throughout is caught only by the absolute ``sharpness_min``.
    """
    n = crops.num_rows
    out = np.full(n, np.nan)
    share = np.full(n, np.nan)
    sharp_take = np.full(n, np.nan)
    eye = np.asarray(crops.column("eye").to_numpy(zero_copy_only=False), object) if n else np.zeros(0, object)
    open_ = _column(crops, "openness", n)
    # crops that can be judged at all: in frame and open enough to show edges and a spot of their own
    can_judge = (_column(crops, "eye_in_frame", n) == 1) & (open_ >= thresholds["blur_openness_min"])
    if n and "spot_present" in crops.column_names:
        present = _column(crops, "spot_present", n) == 1
        for e in np.unique(eye):
            mine = can_judge & (eye == e)
            if mine.sum() >= MIN_REFERENCE_CROPS:
                share[eye == e] = present[mine].mean()
    if n and "sharpness" in crops.column_names:
        sharp_take = _per_eye_median(_column(crops, "sharpness", n), can_judge, eye)
    has_reference = np.zeros(n, bool)
    if n and "edge_steepness" in crops.column_names:
        steep = _steepness_matrix(crops.column("edge_steepness"), n)
        frame = np.asarray(crops.column("frame_index").to_numpy(zero_copy_only=False), np.int64)
        when = _column(crops, "time_s", n) if "time_s" in crops.column_names else frame / 30.0
        judged = can_judge & np.isfinite(steep).all(axis=1) & (steep > 0).all(axis=1)
        # one set of log ratios per reference: around the crop, and its steady halves (REFERENCE_SIDES)
        logs = {side: np.full((n, 4), np.nan) for side in REFERENCE_SIDES}
        for e in np.unique(eye):
            mine = judged & (eye == e)
            if mine.sum() >= MIN_REFERENCE_CROPS:
                has_reference[eye == e] = True
                # an eye narrower than it usually is in the take (a blink on its way, a lowered lid) shows
                # fewer of its edges: it does not speak for the frame's sharpness
                usual = (eye == e) & (open_ >= thresholds["blur_openness_rel_min"] * np.median(open_[mine]))
                speaks = mine & usual & ~_near_narrow(open_, when, eye == e, thresholds["blur_openness_min"])
                for side, ref in _local_references(steep, mine, frame, when).items():
                    logs[side][speaks] = np.log(steep[speaks] / ref[speaks])
        frames, inverse = np.unique(frame, return_inverse=True)
        sided = []
        for side_logs in logs.values():
            have = np.isfinite(side_logs[:, 0])
            per_frame = np.full((len(frames), 4), -np.inf)
            np.maximum.at(per_frame, inverse[have], side_logs[have])
            per_frame[~np.isfinite(per_frame)] = np.nan
            sided.append(per_frame.min(axis=1))
        out = np.exp(np.fmax.reduce(sided))[inverse]
    # "usually sharp" lets the floor yield to the take-relative measure: an eye without one keeps the floor
    sharp_take[~has_reference] = np.nan
    area_rel, moved, usual, steady = _spot_area_rel(crops, thresholds, out, eye, can_judge)
    lid_take = np.full(n, np.nan)
    if n and "spot_under_lid" in crops.column_names:
        lid_take = _per_eye_median(_column(crops, "spot_under_lid", n), can_judge, eye)
    for name, values in (
        (TAKE_RELATIVE_SHARPNESS, out),
        (TAKE_SPOT_SHARE, share),
        (TAKE_SPOT_AREA, area_rel),
        (TAKE_SHARPNESS, sharp_take),
        (TAKE_SPOT_MOVED, moved),
        (TAKE_SPOT_LID, lid_take),
        (TAKE_SPOT_USUAL, usual),
        (TAKE_SPOT_STEADY, steady),
    ):
        if name in crops.column_names:
            crops = crops.drop_columns([name])
        crops = crops.append_column(
            name, pa.array(values.astype(np.float32), type=pa.float32(), from_pandas=True)
        )
    return crops


def _near_narrow(openness: np.ndarray, when: np.ndarray, mine: np.ndarray, narrow: float) -> np.ndarray:
    """Rows of ``mine`` within BLINK_EDGE_S of a row of ``mine`` under ``narrow`` open (that row included)."""
    out = np.zeros(len(openness), bool)
    times = np.sort(when[mine & (openness < narrow)])
    if not times.size:
        return out
    t = when[mine]
    i = np.searchsorted(times, t)
    before = np.abs(t - times[np.clip(i - 1, 0, times.size - 1)])
    after = np.abs(times[np.clip(i, 0, times.size - 1)] - t)
    out[mine] = np.minimum(before, after) <= BLINK_EDGE_S
    return out


def _per_eye_median(values: np.ndarray, judged: np.ndarray, eye: np.ndarray) -> np.ndarray:
    """Each row's eye's median of ``values`` over its judged rows with a value (NaN for an eye with fewer
    than MIN_REFERENCE_CROPS of them)."""
    out = np.full(len(values), np.nan)
    for e in np.unique(eye):
        mine = judged & (eye == e) & np.isfinite(values)
        if mine.sum() >= MIN_REFERENCE_CROPS:
            out[eye == e] = np.median(values[mine])
    return out


def _spot_area_rel(
    crops: pa.Table, thresholds: Thresholds, sharpness_rel: np.ndarray, eye: np.ndarray, can_judge: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each crop's spot area over its eye's usual spot area in the take, its spot's distance from
    where the eye's spot usually lies (limbus radii), that usual area (frame pixels), and the eye's median
    spot area over it, see :func:`with_take_measures`; ``eye`` and ``can_judge`` (in frame, open enough)
    are that function's, per crop."""
    n = crops.num_rows
    out = np.full(n, np.nan)
    moved = np.full(n, np.nan)
    usual_px = np.full(n, np.nan)
    steady = np.full(n, np.nan)
    need = ("spot_present", "spot_area_px", "iris_radius_px", "crop_px", "spot_cx_px", "spot_cy_px")
    if not n or any(c not in crops.column_names for c in need):
        return out, moved, usual_px, steady
    from capture import CROP_IRIS_RADII

    # in frame pixels: the crop's scale follows the locator's iris radius, which wavers from frame to
    # frame, while the spot on the cornea does not
    crop_px = _column(crops, "crop_px", n)
    frame_px = (CROP_IRIS_RADII * _column(crops, "iris_radius_px", n) / crop_px) ** 2
    area = _column(crops, "spot_area_px", n) * frame_px
    present = (_column(crops, "spot_present", n) == 1) & np.isfinite(area) & (area > 0)
    # a blur smears the spot out: not its size
    judged = present & can_judge & ~(sharpness_rel < thresholds["sharpness_rel_min"])
    # where the spot lies, in limbus radii from the crop's centre
    radius = crop_px / CROP_IRIS_RADII
    dx = (_column(crops, "spot_cx_px", n) - (crop_px - 1) / 2) / radius
    dy = (_column(crops, "spot_cy_px", n) - (crop_px - 1) / 2) / radius
    for e in np.unique(eye):
        mine = judged & (eye == e)
        here = present & (eye == e)
        if mine.sum() >= MIN_REFERENCE_CROPS:
            off = np.hypot(dx - np.nanmedian(dx[mine]), dy - np.nanmedian(dy[mine]))
            moved[here] = off[here]
            mine &= ~(off > USUAL_SPOT_PLACE_RADII)
        if mine.sum() >= MIN_REFERENCE_CROPS:
            usual = float(np.percentile(area[mine], USUAL_SPOT_AREA_PCT))
            out[here] = area[here] / usual
            usual_px[eye == e] = usual
            steady[eye == e] = float(np.median(area[mine])) / usual
    return out, moved, usual_px, steady


def _local_references(
    steep: np.ndarray, mine: np.ndarray, frame: np.ndarray, when: np.ndarray
) -> dict[str, np.ndarray]:
    """Per REFERENCE_SIDES window, (n, 4): for each of ``mine`` (one eye's judged crops), the median edge
    steepness of ``mine`` within REFERENCE_WINDOW_S of it (in frames, at the take's frame rate from
    ``when``) on that window's sides (the crop itself included). Around the crop: the median over all of
    ``mine`` where the window holds fewer than MIN_REFERENCE_CROPS, and for the other rows. One side
    only: NaN there instead, and NaN where that side is not steady (its lower quartile under
    SIDE_STEADY_MIN of its upper one in any direction)."""
    refs = {}
    for side, (before, after) in REFERENCE_SIDES.items():
        if before and after:
            refs[side] = np.broadcast_to(np.median(steep[mine], axis=0), steep.shape).copy()
        else:
            refs[side] = np.full(steep.shape, np.nan)
    f = frame[mine]
    order = np.argsort(f, kind="stable")
    step = np.diff(f[order])
    gaps = np.diff(when[mine][order])[step > 0] / step[step > 0]
    frame_s = float(np.median(gaps)) if gaps.size else 0.0
    if not frame_s > 0:
        return refs
    w = int(round(REFERENCE_WINDOW_S / frame_s + 1e-6))
    f0 = int(f.min())
    grid = np.full((int(f.max()) - f0 + 1 + 2 * w, 4), np.nan)  # one row per frame, NaN where not judged
    grid[f - f0 + w] = steep[mine]
    rows = np.nonzero(mine)[0]
    for side, (before, after) in REFERENCE_SIDES.items():
        # each crop's window (2w + 1 frames, or w + 1 on one side), sorted per direction with the NaNs
        # last: the median is the middle of its finite values
        lead, trail = (w if before else 0), (w if after else 0)
        windows = np.lib.stride_tricks.sliding_window_view(grid, lead + trail + 1, axis=0)
        near = np.sort(windows[f - f0 + w - lead], axis=2)
        count = np.isfinite(near[:, 0, :]).sum(axis=1)

        def rank(k: np.ndarray, near: np.ndarray = near) -> np.ndarray:
            return np.take_along_axis(near, np.repeat(k[:, None, None], 4, axis=1), axis=2)[:, :, 0]

        lo, hi = rank((count - 1) // 2), rank(count // 2)
        if before and after:
            enough = count >= MIN_REFERENCE_CROPS
        else:
            last = np.maximum(count - 1, 0)
            quartile_1, quartile_3 = (
                rank(np.round(0.25 * last).astype(int)),
                rank(np.round(0.75 * last).astype(int)),
            )
            enough = (count >= SIDE_MIN_CROPS) & (quartile_1 >= SIDE_STEADY_MIN * quartile_3).all(axis=1)
        refs[side][rows[enough]] = ((lo + hi) / 2)[enough]
    return refs


def _steepness_matrix(col: pa.ChunkedArray | pa.Array, n: int) -> np.ndarray:
    """(n, 4) float64 of a list<float32>[4] column, NaN rows where null."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if not isinstance(arr, pa.FixedSizeListArray) or arr.type.list_size != 4:
        out = np.full((n, 4), np.nan)
        for i, v in enumerate(arr.to_pylist()):
            if v is not None and len(v) == 4 and None not in v:
                out[i] = v
        return out
    child = arr.values.slice(arr.offset * 4, n * 4).cast(pa.float64())
    out = np.asarray(child.to_numpy(zero_copy_only=False), np.float64).reshape(n, 4).copy()
    out[~np.asarray(arr.is_valid().to_numpy(zero_copy_only=False), bool)] = np.nan
    return out
