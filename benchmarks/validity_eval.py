"""Precision and recall of every validity reason on simulated sessions with injected problems.

For each seed: ``ciskit simulate`` (blur, blinks and occlusions at known frames), real ``ciskit ingest``,
``ciskit label``; then every label row is joined with the simulator's truth sidecar on (take, frame, eye)
and each reason's decision is compared with what the truth says. Prints one table per seed and one
pooled over the seeds; ``--check`` exits 1 when a reason with positives is under ``--target``.

Truth per reason (``truth`` columns of capture.simulate.take.TRUTH_SCHEMA). A reason is decided against a
threshold, so frames right at the threshold in the truth are "don't care" (neither positive nor negative);
the bands are printed with the table:

* motion_blur: positive inside an injected blur at least BLUR_MIN_RADII iris radii long; negative outside
  any blur.
* eye_closed: positive when the truth openness is below OPEN_POS, negative above OPEN_NEG.
* spot_occluded: positive when OCC_POS..MISSING_OCC of the spot is hidden (lids, lashes, hair), negative
  under OCC_NEG; only on clearly open eyes (a closed eye is eye_closed's).
* spot_missing: positive when at least MISSING_OCC of the spot is hidden, or the whole spot is smaller than
  SPOT_MIN_FRAME_PX frame pixels; negative when under half is hidden and it is at least twice that size;
  only on clearly open eyes. Both spot reasons are don't care inside an injected blur (any length): the
  blur smears the spot, so the truth's spot is not what the frame shows, labelling names the blur as the
  cause and masks the spot reasons, and a missed blur counts as motion_blur's miss (once, not three
  times). The simulator's positives are mostly its "lock" occlusions (a lock of hair
  wide enough to hide the whole spot) and lids lowered over the whole spot.
* crops the eye locator centred more than LOCATOR_MAX_RADII iris radii off the true iris show neither
  the truth's spot nor its iris: don't care for every reason but eye_closed, eye_out_of_frame and the
  phone pose (counted and printed per seed; the locator is capture.eyes'). Crops of an eye in frame that
  the locator did not find at all (no face found: labelled ``no_face``, whose false positives count)
  have no crop and no openness: don't care for eye_closed too. At the paper protocol's 60 degree pose
  takes MediaPipe finds no face, the truth's spot has left the cornea, and these crops were counted
  as spot_missing misses before (9,894 of 9,937 on seeds 131-135).
* a second pooled table counts only crops centred within LOCATOR_GOOD_RADII of the true iris (the rest
  don't care): the measurements where the locator did its job. Between the two bands the search disc
  holds sclera and lid, and the lid polylines, placed with the same error, cut through the iris or miss
  the margin, so a spot the lid cuts reads as clear and slivers below the misplaced lid are not searched.
* eye_out_of_frame: positive when the truth says the eye is out of frame.
* phone_pose_unknown: positive for every crop of a take whose AprilTag lies partly outside the simulated
  rear-camera photo (the truth record's tag corners), negative otherwise.
* the others (no_face, exposure) have no injected positives here: their false positives count.

Last, it prints capture.measure_crop's cost per crop on the real eye photo (:func:`measure_cost`).

Run nice: ``nice -n 10 .venv/bin/python benchmarks/validity_eval.py --seeds 1 2 3`` (the demo protocol's own
1920x1080, 2 s takes, 4 per seed: about a minute a seed here); ``--width 640 --height 360`` is faster but
too small for the spot and blur measurements. ``--rate default --duration-s 6`` simulates at the
simulator's own event rates (about 19 % of frames in an event, as in real takes) instead of the stress
test's 1 event/s of each kind, under which half the eye-frames lie inside an event and the take-relative
references (the take's median sharpness and usual spot) are least reliable. ``--subjects N`` simulates N subjects a seed, each with
its own iris colour and height (one subject's iris can hide what another's shows). ``--keep DIR --reuse --set name=value`` relabels kept runs.
``--errors N`` lists, per reason, the N take-eyes with the most false positives and negatives, with the
truth's medians over those crops (hidden share, phone hole, openness, spot size, the locator's error)
and what labelling said: where error analysis starts.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import io
import json
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from ciskit.cli import main as ciskit  # noqa: E402
from labeling import REASONS, label_work_dir, parse_overrides, read_labels  # noqa: E402

BLUR_MIN_RADII = 0.3
OPEN_POS, OPEN_NEG = 0.2, 0.5
OCC_POS, OCC_NEG = 0.35, 0.15
MISSING_OCC, MISSING_NEG_OCC = 0.95, 0.5
SPOT_MIN_FRAME_PX = 1.0
LOCATOR_MAX_RADII = 0.5  # a crop centred further than this from the true iris is the eye locator's miss
# crops centred this close to the true iris: the table of these shows the validity measures where the eye
# locator did its job (its lid polylines are as far off as its centre; both decide the spot reasons)
LOCATOR_GOOD_RADII = 0.25


@dataclass
class Counts:
    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0
    dont_care: int = 0

    def add(self, pred: np.ndarray, pos: np.ndarray, neg: np.ndarray) -> None:
        self.tp += int((pred & pos).sum())
        self.fn += int((~pred & pos).sum())
        self.fp += int((pred & neg).sum())
        self.tn += int((~pred & neg).sum())
        self.dont_care += int((~pos & ~neg).sum())

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else float("nan")

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else float("nan")


def tag_in_photo(record: dict, take_id: str) -> bool:
    """Whether the simulated AprilTag photo of ``take_id`` shows the whole tag (truth.json)."""
    cam = record["rear_camera"]
    take = next(t for t in record["takes"] if t["take_id"] == take_id)
    return all(0 <= x < cam["width"] and 0 <= y < cam["height"] for x, y in take["apriltag"]["corners_px"])


def truth_classes(
    t: dict[str, np.ndarray], tag_seen: bool = True
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(positive, negative) masks per reason from truth columns (arrays of one length)."""
    n = len(t["frame_index"])
    in_frame = t["eye_in_frame"]
    openness = t["openness"]
    is_open = (openness > OPEN_NEG) & in_frame
    occ = t["occluded_fraction"]
    whole = t["spot_area_unoccluded_px"]
    blur_radii = t["blur_length_px"] / np.maximum(t["iris_radius_px"], 1e-9)
    missing = (occ >= MISSING_OCC) | (whole < SPOT_MIN_FRAME_PX)
    present = (occ < MISSING_NEG_OCC) & (whole >= 2 * SPOT_MIN_FRAME_PX)
    none = np.zeros(n, bool)
    # a crop the locator cut off the eye does not show the truth's spot or iris: don't care for those
    err = t.get("locator_err_radii", np.zeros(n))
    on_eye = err <= LOCATOR_MAX_RADII
    found = np.isfinite(err)  # the locator found this eye (inf: no face, no crop)
    in_frame = in_frame & on_eye
    is_open = is_open & on_eye
    # inside an injected blur the spot is smeared into the iris and the truth's spot (its area, its hidden
    # share) is not what the frame shows; labelling names the blur as the cause and hides the spot reasons
    # it implies (labeling.validity.MASKS), and a missed blur is motion_blur's false negative already
    spot_judged = is_open & ~t["motion_blur"]
    out = {
        "motion_blur": (
            t["motion_blur"] & (blur_radii >= BLUR_MIN_RADII) & in_frame,
            ~t["motion_blur"] & in_frame,
        ),
        "eye_closed": (
            (openness < OPEN_POS) & t["eye_in_frame"] & found,
            (openness > OPEN_NEG) & t["eye_in_frame"] & found,
        ),
        "spot_occluded": (spot_judged & (occ >= OCC_POS) & ~missing, spot_judged & (occ < OCC_NEG) & present),
        "spot_missing": (spot_judged & missing, spot_judged & present),
        "eye_out_of_frame": (~t["eye_in_frame"], t["eye_in_frame"]),
        "phone_pose_unknown": (np.full(n, not tag_seen), np.full(n, tag_seen)),
    }
    for r in REASONS:
        out.setdefault(r, (none, np.ones(n, bool)))
    return out


