# The capture protocol of Du, Zhang, Zhang and Liu, "Location estimation from an indoor selfie".
# Units: metres and degrees. World frame per field: origin on the floor below the highlight centre,
# x along the wall (right when facing it), y up, z into the room. Rows count away from the wall.
name: paper
# v2 (December 2026): the zero pose faces the highlight (poses.zero_faces); validity openness_min 0.3,
# spot_area_rel_min 0.5. v1 faced the wall; sessions recorded under v1 name it in session.yaml and are refused.
version: 2
description: >
  Three fields S1..S3, each with one bright rectangle; 8x8 floor regions; position runs at pose (0, 0) in
  every region (three training positions and the centre), pose runs of all 27 poses at R(4, 4).

grid: {rows: 8, cols: 8}

fields:
  S1:
    highlight: {kind: window, width_m: 2.80, height_m: 1.60, centre_height_m: 1.50}
    region_side_m: 0.90
    grid_near_m: 0.60
    apriltag: {family: tag36h11, id: 1, size_m: 0.40}
    indistinguishable_rows: [8]
  S2:
    highlight: {kind: projected_screen, width_m: 1.30, height_m: 1.20, centre_height_m: 1.40}
    region_side_m: 0.50
    grid_near_m: 0.40
    apriltag: {family: tag36h11, id: 2, size_m: 0.30}
    indistinguishable_rows: [8]
  S3:
    highlight: {kind: screen, width_m: 0.55, height_m: 0.33, centre_height_m: 1.45}
    region_side_m: 0.25
    grid_near_m: 0.30
    apriltag: {family: tag36h11, id: 3, size_m: 0.15}
    indistinguishable_rows: [8]

poses:
  yaw_deg: [-60, -45, -30, -15, 0, 15, 30, 45, 60]
  pitch_deg: [-30, 0, 30]
  roll_deg: 0
  # At zero pose the subject faces the bright rectangle's centre, body turned about the vertical, head level:
  # the mission's "facing a bright rectangle". Yaw and pitch turn the head from there. (v1 faced the wall
  # everywhere, which at side regions held the eyes up to 45 degrees in their orbits and filmed the face
  # from as far to the side; `zero_faces: wall` keeps that convention.)
  zero_faces: highlight

# Offsets from the region centre, in units of the region side. The centre is always the test position.
positions:
  training:
    t1: [-0.25, -0.25]
    t2: [0.25, -0.25]
    t3: [0.0, 0.25]

runs:
  position_pose_deg: [0, 0]
  pose_region: [4, 4]
  pose_positions: [t1, t2, t3, centre]

take:
  min_duration_s: 15
  fps: 60
  width: 3840
  height: 2160
  fps_tolerance: 0.5

subject_heights_m: [1.50, 1.95]

# Per-crop validity thresholds (see labeling/); scores are defined there.
validity:
  sharpness_min: 5.0  # edge steepness: the real eye photo in tests scores 11.0, its blurred copies 3.2-4.2 (not calibrated on 4K takes)
  motion_blur_max: 0.7
  sharpness_rel_min: 0.76  # the frame's edge steepness over the take's own median (labeling.with_take_measures)
  blur_openness_min: 0.45
  blur_openness_rel_min: 0.85
  openness_min: 0.3  # v2: 0.35 closed eyes mid-blink that the simulator still had half open
  spot_area_min_px: 6
  spot_occluded_max: 0.25
  spot_edge_cut_max: 0.3
  spot_hidden_max: 0.7
  spot_area_rel_min: 0.5  # v2: 0.4 let spots with 40-45 % hidden (a half-size piece left) through
  exposure_over_max: 0.2
  exposure_under_max: 0.6
  face_score_min: 0.5

# Acceptance of an AprilTag photo for the phone pose (see capture/).
phone_pose:
  tag_min_side_px: 40
  tag_border_margin_px: 4
  reprojection_max_px: 2.0
  ambiguity_ratio_min: 3.0
  decision_margin_min: 30
