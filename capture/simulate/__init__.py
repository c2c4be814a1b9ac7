"""capture.simulate: synthetic takes with known ground truth.

Physics core (cornea ray tracer, take geometry, spot sweeps) first; the video simulator adds its names below.
"""

from capture.simulate.cornea import (
    CAP_DEPTH_MM,
    ECCENTRICITY,
    LIMBUS_RADIUS_MM,
    R_MM,
    EyeRender,
    EyeScene,
    P,
    SceneError,
    SpotMeasure,
    intersect_cornea,
    measure_spot,
    project_to_crop,
    reflect,
    render_eye,
    spot_area_mm2,
)
from capture.simulate.geometry import (
    GeometryError,
    PhonePose,
    SubjectPose,
    apex_world_m,
    build_eye_scene,
    eye_crop_in_frame,
    eye_positions_world,
    eye_target_path,
    gaze_rotation,
    head_rotation,
    limbus_centre_world_m,
    selfie_phone_pose,
)
from capture.simulate.sweep import SWEEP_COLUMNS, SweepError, read_sweep, spot_sweep, write_sweep

__all__ = [
    "CAP_DEPTH_MM",
    "SWEEP_COLUMNS",
    "ECCENTRICITY",
    "LIMBUS_RADIUS_MM",
    "P",
    "R_MM",
    "EyeRender",
    "EyeScene",
    "GeometryError",
    "PhonePose",
    "SceneError",
    "SpotMeasure",
    "SubjectPose",
    "SweepError",
    "apex_world_m",
    "build_eye_scene",
    "eye_crop_in_frame",
    "eye_positions_world",
    "eye_target_path",
    "gaze_rotation",
    "head_rotation",
    "intersect_cornea",
    "limbus_centre_world_m",
    "measure_spot",
    "project_to_crop",
    "read_sweep",
    "reflect",
    "render_eye",
    "selfie_phone_pose",
    "spot_area_mm2",
    "spot_sweep",
    "write_sweep",
]

# The video simulator (synthetic capture rig): sessions in the real layout plus a ground-truth sidecar.
from capture.simulate.charuco import CharucoSpec, write_calibration  # noqa: E402
from capture.simulate.face import (  # noqa: E402
    EventRates,
    FaceError,
    FaceLandmarks,
    FaceModel,
    InjectedEvent,
    load_face_image,
    locate_face,
)
from capture.simulate.rig import (  # noqa: E402
    TRUTH_COLUMNS,
    TRUTH_DIR,
    TRUTH_FILE,
    SimulationError,
    StudyResult,
    default_video_spec,
    simulate_study,
)
from capture.simulate.tagphoto import REAR_CAMERA, PinholeCamera, RenderError, render_tag_photo  # noqa: E402
from capture.simulate.take import TRUTH_SCHEMA, TakeJob, front_camera, simulate_take, view_angle_deg  # noqa: E402
from capture.simulate.video import PlanarFrame, VideoSpec, VideoSpecError, VideoWriter  # noqa: E402

__all__ += [
    "REAR_CAMERA",
    "TRUTH_COLUMNS",
    "TRUTH_DIR",
    "TRUTH_FILE",
    "TRUTH_SCHEMA",
    "CharucoSpec",
    "EventRates",
    "FaceError",
    "FaceLandmarks",
    "FaceModel",
    "InjectedEvent",
    "PinholeCamera",
    "PlanarFrame",
    "RenderError",
    "SimulationError",
    "StudyResult",
    "TakeJob",
    "VideoSpec",
    "VideoSpecError",
    "VideoWriter",
    "default_video_spec",
    "front_camera",
    "load_face_image",
    "locate_face",
    "render_tag_photo",
    "simulate_study",
    "simulate_take",
    "view_angle_deg",
    "write_calibration",
]