def _rate_args(rate: float | None) -> list[str]:
    """simulate's event-rate options: ``rate`` events/s of each kind, or none (its own default rates)."""
    if rate is None:
        return []
    return [x for kind in ("blur", "blink", "occlusion") for x in (f"--{kind}-rate", str(rate))]


def parse_rate(text: str) -> float | None:
    """``--rate``: events per second of each kind, or ``default`` for the simulator's own rates."""
    if text == "default":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected events per second or 'default', found {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"a rate cannot be negative, found {value}")
    return value


def describe_rate(rate: float | None) -> str:
    if rate is None:
        return "the simulator's default event rates (about 19 % of frames in an event, as real takes)"
    return f"{rate:g} events/s of each kind"


def simulate_and_label(seed: int, root: Path, args: argparse.Namespace) -> tuple[Path, Path, float]:
    sim, work = root / f"sim-{seed}", root / f"work-{seed}"
    t0 = time.perf_counter()
    if args.reuse and (sim / "truth").is_dir() and (work / "ingest").is_dir():
        label_work_dir(work, overrides=parse_overrides(args.overrides))
        return sim, work, time.perf_counter() - t0
    quiet = contextlib.redirect_stdout(io.StringIO())
    with quiet:
        rc = ciskit(
            [
                "simulate",
                args.protocol,
                "--subjects",
                str(args.subjects),
                "--seed",
                str(seed),
                *(["--width", str(args.width)] if args.width else []),
                *(["--height", str(args.height)] if args.height else []),
                *(["--rotation", str(args.rotation)] if args.rotation else []),
                "--duration-s",
                str(args.duration_s),
                "--max-takes",
                str(args.max_takes),
                *_rate_args(args.rate),
                "--workers",
                str(args.workers),
                "--out",
                str(sim),
            ]
        )
        if rc != 0:
            raise SystemExit(f"simulate seed {seed} failed ({rc})")
        sessions = [str(p) for p in sorted(sim.iterdir()) if (p / "session.yaml").is_file()]
        # small, short videos break the protocol's size and length on purpose: --lenient keeps them
        rc = ciskit(["ingest", *sessions, "--out", str(work), "--lenient", "--workers", str(args.workers)])
        if rc not in (0, 1):
            raise SystemExit(f"ingest of seed {seed} failed ({rc})")
    summary = label_work_dir(work, overrides=parse_overrides(args.overrides))
    if summary.failed:
        raise SystemExit(f"labelling failed: {summary.failed}")
    return sim, work, time.perf_counter() - t0


