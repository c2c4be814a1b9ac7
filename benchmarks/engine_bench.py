"""Takes per minute of ``ingest_take`` under the local process pool and under Ray, on this machine.

Simulates one session (or uses ``--sessions``), then ingests it from scratch in every configuration:
the local pool with 1 and 2 workers and a private local Ray with 1 and 2 workers (or the cluster at
``--address``), ``--repeats`` rounds in turn so that the load of a shared machine spreads over all of
them; prints the median and best round. The Ray start (``ray.init``) is timed apart from the run.
Checks that every configuration wrote the same take and crop files (sha256); every run starts from the
first run's camera calibration, since OpenCV's multithreaded calibration differs in its last digits
from run to run.

    nice -n 10 .venv/bin/python benchmarks/engine_bench.py --takes 6 --duration-s 3 --repeats 3
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from capture import ingest_take, plan_ingest  # noqa: E402
from ciskit.cli import main as cli_main  # noqa: E402
from ciskit.engine import run_tasks  # noqa: E402
from ciskit.ray_engine import ray_session  # noqa: E402


def simulate(out: Path, takes: int, width: int, height: int, duration_s: float) -> list[Path]:
    argv = ["simulate", "demo", "--subjects", "1", "--seed", "1", "--max-takes", str(takes)]
    argv += ["--width", str(width), "--height", str(height), "--duration-s", str(duration_s)]
    argv += ["--out", str(out)]
    if cli_main(argv) != 0:
        raise SystemExit("simulation failed")
    return sorted(p for p in out.iterdir() if (p / "session.yaml").is_file())


def digest(work: Path) -> dict[str, str]:
    """sha256 of every take row and crop shard (the per-take outputs that carry no wall-clock time)."""
    out = {}
    for sub in ("takes", "crops"):
        for p in sorted((work / "ingest" / sub).glob("*/*.parquet")):
            out[str(p.relative_to(work))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def run_one(
    sessions: list[Path], work: Path, engine: str, workers: int, address: str | None, calibration: Path | None
) -> dict:
    if work.exists():
        shutil.rmtree(work)
    if calibration is not None:
        shutil.copytree(calibration, work / "ingest" / "calibration")
    t0 = time.perf_counter()
    plan = plan_ingest(list[Path | str](sessions), work, strict=False)
    plan_s = time.perf_counter() - t0
    start_s = 0.0
    if engine == "ray":
        t1 = time.perf_counter()
        with ray_session(address, num_cpus=workers if address is None else None):
            start_s = time.perf_counter() - t1
            t2 = time.perf_counter()
            results = run_tasks(ingest_take, plan.jobs, workers=workers, engine="ray", address=address)
            run_s = time.perf_counter() - t2
    else:
        t2 = time.perf_counter()
        results = run_tasks(ingest_take, plan.jobs, workers=workers, engine="local")
        run_s = time.perf_counter() - t2
    outcomes = [r.value for r in results if r.ok and r.value is not None]
    ok = [o for o in outcomes if o.ok]
    frames = sum(o.frames for o in ok)
    return {
        "config": f"{engine} x{workers}",
        "takes": len(plan.jobs),
        "ok": len(ok),
        "plan_s": plan_s,
        "start_s": start_s,
        "run_s": run_s,
        "takes_per_min": 60 * len(ok) / run_s if run_s else 0.0,
        "takes_per_min_with_start": 60 * len(ok) / (run_s + start_s) if run_s else 0.0,
        "frames_per_s": frames / run_s if run_s else 0.0,
        "digest": digest(work),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--sessions", nargs="*", type=Path, default=None, help="session folders (default: simulate)"
    )
    ap.add_argument("--takes", type=int, default=6, help="simulated takes (default 6)")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--duration-s", type=float, default=3.0)
    ap.add_argument("--repeats", type=int, default=3, help="rounds over all configurations (default 3)")
    ap.add_argument(
        "--configs", default="local:1,local:2,ray:1,ray:2", help="engine:workers, comma-separated"
    )
    ap.add_argument("--address", default=None, help="a running Ray cluster (default: a private local Ray)")
    ap.add_argument("--scratch", type=Path, default=None, help="where sessions and work dirs go")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    scratch = args.scratch or Path(tempfile.mkdtemp(prefix="ciskit-engine-bench-"))
    sessions = args.sessions or simulate(
        scratch / "sessions", args.takes, args.width, args.height, args.duration_s
    )
    configs = [(e, int(n or 1)) for e, _, n in (c.partition(":") for c in args.configs.split(","))]
    runs: dict[str, list[dict]] = {f"{e} x{n}": [] for e, n in configs}
    calibration: Path | None = None
    for round_i in range(args.repeats):
        for engine, n in configs:
            work = scratch / f"work-{engine}-{n}"
            r = run_one(sessions, work, engine, n, args.address, calibration)
            if calibration is None:  # every later run starts from the first run's calibration
                calibration = scratch / "calibration"
                shutil.rmtree(calibration, ignore_errors=True)
                shutil.copytree(work / "ingest" / "calibration", calibration)
            runs[r["config"]].append(r)
            print(
                f"  round {round_i + 1}: {r['config']}: {r['ok']}/{r['takes']} takes in {r['run_s']:.1f} s "
                f"(+{r['start_s']:.1f} s start)",
                file=sys.stderr,
                flush=True,
            )
    first = next(iter(runs.values()))[0]
    n_takes = first["takes"]
    print(f"\n{n_takes} takes, {args.repeats} round(s), in {scratch}")
    print(f"{'config':<10} {'takes/min':>10} {'best':>7} {'incl. start':>12} {'frames/s':>9} {'start s':>8}")
    for name, rs in runs.items():
        tpm = [r["takes_per_min"] for r in rs]
        print(
            f"{name:<10} {statistics.median(tpm):>10.1f} {max(tpm):>7.1f} "
            f"{statistics.median(r['takes_per_min_with_start'] for r in rs):>12.1f} "
            f"{statistics.median(r['frames_per_s'] for r in rs):>9.1f} "
            f"{statistics.median(r['start_s'] for r in rs):>8.1f}"
        )
    digests = [r["digest"] for rs in runs.values() for r in rs]
    same = all(d == digests[0] for d in digests) and all(
        r["ok"] == n_takes for rs in runs.values() for r in rs
    )
    print(f"every take ok and the same take and crop files (sha256) in every run: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
