"""Eye-centre error of ingest's eye locator against the simulator's truth, by how obliquely the face is seen.

Issue #3 asks for eye centres within 2 % of the inter-ocular distance (IOD) of the truth in valid frames.
For each seed this simulates a session with blur, blinks and occlusions (``ciskit simulate``, the same
sessions as ``benchmarks/validity_eval.py``), ingests and labels it, then joins every crop with the truth
on (take, frame, eye) and prints the distance between the ingested and the true iris centre over the true
IOD, in two sets of frames:

* truth-valid: the eye in frame, open (truth openness > 0.5), outside any injected blink, blur or
  occlusion: what the locator should get right whatever labelling decides;
* labelled valid: the frames ``ciskit label`` keeps, the ones a dataset is built from;
* of those, the ones whose centre ingest got from a limbus fit (``iris_fitted`` not false): where the fit
  failed the centre is the face model's own, and usually far off.

Both are split by the face's view angle: the angle between the head's forward direction and the line from
the eyes to the selfie camera. The simulator's face is a flat photo on the plane through the 3D head's eyes
and mouth, seen in perspective, which looks like a face up to about 30 degrees; further round, a flat
picture seen from the side and the rendered eyeballs no longer agree as they would on a real head
(docs/ingest.md), so that bin says more about the simulator than about the locator. ``--sim DIR --work
DIR`` evaluates an existing simulated session and its work dir instead (e.g. ``benchmarks/ingest_bench.py``'s
4K take, ingested and labelled).

    nice .venv/bin/python benchmarks/eye_locator_eval.py --seeds 11 12 13 [--keep DIR [--reuse]]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

REPO = Path(__file__).resolve().parents[1]
for path in (REPO, REPO / "benchmarks"):
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

from validity_eval import add_session_args, simulate_and_label  # noqa: E402

from capture.simulate import view_angle_deg  # noqa: E402
from labeling import read_labels  # noqa: E402

TARGET_IOD = 0.02
VIEW_BINS_DEG = (0.0, 15.0, 30.0, 45.0, 90.0)
OPEN_MIN = 0.5


def take_errors(sim: Path, work: Path) -> list[dict]:
    """Per take: view angle and, per truth-valid frame, the error over the IOD and whether it is labelled valid."""
    labels = read_labels(work, columns=["session_id", "take_id", "frame_index", "eye", "valid"]).to_pylist()
    valid = {(r["session_id"], r["take_id"], r["frame_index"], r["eye"]): r["valid"] for r in labels}
    out = []
    for truth_dir in sorted(p for p in (sim / "truth").iterdir() if p.is_dir()):
        record = json.loads((truth_dir / "truth.json").read_text())
        for take in record["takes"]:
            crops_path = work / "ingest" / "crops" / truth_dir.name / f"{take['take_id']}.parquet"
            if not crops_path.is_file():
                continue  # a failed take: ingest's errors table says why
            crops = pq.read_table(
                crops_path, columns=["frame_index", "eye", "iris_x_px", "iris_y_px", "iris_fitted"]
            )
            at = {
                (c["frame_index"], c["eye"]): (c["iris_x_px"], c["iris_y_px"], c["iris_fitted"])
                for c in crops.to_pylist()
                if c["iris_x_px"] is not None
            }
            truth = pq.read_table(truth_dir / take["truth_table"]).to_pylist()
            errs, kept, fitted, offsets = [], [], [], []
            for t in truth:
                clean = t["eye_in_frame"] and t["openness"] > OPEN_MIN
                clean = clean and not (t["blink"] or t["motion_blur"] or t["occluded"])
                got = at.get((t["frame_index"], t["eye"]))
                if not clean:
                    continue
                # a truth-valid frame with no centre is a miss: count it as off by the whole IOD
                e = 1.0 if got is None else np.hypot(got[0] - t["iris_x_px"], got[1] - t["iris_y_px"])
                errs.append(e / t["inter_ocular_px"] if got is not None else e)
                if got is not None:
                    r = t["iris_radius_px"]
                    offsets.append(((got[0] - t["iris_x_px"]) / r, (got[1] - t["iris_y_px"]) / r))
                kept.append(bool(valid.get((truth_dir.name, take["take_id"], t["frame_index"], t["eye"]))))
                fitted.append(got is not None and got[2] is not False)
            out.append(
                {
                    "take": f"{sim.name}/{truth_dir.name}/{take['take_id']}",
                    "view_deg": view_angle_deg(take),
                    "err": np.asarray(errs, dtype=np.float64),
                    "labelled_valid": np.asarray(kept, dtype=bool),
                    "labelled_valid_fitted": np.asarray(kept, dtype=bool) & np.asarray(fitted, dtype=bool),
                    "offset_radii": np.median(np.asarray(offsets).reshape(-1, 2), axis=0)
                    if offsets
                    else None,
                }
            )
    return out


def summary(err: np.ndarray) -> str:
    if err.size == 0:
        return "no frames"
    pct = err * 100
    return (
        f"n {err.size:5d}  median {np.median(pct):5.2f} %  p95 {np.percentile(pct, 95):5.2f} %  "
        f"max {pct.max():6.2f} %  within {TARGET_IOD * 100:g} %: {np.mean(err <= TARGET_IOD) * 100:5.1f} %"
    )


def print_report(takes: list[dict], per_take: bool) -> None:
    if per_take:
        for t in sorted(takes, key=lambda t: t["view_deg"]):
            off = t["offset_radii"]
            where = "" if off is None else f"  median offset ({off[0]:+.2f}, {off[1]:+.2f}) iris radii"
            print(f"  {t['take']:42s} view {t['view_deg']:4.1f} deg  {summary(t['err'])}{where}")
    for name, pick in (
        ("truth-valid frames", None),
        ("labelled valid frames", "labelled_valid"),
        (
            "labelled valid frames whose iris centre is a limbus fit's (iris_fitted not false)",
            "labelled_valid_fitted",
        ),
    ):
        print(f"\n{name}: eye-centre error / inter-ocular distance")
        allerr = []
        for lo, hi in zip(VIEW_BINS_DEG[:-1], VIEW_BINS_DEG[1:]):
            sel = [t for t in takes if lo <= t["view_deg"] < hi]
            err = np.concatenate([t["err"][t[pick]] if pick else t["err"] for t in sel] or [np.zeros(0)])
            allerr.append(err)
            print(f"  face seen {lo:2.0f}-{hi:2.0f} deg ({len(sel):2d} takes): {summary(err)}")
        print(f"  all                         : {summary(np.concatenate(allerr))}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_session_args(p, seeds=[11, 12, 13])
    p.add_argument("--sim", type=Path, default=None, help="an existing simulator output (with --work)")
    p.add_argument("--work", type=Path, default=None, help="its ingested and labelled work dir")
    p.add_argument("--per-take", action="store_true", help="also print one line per take")
    args = p.parse_args(argv)

    if args.sim is not None:
        if args.work is None:
            p.error("--sim needs --work")
        takes = take_errors(args.sim, args.work)
        print(f"eye_locator_eval: {args.sim} ({len(takes)} takes)")
        print_report(takes, args.per_take)
        return 0
    print(
        f"eye_locator_eval: seeds {args.seeds}, {args.protocol} at "
        + (f"{args.width}x{args.height}" if args.width and args.height else "the protocol's frame size")
        + f", {args.duration_s:g} s takes, {args.max_takes} takes per seed"
    )
    takes = []
    with tempfile.TemporaryDirectory(prefix="eye-locator-eval-") as tmp:
        root = args.keep or Path(tmp)
        for seed in args.seeds:
            sim, work, secs = simulate_and_label(seed, root, args)
            got = take_errors(sim, work)
            print(f"seed {seed}: {len(got)} takes ({secs:.0f} s)")
            takes += got
    print_report(takes, args.per_take)
    return 0


if __name__ == "__main__":
    sys.exit(main())