@dataclass
class ErrorGroup:
    """One take-eye's false positives or negatives of one reason (``--errors``): how many, and what the
    truth and the labels said on those crops."""

    count: int = 0
    truth: dict[str, list[float]] = field(default_factory=lambda: collections.defaultdict(list))
    labelled: collections.Counter = field(default_factory=collections.Counter)


# truth columns summarised per error group (medians), and the locator's error
ERROR_TRUTH = ("occluded_fraction", "phone_hole_fraction", "openness", "spot_area_px", "locator_err_radii")


def evaluate(
    sim: Path,
    work: Path,
    errors: dict[tuple[str, ...], ErrorGroup] | None = None,
    leave_out: re.Pattern[str] | None = None,
) -> tuple[dict[str, Counts], dict[str, Counts], int, int, int, int]:
    """Counts per reason (all crops; crops within LOCATOR_GOOD_RADII only); truth rows without a label
    row; label rows in all; crops off the true iris (not found included); eyes in frame not found.
    ``errors``, when given, collects the errors per (reason, "FP"/"FN", seed folder, take, eye); takes
    whose id ``leave_out`` matches (``re.search``) are not counted at all."""
    labels = read_labels(work, columns=["session_id", "take_id", "frame_index", "eye", "reasons"])
    if leave_out is not None:
        kept = [not leave_out.search(t) for t in labels["take_id"].to_pylist()]
        labels = labels.filter(pa.array(kept, pa.bool_()))
    counts = {r: Counts() for r in REASONS}
    located = {r: Counts() for r in REASONS}
    unlabelled = off_eye = not_found = 0
    records: dict[str, dict] = {}
    by_take: dict[tuple[str, str], pa.Table] = {}
    for (sid, tid), part in _group(labels).items():
        by_take[(sid, tid)] = part
    for truth_path in sorted((sim / "truth").glob("*/*.parquet")):
        key = (truth_path.parent.name, truth_path.stem)
        if leave_out is not None and leave_out.search(key[1]):
            continue
        truth = pq.read_table(truth_path)
        lab = by_take.get(key)
        if lab is None:
            unlabelled += truth.num_rows
            continue
        index = {
            (f, e): i for i, (f, e) in enumerate(zip(lab["frame_index"].to_pylist(), lab["eye"].to_pylist()))
        }
        rows = [index.get((f, e)) for f, e in zip(truth["frame_index"].to_pylist(), truth["eye"].to_pylist())]
        keep = np.array([r is not None for r in rows])
        unlabelled += int((~keep).sum())
        picked = [r for r in rows if r is not None]
        reasons = [set(x) for x in lab["reasons"].take(pa.array(picked, pa.int64())).to_pylist()]
        t = {c: truth[c].to_numpy(zero_copy_only=False)[keep] for c in truth.column_names}
        t["locator_err_radii"] = _locator_error(work, key, truth, keep)
        off_eye += int((t["locator_err_radii"] > LOCATOR_MAX_RADII).sum())
        not_found += int((~np.isfinite(t["locator_err_radii"]) & t["eye_in_frame"]).sum())
        record = records.setdefault(key[0], json.loads((sim / "truth" / key[0] / "truth.json").read_text()))
        good = t["locator_err_radii"] <= LOCATOR_GOOD_RADII
        for reason, (pos, neg) in truth_classes(t, tag_in_photo(record, key[1])).items():
            pred = np.array([reason in rs for rs in reasons], bool)
            counts[reason].add(pred, pos, neg)
            located[reason].add(pred, pos & good, neg & good)
            if errors is not None:
                _collect_errors(errors, (reason, sim.name, key[1]), pred & neg, ~pred & pos, t, reasons)
    return counts, located, unlabelled, labels.num_rows, off_eye, not_found


