"""capture: session folders -> per-take records: probe, decode, eyes, crops, measurements, phone pose.

Public face (imported lazily, so ``import capture`` stays cheap for the CLI):

* session contract: :func:`load_session`, :class:`Session`, :class:`SessionError`, :class:`ConsentError`,
  :func:`check_coverage`;
* records: ``TAKE_SCHEMA``, ``CROP_SCHEMA``, ``ERROR_SCHEMA``, ``CROP_IRIS_RADII``, ``EYES``,
  :func:`planned_take_columns` and the :class:`CaptureError` family;
* ingest: :func:`plan_ingest`, :func:`ingest_take`, :func:`write_session_errors`, :func:`record_crash`,
  :class:`IngestOptions`, :class:`IngestPlan`, :class:`TakeJob`, :class:`TakeOutcome`;
* work-dir readers: :func:`read_takes`, :func:`read_errors`, :func:`crop_shards`, :func:`read_crops`;
* building blocks: :func:`probe_video`, :func:`iter_frames`, :func:`display_orientation`, :class:`FaceLocator`, :class:`EyeFinder`,
  :func:`cut_crop`, :func:`decode_crop`, :func:`measure_crop`, :func:`estimate_phone_pose`,
  :func:`calibrate_charuco`, :func:`read_camera_yaml`, :func:`write_camera_yaml`.

The simulator has its own public face, :mod:`capture.simulate`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # real imports for type checkers; at run time names load on first use
    from capture.calibrate import (
        BoardSpec,
        CameraIntrinsics,
        calibrate_charuco,
        read_board_yaml,
        read_camera_yaml,
        session_intrinsics,
        write_camera_yaml,
    )
    from capture.coverage import (
        CoverageReport,
        check_coverage,
    )
    from capture.crops import (
        EyeCrop,
        crop_px_per_mm,
        crop_video,
        cut_crop,
        decode_crop,
        encode_crop,
    )
    from capture.decode import (
        DecodedFrame,
        Orientation,
        display_orientation,
        iter_frames,
    )
    from capture.eyes import (
        EyeFinder,
        EyeState,
        FaceLocator,
        FrameEyes,
        default_model_path,
    )
    from capture.ingest import (
        INGEST_VERSION,
        IngestOptions,
        IngestPlan,
        SessionProblem,
        TakeJob,
        TakeOutcome,
        ingest_pool,
        ingest_take,
        plan_ingest,
        record_crash,
        write_session_errors,
    )
    from capture.measure import (
        CropMeasures,
        measure_crop,
    )
    from capture.phone_pose import (
        PhonePose,
        estimate_phone_pose,
        rotation_angle_deg,
    )
    from capture.probe import (
        VideoProbe,
        check_probe,
        probe_video,
        sha256_file,
    )
    from capture.records import (
        CROP_IRIS_RADII,
        CROP_SCHEMA,
        ERROR_SCHEMA,
        EYES,
        LIMBUS_RADIUS_MM,
        SCHEMA_VERSION,
        TAKE_SCHEMA,
        CalibrationError,
        CaptureError,
        DecodeError,
        LocatorError,
        PhonePoseError,
        ProbeError,
        planned_take_columns,
    )
    from capture.session import (
        ConsentError,
        Session,
        SessionError,
        SessionInfo,
        SessionTake,
        load_session,
        read_session_info,
        write_session_info,
        write_takes_table,
    )
    from capture.workdir import (
        crop_shards,
        read_crops,
        read_errors,
        read_takes,
    )


_EXPORTS = {
    "capture.session": [
        "ConsentError",
        "Session",
        "SessionError",
        "SessionInfo",
        "SessionTake",
        "load_session",
        "read_session_info",
        "write_session_info",
        "write_takes_table",
    ],
    "capture.coverage": ["CoverageReport", "check_coverage"],
    "capture.records": [
        "CROP_IRIS_RADII",
        "CROP_SCHEMA",
        "ERROR_SCHEMA",
        "EYES",
        "LIMBUS_RADIUS_MM",
        "SCHEMA_VERSION",
        "TAKE_SCHEMA",
        "CalibrationError",
        "CaptureError",
        "DecodeError",
        "LocatorError",
        "PhonePoseError",
        "ProbeError",
        "planned_take_columns",
    ],
    "capture.ingest": [
        "INGEST_VERSION",
        "IngestOptions",
        "IngestPlan",
        "SessionProblem",
        "TakeJob",
        "TakeOutcome",
        "ingest_pool",
        "ingest_take",
        "plan_ingest",
        "record_crash",
        "write_session_errors",
    ],
    "capture.workdir": ["crop_shards", "read_crops", "read_errors", "read_takes"],
    "capture.probe": ["VideoProbe", "check_probe", "probe_video", "sha256_file"],
    "capture.decode": ["DecodedFrame", "Orientation", "display_orientation", "iter_frames"],
    "capture.eyes": ["EyeFinder", "EyeState", "FaceLocator", "FrameEyes", "default_model_path"],
    "capture.crops": ["EyeCrop", "crop_px_per_mm", "crop_video", "cut_crop", "decode_crop", "encode_crop"],
    "capture.measure": ["CropMeasures", "measure_crop"],
    "capture.phone_pose": ["PhonePose", "estimate_phone_pose", "rotation_angle_deg"],
    "capture.calibrate": [
        "BoardSpec",
        "CameraIntrinsics",
        "calibrate_charuco",
        "read_board_yaml",
        "read_camera_yaml",
        "session_intrinsics",
        "write_camera_yaml",
    ],
}
_WHERE = {name: mod for mod, names in _EXPORTS.items() for name in names}

__all__ = [
    "BoardSpec",
    "CROP_IRIS_RADII",
    "CROP_SCHEMA",
    "CalibrationError",
    "CameraIntrinsics",
    "CaptureError",
    "ConsentError",
    "CoverageReport",
    "CropMeasures",
    "DecodeError",
    "DecodedFrame",
    "ERROR_SCHEMA",
    "EYES",
    "EyeCrop",
    "EyeFinder",
    "EyeState",
    "FaceLocator",
    "FrameEyes",
    "INGEST_VERSION",
    "IngestOptions",
    "IngestPlan",
    "LIMBUS_RADIUS_MM",
    "LocatorError",
    "Orientation",
    "PhonePose",
    "PhonePoseError",
    "ProbeError",
    "SCHEMA_VERSION",
    "Session",
    "SessionError",
    "SessionInfo",
    "SessionProblem",
    "SessionTake",
    "TAKE_SCHEMA",
    "TakeJob",
    "TakeOutcome",
    "VideoProbe",
    "calibrate_charuco",
    "check_coverage",
    "check_probe",
    "crop_px_per_mm",
    "crop_shards",
    "crop_video",
    "cut_crop",
    "decode_crop",
    "default_model_path",
    "display_orientation",
    "encode_crop",
    "estimate_phone_pose",
    "ingest_pool",
    "ingest_take",
    "iter_frames",
    "load_session",
    "measure_crop",
    "plan_ingest",
    "planned_take_columns",
    "probe_video",
    "read_board_yaml",
    "read_camera_yaml",
    "read_crops",
    "read_errors",
    "read_session_info",
    "read_takes",
    "record_crash",
    "rotation_angle_deg",
    "session_intrinsics",
    "sha256_file",
    "write_camera_yaml",
    "write_session_errors",
    "write_session_info",
    "write_takes_table",
]


def __getattr__(name: str) -> Any:
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'capture' has no attribute {name!r}")
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
