"""The synthetic capture rig: whole simulated studies as session folders, plus a ground-truth sidecar.

::

    OUT/
      S01-D2/                 a session folder exactly as capture.session describes it
        session.yaml  takes.csv  videos/<take>.mp4  apriltag/<take>.jpg  calibration/charuco_NN.jpg
        calibration/charuco.yaml
      truth/S01-D2/           ground truth that no pipeline stage reads
        truth.json            session, cameras, and per take: poses, phone, rear camera, injected events
        <take>.parquet        one row per frame and eye (see capture.simulate.take.TRUTH_SCHEMA)

Every file is written atomically. A take is finished when its truth table exists with the fingerprint of
the same job, so a rerun resumes; takes.csv and truth.json are written last, from the finished takes.
"""

from __future__ import annotations

import concurrent.futures as cf
import fnmatch
import json
import logging
import multiprocessing
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from capture.session import Consent, SessionInfo, write_session_info, write_takes_table
from capture.simulate.charuco import BOARD_FILE, CharucoSpec, write_calibration
from capture.simulate.face import EventRates, FaceModel, load_face_image, locate_face
from capture.simulate.tagphoto import PinholeCamera
from capture.simulate.take import (
    RENDER_VERSION,
    TRUTH_SCHEMA,
    TakeJob,
    finished_take,
    front_camera,
    simulate_take,
    take_geometry,
)
from capture.simulate.video import VideoSpec
from protocols import PlannedTake, Protocol, load_protocol, plan_takes, write_text_atomic

log = logging.getLogger(__name__)

TRUTH_DIR = "truth"
TRUTH_FILE = "truth.json"
CAPTURED_ON = "2026-03-02"  # fixed, so that reruns are byte-identical
CALIBRATION_DIR = "calibration"
TAKE_KINDS = ("position", "pose")  # protocols.plan's kinds (not on its public face)

TRUTH_COLUMNS = {
    "frame_index": "0-based decoded frame number",
    "time_s": "presentation time from the stream (exact, 1/90000 s ticks)",
    "eye": "left | right, the subject's own",
    "iris_x_px": "limbus (iris) centre, full-resolution pixels, display orientation",
    "iris_y_px": "as iris_x_px",
    "iris_radius_px": "limbus radius (5.5 mm) in frame pixels",
    "inter_ocular_px": "distance between the two iris centres in the frame",
    "eye_in_frame": "the iris lies wholly inside the frame",
    "openness": "how far the lids are open, 1 open, 0 shut (blinks, lowered lids); the aperture also follows the gaze",
    "lid_aperture_px": "largest distance between the lids, frame pixels (wider looking up: the lids follow the gaze)",
    "blink": "inside an injected blink",
    "motion_blur": "inside an injected motion blur",
    "blur_length_px": "length of the linear motion-blur kernel, 0 without",
    "occluded": "inside an injected occlusion (lid, lashes, hair or a lock of hair) of this eye",
    "occluded_fraction": "share of the spot hidden in the frame, by lids, lashes and strokes (0 without spot)",
    "spot_area_mm2": "whole reflected spot at the limbus plane (tracer)",
    "spot_area_px": "visible spot in frame pixels (after lids and occluders)",
    "spot_area_unoccluded_px": "the spot in frame pixels if nothing covered it",
    "phone_hole_fraction": "share of the highlight's reflection hidden by the phone",
    "gaze_state": "index of the rendered (quantised) eye state",
}


class SimulationError(ValueError):
    """A simulation cannot run as asked (bad option, unknown field or take kind)."""


@dataclass(frozen=True)
class StudyResult:
    """What :func:`simulate_study` did."""

    out_dir: Path
    sessions: tuple[Path, ...]
    truth_dir: Path
    takes_rendered: int
    takes_resumed: int
    failures: tuple[tuple[str, str, str], ...] = ()  # (session_id, take_id or "calibration", message)
    seconds: float = 0.0
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failures