def _collect_errors(
    errors: dict[tuple[str, ...], ErrorGroup],
    where: tuple[str, str, str],
    fp: np.ndarray,
    fn: np.ndarray,
    t: dict[str, np.ndarray],
    reasons: list[set[str]],
) -> None:
    reason, seed, take = where
    for kind, wrong in (("FP", fp), ("FN", fn)):
        for eye in ("left", "right"):
            rows = np.nonzero(wrong & (t["eye"] == eye))[0]
            if not rows.size:
                continue
            group = errors.setdefault((reason, kind, seed, take, eye), ErrorGroup())
            group.count += int(rows.size)
            for c in ERROR_TRUTH:
                group.truth[c].extend(float(v) for v in t[c][rows])
            group.labelled.update(",".join(sorted(reasons[i])) or "valid" for i in rows)


def print_errors(errors: dict[tuple[str, ...], ErrorGroup], top: int) -> None:
    """The take-eyes with the most false positives and negatives per reason: where to look first."""
    print(f"\nerrors: the {top} take-eyes with the most, per reason (truth medians over those crops)")
    for reason in REASONS:
        for kind in ("FP", "FN"):
            groups = sorted(
                ((k, g) for k, g in errors.items() if k[0] == reason and k[1] == kind),
                key=lambda kg: -kg[1].count,
            )
            if not groups:
                continue
            total = sum(g.count for _, g in groups)
            print(f"  {reason} {kind}: {total} in {len(groups)} take-eyes")
            for (_, _, seed, take, eye), g in groups[:top]:
                med = "  ".join(f"{c} {np.median(g.truth[c]):.2f}" for c in ERROR_TRUTH)
                said = ", ".join(f"{r} x{n}" for r, n in g.labelled.most_common(2))
                print(f"    {g.count:>5}  {seed} {take} {eye}: {med}; labelled {said}")


def _locator_error(work: Path, key: tuple[str, str], truth: pa.Table, keep: np.ndarray) -> np.ndarray:
    """Distance of each ingested crop centre from the true iris centre, in true iris radii: inf where the
    crop has no centre (the locator found no face or eye), 0 where the take has no crop shard."""
    path = work / "ingest" / "crops" / key[0] / f"{key[1]}.parquet"
    if not path.is_file():
        return np.zeros(int(keep.sum()))
    crops = pq.read_table(path, columns=["frame_index", "eye", "iris_x_px", "iris_y_px"]).to_pylist()
    at = {(c["frame_index"], c["eye"]): (c["iris_x_px"], c["iris_y_px"]) for c in crops}
    rows = [r for r, k in zip(truth.to_pylist(), keep) if k]
    err = np.zeros(len(rows))
    for i, r in enumerate(rows):
        x, y = at.get((r["frame_index"], r["eye"]), (None, None))
        if x is None or y is None:
            err[i] = np.inf
        elif r["iris_radius_px"]:
            err[i] = np.hypot(x - r["iris_x_px"], y - r["iris_y_px"]) / r["iris_radius_px"]
    return err


