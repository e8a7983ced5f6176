# Every knob of the pipeline. One section per stage (or shared concept) so that an
# unrelated edit does not rerun a stage. Units: mm, rad, s. Loaded through robot/config.py.

# Geometry and the bounds the controller enforces (SPEC §2; the authors' published robot).
robot:
  n_segments: 5
  c_mm: [92.0, 108.0, 123.5, 140.0, 156.0]   # structural width per segment, base to tip
  length_offset_mm: 8.0                       # fixed segment length beyond the racks
  rack_min_mm: 10.0
  rack_max_mm: 160.0
  rate_limit_mm: 1.5                          # max |Δq| per rack per control step
  # q_L in [f_min(q_R), f_max(q_R)], ascending polynomial coefficients per segment.
  # Default: |q_L - q_R| <= 0.55 c_i + 0.35 q_R - 0.0008 q_R^2. Refitted by `calibrate`.
  bounds:
    f_min:
      - [-50.60, 0.65, 0.0008]
      - [-59.40, 0.65, 0.0008]
      - [-67.93, 0.65, 0.0008]
      - [-77.00, 0.65, 0.0008]
      - [-85.80, 0.65, 0.0008]
    f_max:
      - [50.60, 1.35, -0.0008]
      - [59.40, 1.35, -0.0008]
      - [67.93, 1.35, -0.0008]
      - [77.00, 1.35, -0.0008]
      - [85.80, 1.35, -0.0008]

# Overhead camera: the twin renders it, the bench captures it, curation reads it.
camera:
  fps: 30.0
  width: 1280
  height: 720
  hfov_deg: 56.0
  dist: [-0.08, 0.02, 0.0005, -0.0003, 0.0]
  height_mm: 1700.0
  look_at_mm: [0.0, 350.0]
  tilt_deg: [1.5, -1.0]
  marker: apriltag
  tag_family: APRILTAG_36h11
  tag_size_mm: 40.0
  node_tag_ids: [0, 1, 2, 3, 4, 5]
  board_family: APRILTAG_16h5
  board_tag_size_mm: 60.0
  board:
    0: [-800.0, -100.0]
    1: [800.0, -100.0]
    2: [-800.0, 800.0]
    3: [800.0, 800.0]
  obstacle_family: APRILTAG_25h9
  obstacle_tag_id: 0
  latency_ms: 70.0

# MLflow experiment that every stage logs to (URI: MLFLOW_TRACKING_URI, else <repo>/mlflow.db).
tracking:
  experiment: spatiocoupled