def default_video_spec(protocol: Protocol, **overrides: Any) -> VideoSpec:
    """The protocol's take spec (size, fps, minimum duration) as a VideoSpec, with any field overridden."""
    t = protocol.take
    base: dict[str, Any] = {
        "width": t.width,
        "height": t.height,
        "fps": t.fps,
        "duration_s": t.min_duration_s,
    }
    base.update({k: v for k, v in overrides.items() if v is not None})
    return VideoSpec(**base)


def subject_ids(n: int) -> list[str]:
    """S01..SNN pseudonyms."""
    if n < 1:
        raise SimulationError(f"--subjects must be at least 1, found {n}")
    width = max(2, len(str(n)))
    return [f"S{i:0{width}d}" for i in range(1, n + 1)]


def subject_height_m(protocol: Protocol, seed: int, subject: str) -> float:
    """A subject's height, uniform in the protocol's range; the same person in every field."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, _crc(subject), 1]))
    lo, hi = protocol.subject_heights_m
    return round(float(rng.uniform(lo, hi)), 3)


def _crc(text: str) -> int:
    import zlib

    return zlib.crc32(text.encode("utf-8"))


def select_takes(
    protocol: Protocol,
    field_name: str,
    kinds: Sequence[str],
    max_takes: int | None,
    take_glob: str | None = None,
) -> list[PlannedTake]:
    """The planned takes of a field of the given kinds whose id matches ``take_glob`` (fnmatch, e.g.
    ``"*-r4c4-*"``); ``max_takes`` of them spread evenly over the plan."""
    bad = [k for k in kinds if k not in TAKE_KINDS]
    if bad or not kinds:
        raise SimulationError(f"take kinds must be among {list(TAKE_KINDS)}, found {list(kinds)}")
    takes = [t for t in plan_takes(protocol, field_name) if t.kind in kinds]
    if take_glob is not None:
        takes = [t for t in takes if fnmatch.fnmatchcase(t.take_id, take_glob)]
        if not takes:
            raise SimulationError(f"no planned take of field {field_name} matches {take_glob!r}")
    if max_takes is not None:
        if max_takes < 1:
            raise SimulationError(f"--max-takes must be at least 1, found {max_takes}")
        if max_takes < len(takes):
            idx = np.unique(np.round(np.linspace(0, len(takes) - 1, max_takes)).astype(int))
            takes = [takes[i] for i in idx]
    return takes


# --- worker side -----------------------------------------------------------------------------------

_WORKER_FACE: FaceModel | None = None


def _init_worker(face: FaceModel, single_thread: bool = True) -> None:
    global _WORKER_FACE
    if single_thread:
        import cv2

        cv2.setNumThreads(1)  # the pool is the parallelism
    _WORKER_FACE = face


def _run_job(job: Any) -> Any:
    face = _WORKER_FACE
    if face is None:
        raise RuntimeError("worker not initialised with a face")
    if isinstance(job, _CalibrationJob):
        return job.run()
    return simulate_take(job, face)


@dataclass(frozen=True)
class _CalibrationJob:
    session_id: str
    folder: Path
    camera: PinholeCamera
    seed: int
    n_views: int

    def done(self) -> bool:
        return (self.folder / BOARD_FILE).is_file() and len(
            list(self.folder.glob("charuco_*.jpg"))
        ) == self.n_views

    def run(self) -> dict[str, Any]:
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, _crc(self.session_id), 99]))
        write_calibration(self.folder, self.camera, rng, self.n_views)
        return {"views": self.n_views}


# --- the study -------------------------------------------------------------------------------------


def simulate_study(
    protocol: Protocol | str | Path,
    out_dir: Path | str,
    *,
    subjects: int = 1,
    fields: Sequence[str] | None = None,
    kinds: Sequence[str] = TAKE_KINDS,
    max_takes: int | None = None,
    take_glob: str | None = None,
    video: VideoSpec | None = None,
    events: EventRates | None = None,
    seed: int = 0,
    face: FaceModel | Path | str | None = None,
    workers: int = 1,
    progress: bool = False,
    calibration_views: int = 14,
) -> StudyResult:
    """Simulate ``subjects`` subjects in ``fields`` (default: all) and write their session folders.

    ``take_glob`` keeps only the planned takes whose id matches it (fnmatch). ``video`` defaults to the
    protocol's take spec (H.264). ``face`` is a located :class:`FaceModel`, a
    photo path, or None for scikit-image's astronaut. Output is identical for any ``workers``.
    """
    t_start = time.perf_counter()
    proto = protocol if isinstance(protocol, Protocol) else load_protocol(protocol)
    field_names = list(fields) if fields else list(proto.fields)
    for f in field_names:
        if f not in proto.fields:
            raise SimulationError(
                f"protocol {proto.ref} has no field {f!r}; fields are {sorted(proto.fields)}"
            )
    if calibration_views < 1:
        raise SimulationError(f"calibration_views must be at least 1, found {calibration_views}")
    if workers < 1:
        raise SimulationError(f"--workers must be at least 1, found {workers}")
    spec = video or default_video_spec(proto)
    rates = events or EventRates()
    out = Path(out_dir)
    truth_root = out / TRUTH_DIR
    face_model = face if isinstance(face, FaceModel) else _locate(face)
    t_face = time.perf_counter()

    sessions: list[dict[str, Any]] = []
    take_jobs: list[TakeJob] = []
    cal_jobs: list[_CalibrationJob] = []
    for subject in subject_ids(subjects):
        height = subject_height_m(proto, seed, subject)
        iris_seed = _crc(f"{seed}:{subject}") & 0x7FFFFFFF
        for fname in field_names:
            sid = f"{subject}-{fname}"
            sdir = out / sid
            takes = select_takes(proto, fname, kinds, max_takes, take_glob)
            jobs = [
                TakeJob(
                    proto,
                    sid,
                    subject,
                    height,
                    t,
                    spec,
                    rates,
                    seed,
                    sdir,
                    truth_root / sid,
                    iris_seed=iris_seed,
                )
                for t in takes
            ]
            rear = take_geometry(jobs[0]).rear_camera
            cal = _CalibrationJob(sid, sdir / CALIBRATION_DIR, rear, seed, calibration_views)
            sessions.append(
                {
                    "id": sid,
                    "subject": subject,
                    "height": height,
                    "field": fname,
                    "dir": sdir,
                    "jobs": jobs,
                    "cal": cal,
                    "rear": rear,
                }
            )
            take_jobs += jobs
            cal_jobs.append(cal)
            write_session_info(
                sdir,
                SessionInfo(
                    session_id=sid,
                    subject=subject,
                    height_m=height,
                    field=fname,
                    protocol_name=proto.name,
                    protocol_version=proto.version,
                    phone_model="simulated",
                    calibration=f"{CALIBRATION_DIR}/",
                    consent=Consent(recorded=True, form_id=f"SIM-CONSENT-{subject}", date=CAPTURED_ON),
                    captured_on=CAPTURED_ON,
                ),
            )

    records: dict[tuple[str, str], dict[str, Any]] = {}
    pending: list[Any] = []
    for job in take_jobs:
        rec = finished_take(job, face_model)
        if rec is None:
            pending.append(job)
        else:
            records[(job.session_id, job.take.take_id)] = rec
    resumed = len(records)
    pending += [c for c in cal_jobs if not c.done()]
    failures: list[tuple[str, str, str]] = []
    for job, result in _run_all(pending, face_model, workers, progress):
        key = (job.session_id, job.take.take_id if isinstance(job, TakeJob) else "calibration")
        if isinstance(result, BaseException):
            log.error("%s %s failed: %s", key[0], key[1], result)
            failures.append((key[0], key[1], f"{type(result).__name__}: {result}"))
        elif isinstance(job, TakeJob):
            records[key] = result
    t_jobs = time.perf_counter()

    for s in sessions:
        done = [j for j in s["jobs"] if (s["id"], j.take.take_id) in records]
        write_takes_table(s["dir"], [(j.take.take_id, j.take.video_file, j.take.apriltag_file) for j in done])
        doc = _session_truth(
            proto, s, spec, rates, seed, face_model, [records[(s["id"], j.take.take_id)] for j in done]
        )
        write_text_atomic(truth_root / s["id"] / TRUTH_FILE, json.dumps(doc, sort_keys=True, indent=1) + "\n")
    t_end = time.perf_counter()
    return StudyResult(
        out_dir=out,
        sessions=tuple(s["dir"] for s in sessions),
        truth_dir=truth_root,
        takes_rendered=len([j for j in pending if isinstance(j, TakeJob)])
        - len([f for f in failures if f[1] != "calibration"]),
        takes_resumed=resumed,
        failures=tuple(failures),
        seconds=t_end - t_start,
        timings_s={"face": t_face - t_start, "jobs": t_jobs - t_face, "write": t_end - t_jobs},
    )


def _locate(path: Path | str | None) -> FaceModel:
    name, rgb = load_face_image(path)
    return locate_face(rgb, name)


def _run_all(jobs: list[Any], face: FaceModel, workers: int, progress: bool):  # type: ignore[no-untyped-def]
    """Yield (job, result or exception) in job order; one failing job never stops the others."""
    bar = None
    if progress and jobs:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="take", desc="simulate")
    try:
        if workers <= 1 or len(jobs) <= 1:
            _init_worker(face, single_thread=False)
            for job in jobs:
                try:
                    res: Any = _run_job(job)
                except Exception as exc:  # one broken take fails that take, not the run
                    res = exc
                if bar:
                    bar.update(1)
                yield job, res
            return
        ctx = multiprocessing.get_context("spawn")  # mediapipe's threads make fork unsafe
        with cf.ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(face,)
        ) as pool:
            futures = [pool.submit(_run_job, job) for job in jobs]
            for _fut in cf.as_completed(futures):
                if bar:
                    bar.update(1)
            for job, fut in zip(jobs, futures):
                err = fut.exception()
                yield job, (err if err is not None else fut.result())
    finally:
        if bar:
            bar.close()


def _session_truth(
    proto: Protocol,
    s: dict[str, Any],
    spec: VideoSpec,
    rates: EventRates,
    seed: int,
    face: FaceModel,
    takes: list[dict[str, Any]],
) -> dict[str, Any]:
    front = front_camera(spec)
    rear: PinholeCamera = s["rear"]
    board = CharucoSpec()
    return {
        "simulator": {"name": "ciskit simulate", "render_version": RENDER_VERSION},
        "session_id": s["id"],
        "subject": s["subject"],
        "height_m": s["height"],
        "field": s["field"],
        "protocol": {"name": proto.name, "version": proto.version, "sha256": proto.sha256},
        "seed": seed,
        "face": {"name": face.name, "sha256": face.sha256},
        "front_camera": {**front.to_dict(), "hfov_deg": front.hfov_deg, "orientation": "display"},
        "rear_camera": {**rear.to_dict(), "orientation": "as stored (upright, no EXIF)"},
        "video": asdict(spec),
        "event_rates_per_s": asdict(rates),
        "calibration": {"folder": f"{CALIBRATION_DIR}/", "board": asdict(board), "views": s["cal"].n_views},
        "conventions": {
            "world": "protocols.schema: origin on the floor below the highlight centre, x right along the wall, "
            "y up, z into the room; metres, degrees",
            "camera_pose": "R_world is world-from-camera (columns: image x right, y down, optical axis), "
            "X_cam = R_world^T (X_world - C_world_m)",
            "apriltag_pose": "pupil_apriltags: X_cam = pose_R X_tag + pose_t_m; tag x right, y down, z into the screen",
            "pixels": "OpenCV: pixel centres at integers; video truth in display orientation",
        },
        "truth_columns": {f.name: TRUTH_COLUMNS[f.name] for f in TRUTH_SCHEMA},
        "takes": takes,
    }