def _group(labels: pa.Table) -> dict[tuple[str, str], pa.Table]:
    out = {}
    keys = list(zip(labels["session_id"].to_pylist(), labels["take_id"].to_pylist()))
    for key in dict.fromkeys(keys):
        mask = np.array([k == key for k in keys])
        out[key] = labels.filter(pa.array(mask))
    return out


def _fmt(v: float) -> str:
    return "   n/a" if np.isnan(v) else f"{v:6.3f}"


def print_table(title: str, counts: dict[str, Counts]) -> None:
    print(f"\n{title}")
    print(f"  {'reason':<20}{'TP':>6}{'FP':>6}{'FN':>6}{'TN':>7}{'skip':>6}  {'precision':>9}  {'recall':>7}")
    for r in REASONS:
        c = counts[r]
        print(
            f"  {r:<20}{c.tp:>6}{c.fp:>6}{c.fn:>6}{c.tn:>7}{c.dont_care:>6}  {_fmt(c.precision):>9}  {_fmt(c.recall):>7}"
        )


EYE_PHOTO = REPO.parent / "shared" / "data" / "eyes" / "isocialdb_002_002_L.jpg"


def measure_cost(repeats: int = 2000) -> str:
    """capture.measure_crop's cost on one realistic crop: the real eye photo in ../shared/data (the iris
    and lids of tests/labeling/test_real_eye.py) cut to a 128 px crop, with its native square at the
    size a 4K frame gives (iris radius 35 px: 91 px across); ingest pays this twice a frame."""
    import timeit

    import cv2

    from capture import CROP_IRIS_RADII, measure_crop

    gray = cv2.imread(str(EYE_PHOTO), cv2.IMREAD_GRAYSCALE)
    if gray is None:
        return f"measure_crop timing skipped: {EYE_PHOTO} not found"
    cx, cy, r = 172.0, 142.0, 61.0  # the photo's iris, fitted by hand (test_real_eye.py)
    upper = [(10, 185), (50, 150), (100, 118), (150, 108), (200, 110), (250, 122), (300, 145), (345, 165)]
    lower = [(10, 185), (50, 190), (125, 190), (175, 194), (225, 188), (275, 172), (325, 160), (345, 165)]

    def cut(n: int) -> tuple[np.ndarray, float]:
        k = n / (CROP_IRIS_RADII * r)
        m = np.array([[k, 0, (n - 1) / 2 - k * cx], [0, k, (n - 1) / 2 - k * cy]], np.float32)
        out = cv2.warpAffine(gray, m, (n, n), flags=cv2.INTER_AREA, borderMode=cv2.BORDER_REPLICATE)
        return out.astype(np.float32) / 255.0, k

    luma, k = cut(128)
    native, _ = cut(int(round(CROP_IRIS_RADII * 35)))

    def to_crop(pts: list[tuple[int, int]]) -> np.ndarray:
        return np.array([((128 - 1) / 2 + k * (x - cx), (128 - 1) / 2 + k * (y - cy)) for x, y in pts])

    lids = (to_crop(upper), to_crop(lower))
    cv2.setNumThreads(1)  # as ingest runs it
    runs = [
        timeit.timeit(lambda: measure_crop(luma, lids, native=native), number=repeats // 5) for _ in range(5)
    ]
    ms = min(runs) / (repeats // 5) * 1e3
    return (
        f"measure_crop: {ms:.3f} ms per crop (128 px crop, {native.shape[0]} px native square, "
        f"best of 5 x {repeats // 5})"
    )


def add_session_args(p: argparse.ArgumentParser, seeds: list[int]) -> None:
    """The arguments :func:`simulate_and_label` reads: what to simulate, and where to keep it."""
    p.add_argument("--seeds", type=int, nargs="+", default=seeds)
    p.add_argument("--protocol", default="demo")
    p.add_argument("--width", type=int, default=None, help="frame width (default: the protocol's)")
    p.add_argument("--height", type=int, default=None, help="frame height (default: the protocol's)")
    p.add_argument("--duration-s", type=float, default=2.0)
    p.add_argument(
        "--rotation",
        type=int,
        choices=(0, 90, -90, 180),
        default=0,
        help="the videos' display rotation (90: portrait takes, as a phone held upright records them)",
    )
    p.add_argument("--max-takes", type=int, default=4)
    p.add_argument(
        "--subjects",
        type=int,
        default=1,
        help="subjects per seed (each gets its own iris and height; default 1)",
    )
    p.add_argument(
        "--rate",
        type=parse_rate,
        default=1.0,
        help="injected blur, blink and occlusion events per second of each kind (default 1: a stress test, "
        "about half the eye-frames inside an event), or 'default': the simulator's own rates (blur 0.2, "
        "blink 0.3, occlusion 0.1 per s: about 19 %% of frames in an event, as in real takes; use longer "
        "takes, e.g. --duration-s 6, for enough positives)",
    )
    p.add_argument("--workers", type=int, default=1, help="simulate's and ingest's worker processes")
    p.add_argument("--keep", type=Path, default=None, help="keep simulated sessions and work dirs here")
    p.add_argument(
        "--reuse", action="store_true", help="with --keep: relabel kept work dirs, no new simulation"
    )
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_session_args(p, seeds=[1, 2, 3])
    p.add_argument("--target", type=float, default=0.95)
    p.add_argument("--check", action="store_true", help="exit 1 when a reason is under the target")
    p.add_argument(
        "--errors",
        type=int,
        default=0,
        metavar="N",
        help="list the N take-eyes with the most false positives and negatives of each reason",
    )
    p.add_argument(
        "--leave-out",
        type=re.compile,
        default=None,
        metavar="REGEX",
        help="count no take whose id matches (re.search), e.g. '^S3-r8' for the paper protocol's far small "
        "screen, whose spot is under the search's resolution (docs/labeling.md)",
    )
    args = p.parse_args(argv)

    print(
        f"validity_eval: seeds {args.seeds}, {args.protocol} at "
        + (f"{args.width}x{args.height}" if args.width and args.height else "the protocol's frame size")
        + f", {args.subjects} subject(s) and {args.duration_s:g} s takes, {args.max_takes} takes per subject and seed,"
        + f" {describe_rate(args.rate)}"
        + (f"; takes matching {args.leave_out.pattern!r} left out" if args.leave_out else "")
    )
    print(
        f"truth bands: blur >= {BLUR_MIN_RADII} iris radii; eye closed openness < {OPEN_POS} (open > {OPEN_NEG}); "
        f"occluded >= {OCC_POS} (clear < {OCC_NEG}); spot missing when >= {MISSING_OCC} hidden or under "
        f"{SPOT_MIN_FRAME_PX} frame px (present: < {MISSING_NEG_OCC} hidden)"
    )
    pooled = {r: Counts() for r in REASONS}
    pooled_located = {r: Counts() for r in REASONS}
    errors: dict[tuple[str, ...], ErrorGroup] | None = {} if args.errors else None
    with tempfile.TemporaryDirectory(prefix="validity-eval-") as tmp:
        root = args.keep or Path(tmp)
        for seed in args.seeds:
            sim, work, secs = simulate_and_label(seed, root, args)
            counts, located, unlabelled, rows, off_eye, not_found = evaluate(
                sim, work, errors, args.leave_out
            )
            print_table(
                f"seed {seed}: {rows} crops labelled, {unlabelled} truth rows without a label, {off_eye} crops "
                f"centred > {LOCATOR_MAX_RADII} iris radii off the true iris or not found (skipped but for "
                f"eye_closed where found; {not_found} eyes in frame not found; {secs:.0f} s)",
                counts,
            )
            for total, part in ((pooled, counts), (pooled_located, located)):
                for r in REASONS:
                    for f in ("tp", "fp", "fn", "tn", "dont_care"):
                        setattr(total[r], f, getattr(total[r], f) + getattr(part[r], f))
    print_table(
        f"pooled over {len(args.seeds)} seeds, only crops centred within {LOCATOR_GOOD_RADII} iris radii of the "
        "true iris (the rest skipped): where the eye locator did its job",
        pooled_located,
    )
    print_table(f"pooled over {len(args.seeds)} seeds", pooled)
    short = [
        r
        for r, c in pooled.items()
        if (c.tp + c.fn and c.recall < args.target) or (c.tp + c.fp and c.precision < args.target)
    ]
    print(f"\nreasons under {args.target}: {short or 'none'}")
    if errors is not None:
        print_errors(errors, args.errors)
    print(measure_cost())
    return 1 if args.check and short else 0


if __name__ == "__main__":
    sys.exit(main())
