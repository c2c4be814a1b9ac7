# A small protocol for tests and `make demo`: one field like the paper's S2, a 3x3 grid, three yaws,
# short 1080p/30 takes. Same conventions as paper.yaml.
name: demo
# v2 (December 2026): the zero pose faces the highlight (poses.zero_faces); validity openness_min 0.3,
# spot_area_rel_min 0.5. v1 faced the wall; sessions recorded under v1 name it in session.yaml and are refused.
version: 2
description: >
  One field (D2, the paper's S2 highlight) on a coarse 3x3 grid; 2 s takes at 30 fps, 1920x1080.

grid: {rows: 3, cols: 3}

fields:
  D2:
    highlight: {kind: projected_screen, width_m: 1.30, height_m: 1.20, centre_height_m: 1.40}
    region_side_m: 0.90
    grid_near_m: 0.60
    apriltag: {family: tag36h11, id: 2, size_m: 0.30}
    indistinguishable_rows: []

poses:
  yaw_deg: [-30, 0, 30]
  pitch_deg: [0]
  roll_deg: 0
  # At zero pose the subject faces the bright rectangle's centre, body turned about the vertical, head level:
  # the mission's "facing a bright rectangle". Yaw and pitch turn the head from there. (v1 faced the wall
  # everywhere, which at side regions held the eyes up to 45 degrees in their orbits and filmed the face
  # from as far to the side; `zero_faces: wall` keeps that convention.)
  zero_faces: highlight

positions:
  training:
    t1: [-0.25, -0.25]
    t2: [0.25, -0.25]
    t3: [0.0, 0.25]

runs:
  position_pose_deg: [0, 0]
  pose_region: [2, 2]
  pose_positions: [t1, t2, t3, centre]

take:
  min_duration_s: 2
  fps: 30
  width: 1920
  height: 1080
  fps_tolerance: 0.5

subject_heights_m: [1.55, 1.90]

# Validity thresholds (scores in labeling/validity.py), set on simulated 1920x1080 demo takes through real
# ingest (benchmarks/validity_eval.py, seeds 11-15; reported on 16-20): blur is judged against the take
# itself (sharpness_rel: the frame's edge steepness over the take's median, ~1 when sharp), with an absolute
# floor on sharpness (edge steepness in limbus radii per edge width); see docs/labeling.md for what each reaches.
validity:
  sharpness_min: 1.8
  motion_blur_max: 0.9
  sharpness_rel_min: 0.76
  blur_openness_min: 0.45
  blur_openness_rel_min: 0.85
  openness_min: 0.3  # v2: 0.35 closed eyes mid-blink that the simulator still had half open
  spot_area_min_px: 6
  spot_occluded_max: 0.3
  spot_edge_cut_max: 0.4
  spot_hidden_max: 0.7
  spot_area_rel_min: 0.5  # v2: 0.4 let spots with 40-45 % hidden (a half-size piece left) through
  exposure_over_max: 0.2
  exposure_under_max: 0.6
  face_score_min: 0.5

phone_pose:
  tag_min_side_px: 40
  tag_border_margin_px: 4
  reprojection_max_px: 2.0
  ambiguity_ratio_min: 3.0
  decision_margin_min: 30
