# Every knob of the pipeline. One section per stage (or shared concept) so that an
# unrelated edit does not rerun a stage. Units: mm, rad, s. Loaded through robot/config.py.
# Order: shared concepts (robot, camera, vision, difficulty, tracking), the benches (twin,
# robot), then the pipeline's stages in pipeline order (dvc.yaml).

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

# Marker detection and camera-to-table mapping (robot/vision, docs/vision.md).
vision:
  corner_refine: edges     # edges (sub-pixel border lines, measured best) | contour | subpix | none | apriltag
  subpix_window_px: 3
  adaptive_win_min: 13     # one adaptive-threshold scale: ~3x faster than OpenCV's default three
  adaptive_win_max: 13
  adaptive_win_step: 10
  min_perimeter_rate: 0.04
  max_perimeter_rate: 0.5
  node_tag_height_mm: 0.0  # marker heights above the table plane
  obstacle_tag_height_mm: 0.0
  board_tag_height_mm: 0.0
  blob_gray_threshold: 200
  blob_hsv_lo: [18, 80, 80]
  blob_hsv_hi: [40, 255, 255]
  blob_min_area_px: 12
  blob_max_area_px: 4000
  blob_min_fill: 0.55        # area / bounding box (a disc: 0.785): rejects rings and tag quiet zones
  blob_max_aspect: 1.8
  blob_min_area_ratio: 0.4   # smaller than this x the N+1 largest blobs' median: not a node
  blob_merge_ratio: 1.35     # larger: several nodes merged, the chain stops there
  blob_max_chord_mm: 190.0   # chaining: longest segment chord (length offset + rack max + margin)
  blob_max_bend_rad: 4.5     # chaining: largest bend of one segment (the twin's forced bending reaches ~3.8)
  fallback_passes: true     # a missed node tag: cv2.aruco default parameters, then CLAHE-normalised, merged in
  clahe_clip: 2.0
  clahe_tile: 8
  upscale_max_px: 400000   # ROI windows up to this many pixels also get a 2x upscaled pass ...
  upscale_below_side_px: 30.0  # ... when the tags found there are smaller than this (px side) or none
  calib_frames_per_session: 12
  calib_max_sessions: 8
  refine_intrinsics: false

# Difficulty levels of configurations (robot/kinematics/difficulty.py, docs/twin.md): shared by
# the twin's fidelity report, the tracking targets and curation.
difficulty:
  easy_max_bend_rad: 0.30
  easy_min_margin_mm: 15.0
  extreme_min_bend_rad: 0.65
  extreme_max_margin_mm: 5.0
  max_batches: 200

# MLflow experiment that every stage logs to (URI: MLFLOW_TRACKING_URI, else <repo>/mlflow.db).
tracking:
  experiment: spatiocoupled

# Which run profile made these params (robot/profiles.py: profiles/<name>.yaml sets it); the
# report prints it in RESULTS.md. `default` is this file as committed.
profile: default

# Digital twin (SPEC §4; robot/sim, docs/twin.md). Each effect is its own block with a switch;
# every switch off is E1, the ideal plant that equals PCC.
sim:
  plant:
    stiffening:          # E2: stored distal rack stiffens proximal segments
      enabled: true
      gain: 0.04
    forced_bending:      # E3: proximal bend beyond the channel clearance bends the distal rack
      enabled: true
      theta0_rad: 0.30      # channel clearance: no forced bending below this proximal bend
      excess_cap: 0.3      # saturation of max(0,|θ|−θ₀)^power (rad^power): bounded cascade
      gain_pos: 6.0         # for a proximal bend toward +x
      gain_neg: 3.5         # toward -x (the channels are not symmetric)
      power: 2.0
      rack_share: 1.0       # all of it scales with the obstructed rack's stored length
      obstructed: outer
      cascade: true
    friction:            # E4: table friction -> moments both ways along the backbone, stick-slip
      enabled: true
      compliance_rad_per_mm: 6.0e-6
      relax_s: 0.08
      stick_speed_mm_s: 0.5
    neutral_slip:        # E5: parasitic translation / non-uniform curvature near theta = 0
      enabled: true
      width_rad: 0.12
      translation_mm: 0.6
      curvature_rad: 0.02
      correlation_s: 0.3
    actuators:           # E6: servo lag, rate limit, backlash, quantisation
      enabled: true
      tau_s: 0.03
      rate_mm_s: 90.0
      backlash_mm: 0.3
      quantum_mm: 0.05
    limits:              # E7: hidden jam / snap limits near the controller's bounds
      enabled: true
      jam_offset_mm: 2.0
      jam_offset_sd_mm: 1.0
      snap_excess_mm: 4.0
      slip_mm: 3.0
    degradation:         # E8: per-session drift of stiffness, friction, limits
      enabled: true
      stiffness_drift_per_session: -0.02
      friction_drift_per_session: 0.03
      limit_drift_mm_per_session: -0.3
      session_sd: 0.02
  camera:                # E9: the rendered overhead image
    distortion: true
    tilt: true
    table_level: 110
    robot_level: 60
    robot_width_mm: 14.0
    blob_level: 235
    blob_diameter_mm: 22.0
    quiet_zone_cells: 1.0
    obstacle_level: 40
    obstacle_tag_size_mm: 50.0
    noise: true
    noise_sigma: 2.0
    noise_bank: 8
    blur: true
    blur_sigma_px: 0.6
    brightness: true
    brightness_amplitude: 0.08
    brightness_period_s: 40.0
    brightness_offset_sd: 3.0
    occlusion: true
  capture:               # SimBench's capture effects: dropped frames, latency jitter, frame retention
    drop_probability: 0.01
    latency_jitter_ms: 3.0
    keep_frames_s: 2.0
    first_capture_ms: 0.0

# The real bench (robot/bench/serial.py, robot/bench/emulated.py, docs/bench.md, docs/protocol.md): servos over a serial
# link, the overhead camera, safety. `--bench emulator` runs the same code against the emulator.
bench:
  port: auto                    # e.g. /dev/serial/by-id/usb-...; auto: probe (robot find-port)
  baud: 1000000
  timeout_s: 0.1                # per attempt, request -> reply; 20 ms gave 0.7-4.5 % spurious timeouts (docs/bench.md)
  limit_margin_mm: 5.0          # the controller's own limits: rack range widened by this
  reset_tolerance_mm: 5.0       # after a controller reset: largest servo jump that keeps the calibration
  retries: 3                    # extra attempts per request (same sequence number)
  reconnect_timeout_s: 5.0      # a dropped port must come back within this (else fault)
  reconnect_backoff_s: 0.05     # first wait between reopen attempts of a dropped port (doubles, <= 0.5 s)
  watchdog_ms: 200              # firmware holds position when commands stop this long
  control_hz: 50.0              # control rate: robot record, the robot, and collect's babbling on the twin
  home_mm: [70.0]               # home pose: one value for every rack, or 2N values
  return_speed_mm_s: 10.0       # slow return home on exit, Ctrl-C, e-stop
  calibration_file: calibration/servos.json
  counts_per_mm: [40.96]        # drive train: encoder counts per mm of rack (one or 2N values)
  reference_mm: 70.0            # rack extension in the calibration reference pose (straight jig)
  camera:
    source: "0"                 # device index, video file or URL
    grayscale: true
    lost_after_s: 0.5           # no frame this long -> camera lost -> hold
    abort_after_s: 5.0          # lost this long -> fault, run stops
    reconnect_backoff_s: 0.2
    buffer_s: 3.0
    loop_file: false
  emulator:                     # --bench emulator: plant + firmware emulator on a pty + rendered camera
    time_scale: 1.0             # simulated s per wall s
    seed: 0
    session_index: 0
    calibration_file: calibration/servos_sim.json
    firmware:
      counts_per_mm: 40.96
      offset_spread_counts: 2000
      travel_min_mm: 5.0
      travel_max_mm: 165.0
      power_up_mm: 70.0           # the emulated robot powers up in the reference pose
      physics_hz: 100.0
      name: robot-emu
      watchdog_ms: 200            # the firmware's power-up watchdog until the host sets one (the rig sets bench.watchdog_ms)
      faults:                     # fault injection (probabilities per frame, delays in wall s): all off
        drop_rx: 0.0              # host frame lost before the firmware sees it
        corrupt_rx: 0.0           # one byte of a host frame flipped (the firmware NACKs BAD_CRC)
        drop_tx: 0.0              # reply lost
        corrupt_tx: 0.0           # one byte of a reply flipped
        late_prob: 0.0            # reply held back by late_s
        late_s: 0.0
        garbage_prob: 0.0         # random bytes written before a reply
        garbage_max: 32

# Twin fidelity report (stages/twin_fidelity.py): PCC vs plant per difficulty, and headroom.
fidelity:
  seed: 7
  n_configs: 200
  fd_step_mm: 0.01
  headroom:
    n_targets: 30
    steps: 400
    start_q_mm: 70.0
    damping: 0.1           # small: the loop's fixed point is e = 0 whatever λ; 0.01 stalls the oracle at singular states
    steady_window: 50
    fail_threshold_mm: 2.0
  ladder:                  # loop ladder (stages/loop_ladder.py, robot/experiments/ladder.py): headroom loop -> evaluation loop, one difference per rung
    levels: [extreme]      # the level whose oracle gap (headroom 2.84 vs evaluation 9.41 mm) issue 24 asks about
    controllers: [PHY, ORACLE]
    targets_per_level: 6   # a stated subset of the evaluation's 20 (its first n, spread over evaluate.tracking.seeds as the evaluation spreads them): ~170 episodes, 36 with vision

# Motor babbling on the twin (robot/data/collect.py, robot/data/babbling.py; docs/curation.md).
# Session k: schedule seed [seed, k], twin seed seed + k, twin session_index k (E8 drift grows with k).
collect:
  source: twin                   # twin: babble on the twin below | bench: the sessions `robot record` wrote (SPEC §5)
  bench_dir: data/bench_sessions # DVC-tracked bench sessions (source: bench), one folder per session
  n_sessions: 12
  steps_per_session: 7500        # control steps per session (150 s at bench.control_hz 50 Hz, ≈ 4500 frames)
  seed: 1000
  degraded_sessions: [6, 7, 8, 9, 10, 11]  # run with sim.plant.degradation on; the others with it off
  q0_mm: 70.0
  workers: 0                     # parallel sessions (0: all cores)
  id_prefix: sim
  frame_stamp: host_receipt      # frames stamped when the recorder receives them (capture + latency)
  servo_tau_s: [0.02, 0.06]      # sim.plant.actuators.tau_s drawn uniformly per session ([]: params' value)
  babbling:
    episode_steps: [300, 900]    # length of a random-walk episode
    walk:
      speed_mm: [0.1, 1.5]       # per-step speed, drawn per leg (varied step sizes)
      dwell_steps: [0, 40]       # pause after each leg
      local_fraction: 0.5        # legs to a nearby goal; the rest to a uniform feasible goal
      local_radius_mm: 25.0
      max_leg_steps: 400
      min_segment_mean_mm: 40.0  # goals keep (qL+qR)/2 >= this per segment: 40 mm node tags would overlap
      dither_mm: 0.0             # ±uniform per rack on every walk step: decorrelates Δq_cmd from Δq_hist (issue 12).
                                 # Off by default: measured at 0.4 mm, the camera-latency estimate of curation went
                                 # 0.6 -> 2.06 frames off (frame-to-frame alignment), and the models' Jacobian scale fell
                                 # to 0.5 of the oracle's (docs/curation.md, docs/control.md)
      easy_fraction: 0.2         # legs to an Easy goal (|θ_i| <= easy_bend_rad on every segment)
      easy_bend_rad: 0.3         # the Easy legs' bend range: ≤ difficulty.easy_max_bend_rad (checked), equal by choice
      flip_fraction: 0.15        # legs that reverse one segment's bend (cross the forced-bending sign flip)
    probe:                       # boundary probing: the ONLY commands past the controller's f_min/f_max
      fraction: 0.5              # share of episodes that probe (one segment's left rack, others hold)
      overshoot_mm: [1.0, 9.0]   # commanded past the bound (clipped to the rack range, rate-limited)
      speed_mm: 0.3              # per-step push speed near the bound
      hold_steps: [5, 25]
      q_right_margin_mm: 10.0
      approach_inside_mm: 6.0

# Raw session recording (robot/session, docs/session-format.md): one writer for twin and bench.
session:
  video_codec: MJPG        # MJPG (crash-safe AVI, default: measured in docs/vision.md) | FFV1 | mp4v
  jpeg_quality: 80         # measured: same pose accuracy as q95 at 1/3 the size (docs/vision.md)
  flush_interval_s: 1.0    # streams flushed + fsynced at least this often (wall and recorded time)
  fsync: true

# Calibrate stage (stages/calibrate.py): camera-to-table mapping + rack bounds refitted from jams.
calibrate:
  raw_dir: data/raw
  out_dir: data/calibration
  bounds_degree: 2             # polynomial degree of the refitted f_min/f_max (ascending coefficients)
  bounds_min_points: 6         # fewer jam points on a bound: keep its shape, fit an offset only (or keep)
  bounds_min_span_mm: 40.0     # q_R span needed to fit the full degree
  bounds_event_kinds: [jam, snap]
  bounds_recent_sessions: 0    # 0: all sessions; k: only the last k (a degrading robot)
  bounds_outlier_mad: 4.0      # drop points further than this many MADs from the first fit
  bounds_drop_after_snap: true # a snap slips rack vs servo for the rest of the session: ignore later points

# Boundary-aware curation (robot/data/curation*.py; docs/curation.md). Never reads truth.parquet.
curate:
  workers: 0                     # decode + detect processes (0: all cores)
  chunk_frames: 500
  roi_margin_px: 80              # node tags searched near the previous frame's first (full frame fallback)
  boundary_margin_mm: 5.0        # "boundary" label: smallest rack margin below this
  beyond_tol_mm: 0.05
  use_bench_events: true         # also exclude steps around the bench's jam/snap events
  event_pad_steps: 10
  gates:
    gap_frames: 3                # >= this many consecutive dropped slots: "gap"
    max_reprojection_px: 1.5
    blur_ratio: 0.45             # sharpness below this x session median: "blur"
    jump_mm: 10.0                # spike of (observed - command-predicted) node position: "jump"
    jump_window_frames: 9
    min_nodes: 1                 # fewer nodes seen: missing_markers; some but not all: partial (-1: all needed)
    max_local_bend_rad: 3.0      # an observed segment bend beyond this: "implausible"
  latency:
    search_ms: [0.0, 250.0]
    coarse_step_ms: 4.0
    fine_step_ms: 0.25
    reference: auto              # auto: servo feedback if recorded, else commands
    servo_tau_range_ms: [0.0, 150.0]  # first-order servo lag τ searched (commands → motion or → feedback)
    servo_tau_step_ms: 5.0
    servo_delay_range_ms: [0.0, 100.0]  # servo dead time searched (feedback only: without, it is in the latency)
    blocks: 8                    # latency re-estimated per block: their scatter says how well it is pinned down
    max_uncertainty_frames: 1.0  # warn when the latency is not pinned down to this many frames
    max_frames: 6000
    min_motion_mm: 0.5
    trim_fraction: 0.1           # frame pairs with the largest residual left out at each lag
  infer:                         # a node whose marker was not seen, from its neighbours + PCC (docs/curation.md)
    enabled: true
    position_sd_mm: 0.3          # node position noise of the vision
    length_sd_mm: 1.0            # how far a segment's arc length may be from the commanded one
    max_node_sd_mm: 1.0          # accepted only where the inferred node's position s.d. is below this
    max_residual_mm: 2.0         # ... and the fit residual below this
    min_base_frames: 10          # frames with the base seen needed to infer a missing base
    min_length_frames: 50        # fully seen frames needed to measure the length prior's bias and s.d.
  jams:                          # from the observed arc length (l0 + (qL+qR)/2) vs the commanded one
    window_steps: 25
    min_command_mm: 1.5
    ratio: 0.35                  # observed / commanded length change below this: jam
    snap_mm: 1.0                 # unexplained one-step length change above this: snap
    near_bound_mm: 8.0           # only segments with a rack this close to (or past) a bound are judged
    pad_steps: 10
    min_steps: 3

# Feature tables (robot/data/features.py; docs/features.md).
features:
  max_interp_gap_s: 0.08         # kept frames bracketing a control step at most this far apart
  val_fraction: 0.1
  test_fraction: 0.1
  split_seed: 0
  val_sessions: [sim-005]        # pinned (ids that do not exist are ignored)
  test_sessions: [sim-011]       # the most degraded session: the test split sees the aged robot
  std_floor: 1.0e-6
  balance:                       # strata: difficulty x boundary (curate.boundary_margin_mm)
    power: 1.0                   # weight ∝ count(difficulty × boundary)^-power, mean 1
    max_weight: 20.0

# SpatioCoupledNet sizes (robot/model, docs/model.md; paper §III-A). N comes from the data.
model:
  expert_hidden: 128       # h^(i)
  expert_blocks: 2         # residual blocks per expert
  gru_hidden: 128          # per direction: H^(i) = 256, z^(i) = 128 + 256 + 6 = 390
  head_hidden: 128         # prediction head and gate head
  gate_prior: 0.95         # β at initialisation (toward the PCC prior)

# Training (stages/train.py, one DVC matrix item per mode; paper §III-B).
train:
  # Paper modes. Ablations (docs/model.md): residual, scalar_gate, no_gru, uni_gru, no_fk_loss.
  modes: [phy, hybrid, pure_nn]
  loss:
    delta: 1.0             # Huber δ (raw units: mm, rad)
    w_x: 1.0
    w_y: 1.0
    w_theta: 1000.0        # w_θ ≫ w_x, w_y
    w_global_xy: 1.0       # L_global on node positions
    w_global_theta: 0.0    # and on node headings
    lambda_local: 1.0      # L_total = L_global + λ L_local
  fit:
    seed: 0
    batch_size: 4096
    lr: 0.002
    weight_decay: 0.0001
    max_epochs: 60
    patience: 8
    min_delta: 0.001       # relative val improvement that resets patience
    grad_clip: 1.0
    warn_train_s: 270.0    # wall-clock guard per mode: warns, never stops (epochs / early stopping decide)
    threads: 1
    precision: float32     # float32 | bf16 (opt-in autocast of the forward; an error where bf16 is not native)
    kernels: portable      # portable (oneDNN off, MKL_CBWR=AVX2: one float32 code on AVX2 CPUs) | native (bf16 needs it)
    device: auto           # auto (CUDA when present) | cpu | cuda

# One-step evaluation on the test split (stages/one_step.py): node error at t+1 per level.
one_step:                  # per level of robot.kinematics.difficulty.LEVELS (every level the data can hold)
  batch_size: 8192

# Closed-loop shape controller (robot/control, docs/control.md; paper §III-C, SPEC §7).
control:
  jphy_at: command         # J_phy,P at PCC(q_t) | chained on the vision poses
  threads: 1               # torch threads in the loop
  oracle_step_mm: 0.01     # ORACLE (twin-only reference): central-difference step of the plant's memoryless Jacobian
  solver:                  # the per-step solve shared by every controller (robot/control/solver.py, docs/control.md)
    kind: qp               # qp: rack range, linearised coupling bounds and rate limit inside the step (daqp) | dls: the paper's DLS, then the clamp
    at_limit_mm: 0.05      # a rack within this of a bound counts as at its limit (per-step n_at_limit)
    net_tol_mm: 1.0e-6     # the safety net (project_command) counts as changing a command by more than this (per-step safety_net)
    trust:                 # step acceptance (robot/control/trust.py): rho = realised / predicted reduction of the mean node error, summed over
                           # the frame pairs of a window; the per-step radius shrinks where the model keeps being wrong (J_phy's distal columns point
                           # against the plant's on Extreme: PHY drove racks onto their limits while the error rose, docs/control.md "Where the loop loses")
      enabled: true
      window_frames: 10    # judged over at least this many frame pairs (~0.33 s at 30 fps: longer than camera latency 70 ms + servo lag 30 ms)
      min_pred_mm: 0.5     # ... once the window promised this much reduction (vision noise ~0.3 mm); the window grows until then
      max_window_frames: 60  # ... up to this many pairs (2 s), then it restarts (the floor's small steps are judged over longer windows)
      min_judged_nodes: 2  # rho over the nodes seen in both frames only (a filled node is a model's guess): fewer seen, the pair is skipped
                           # (PHY extreme-s2-004 was stalled at 108 mm on decisions taken with 1 of 5 nodes seen)
      min_error_mm: 5.0    # a window starting below this mean node error is not judged: there the twin's stick-slip moves the error by 3-5 mm
                           # with the command held (ORACLE medium-s1-000, held at ~4 mm: 2.9-4.9 mm), which rho would read as a wrong model
      rho_shrink: 0.1      # rho below (the error rose or barely fell where the model said it would fall): radius x shrink
      rho_grow: 0.5        # rho above: radius x grow, up to the rate limit
      shrink: 0.5          # one decision per window (the window restarts after each), so a transient costs one halving
      grow: 2.0
      min_radius_mm: 0.1   # floor of the radius (mm per step): small steps keep rho measurable, so a good model region regrows it
      hold_frames: 30      # rho still bad at the floor: the model is wrong even for small steps: hold 1 s (doubled per failed probe), then probe
  jnet:
    method: fd             # fd (forward perturbation, paper) | autodiff (torch.func.jacfwd)
    kind: one_step         # one_step (∂/∂Δq_cmd, paper) | steady (Δq_cmd and Δq_hist together); evaluate.controllers override
    fusion: auto           # auto (output for additive models) | paper (B_β J_phy + (I−B_β) J_net) | output (∂P(ΔX_hybrid)/∂Δq)
    eps_mm: 0.5            # one_step: Δq_cmd perturbation (mm)
    scheme: forward        # one_step: forward (1 + 2N rows) | central (1 + 4N rows)
    steady_eps_mm: 0.5     # steady: perturbation of one rack's Δq_cmd and Δq_hist (mm)
    steady_scheme: central # steady: forward | central
    base: zero             # Δq_cmd linearised at zero | at the last step (Δq_hist)
    jit: true              # fd, backend torch: a checked torch.jit trace of the model for the fixed FD batch (else eager)
    backend: numpy_float32 # fd: the FD batch through torch (the reference) | numpy_float32 | numpy_float64 (robot/model/numpy_fd.py, docs/control.md);
                           # numpy_float32: the trained model's precision on buffers allocated once, ≈ 1.5× faster than torch+jit (issue 30)
  dls:
    lambda_min: 0.01       # damping with a well-conditioned J
    lambda_max: 0.5        # added as σ_min(W½J) falls below sigma0
    sigma0: 0.1
    gauss_sigma_nodes: 1.0 # width (in nodes) of the Gaussian weight peaked at the worst node
    weight_floor: 0.25     # W_k = floor + (1 − floor) exp(−(k − k*)²/2σ²)
    gain: 1.0              # Δq = gain · DLS(e) (far from the target)
    gain_near: 1.0         # gain at zero error, linear up to `gain` at e_gain_mm (1.0: no schedule)
    e_gain_mm: 5.0
    smoothing: 0.5         # Δq = (1 − s)·gain·Δq_DLS + s·Δq_{t−1}: the 30 fps / 50 Hz cadence otherwise shows as chatter
    e_clip_mm: 3.0         # per-node error fed to DLS clipped to this norm: a task-space speed limit
  latency:
    enabled: true
    mode: history          # history (commands sent since the frame) | taylor (q̇ Δt, q̇ from Δq_hist)
    extra_ms: 30.0         # servo lag added to the frame age
    max_ms: 250.0
  safety:
    max_net_dx_mm: 50.0    # |ΔX_net| above this: the step uses J_phy (event net_invalid)
    max_jnet_abs: 100.0    # |J_net| entries above this: J_phy
    cond_max: 1.0e+6       # cond(J_fused) above this: J_phy (event jacobian_singular)
    stale_ms: 300.0        # newest frame older than this: hold (event camera_stale)
    max_missing_nodes: 1   # unseen nodes are filled from PCC; more than this: event vision_missing
    min_seen_nodes: 1      # fewer of nodes 1..N seen: hold
    max_pose_jump_mm: 120.0  # frames jumping further are rejected unless two in a row agree
    fill: bridge           # unseen nodes: bridge (on the two arcs joining the seen neighbours, lengths from the command) | pcc (PCC chain from the proximal node);
                           # bridge: on Extreme tags hide each other (2 of 5 nodes unseen most steps) and the PCC chain is up to ~65 mm off (docs/control.md, loop ladder)
  model_less:              # MODEL_LESS and PHY-KF: online Jacobians from observed motion (robot/control/online.py, docs/control.md)
    prior_sd: 0.3          # MODEL_LESS: sd of each entry of the initial estimate J_phy(q0) (mm/mm): what it is worth as evidence
    forgetting: 0.95       # MODEL_LESS: directional forgetting λ (only along the direction a pair excites)
    trust_radius: 0.25     # MODEL_LESS: column j within trust·E/(1+E)·‖J_phy,j(q)‖ of J_phy,j(q), E = its evidence (0.5 measured worse, docs/control.md)
    deadband_z: 2.0        # a frame pair is used where PCC's predicted motion exceeds z × its noise sd (from sim.plant + vision)
    vision_sd_mm: 0.02     # per-axis sd of one vision node position on the twin (measured at rest, docs/control.md)
    max_gap_steps: 4       # frames more control steps apart than this break the chain (a stalled camera)
    max_dp_mm: 30.0        # a node moving more than this within one frame pair is a vision glitch: skipped
    kalman:                # PHY-KF: J = J_phy(q) + D, D by a Kalman filter
      prior_sd: 0.3        # sd of each entry of D under the zero-mean prior (mm/mm)
      memory_mm: 30.0      # rack travel over which D relaxes toward 0 by 1/e (an error learnt here says less far away)
      max_step: 0.5        # largest change of D per update (Frobenius, mm/mm): consecutive estimates stay close
  planner:                 # APF + envelope obstacle planner, tip fixed (robot/control/planner.py)
    d0_mm: 60.0            # repulsion range (envelope clearance)
    w_repulse: 2000.0
    w_restore: 1.0         # pull toward the straight start pose
    iters: 5               # projected-gradient iterations per control step
    step_mm: 0.3           # max |Δq| per iteration (iters × step_mm ≤ the rate limit: reachable targets)
    lr: 0.2
    tip_gain: 1.0
    samples_per_segment: 4
    min_clearance_mm: 1.0

# Jacobian audit (stages/jacobian_audit.py, robot/experiments/audit.py; twin only): every controller of
# evaluate.controllers against the plant's oracle Jacobian (fidelity.fd_step_mm) at states of each level.
jacobian_audit:
  seed: 11
  n_states: 200            # per level
  hist_mm: 0.0             # Δq_hist uniform in ±hist_mm per rack at each state (0: at rest, as a converging loop)
  visited_stride: 10       # evaluate items record the J each controller used every this many steps (data/eval/<label>/tracking/jacobians.npz)

# Evaluation (stages/evaluate.py, docs/experiments.md; paper §IV, SPEC §6): controllers × tasks.
evaluate:
  # label -> spec, every field explicit (robot/experiments/registry.py): model = trained mode under
  # models/<mode>/model.pt or null; jacobian = phy | net | oracle | model_less | phy_kf; kind/fusion override
  # control.jnet.kind / control.jnet.fusion; paper = one of the paper's three (as the paper defines them);
  # reference = not deployable (ORACLE: the twin plant's own Jacobian, twin only; marked in reports).
  # Beyond the paper (SPEC §6-7): the same trained models with the steady-state Jacobian and output
  # fusion (-SS), an online Jacobian needing no training (MODEL_LESS), and the oracle as a reference.
  controllers:
    PHY:        {model: null,    jacobian: phy,        kind: one_step, fusion: paper,  paper: true,  reference: false}
    PURE_NN:    {model: pure_nn, jacobian: net,        kind: one_step, fusion: paper,  paper: true,  reference: false}
    HYBRID:     {model: hybrid,  jacobian: net,        kind: one_step, fusion: paper,  paper: true,  reference: false}
    PURE_NN-SS: {model: pure_nn, jacobian: net,        kind: steady,   fusion: output, paper: false, reference: false}
    HYBRID-SS:  {model: hybrid,  jacobian: net,        kind: steady,   fusion: output, paper: false, reference: false}
    MODEL_LESS: {model: null,    jacobian: model_less, kind: one_step, fusion: paper,  paper: false, reference: false}
    PHY-KF:     {model: null,    jacobian: phy_kf,     kind: one_step, fusion: paper,  paper: false, reference: false}
    ORACLE:     {model: null,    jacobian: oracle,     kind: one_step, fusion: paper,  paper: false, reference: true}
  tasks: [tracking, gating, obstacle]
  bench: twin              # twin (in-process) | emulator (twin + firmware emulator on a pty) | serial (the robot); robot/bench/factory.py
  observation: vision      # vision (camera frames → robot.vision) | truth (twin truth at capture: diagnostic)
  truth_noise_mm: 0.0
  bounds: refitted         # refitted (data/calibration/bounds.json when present) | params (robot.bounds)
  settle_steps: 25
  workers: 2               # processes over tracking targets
  tracking:
    start_q_mm: 70.0
    levels: [easy, medium, extreme]
    seeds: [0, 1, 2]
    targets_per_level: 20  # per level, spread over the seeds (7, 7, 6): >= 20 paired runs per level (SPEC §6)
    steps: 400
    steady_window: 50
    t95_frac: 0.05
    converge_mm: 1.0
    fail_mm: 5.0
    outcome:               # outcome class of each run (reports/tables/tracking_runs.csv; docs/experiments.md)
      diverged_fraction: 0.5   # diverged: final e > 0.5 × e(0) ...
      rising_window: 100       # ... or e rising over the last 100 steps
      rising_mm: 1.0           # by at least 1 mm across them (least-squares line)
      limit_tol_mm: 0.1        # a rack within 0.1 mm of a bound (rack range or coupling) is at a limit
      limit_fraction: 0.5      # stalled at limits: a rack at a limit on >= half the steady window
  gating:
    start_q_mm: 10.0
    steps: 400
    seed: 0
    hold_steps: 0
    snapshots: [0, 120, 240, 310, 400]
    waypoints:             # θ_i = bend·w_i (w linear in i with slope taper) ± alt (alternating)
      - {step: 0, mean_mm: 10.0, bend_deg: 0.0}
      - {step: 120, mean_mm: 90.0, bend_deg: -70.0, alt_deg: 6.0}     # extend leftward
      - {step: 240, mean_mm: 100.0, bend_deg: -250.0}                 # retroflex past the base's y (twin tip y ≈ −128)
      - {step: 310, mean_mm: 110.0, bend_deg: -150.0}
      - {step: 400, mean_mm: 120.0, bend_deg: -60.0, taper: -0.5}     # unfurl, decreasing curvature
  obstacle:
    start_q_mm: 100.0
    steps: 400
    seed: 0
    radius_mm: 40.0
    y_mm: 300.0
    x_start_mm: -350.0
    x_peak_mm: -40.0
    t_in: [20, 150]
    t_out: [230, 330]
    samples_per_segment: 8
    tip_weight: 3.0        # DLS weight of the tip × this during the task (the tip is held)
  stats:
    bootstrap: 2000
    seed: 0
    level: 0.95

# Report (stages/report.py, robot/reports, docs/reports.md): every paper table and figure,
# RESULTS.md with a verdict per claim of the paper, one MLflow run. Input paths are under `inputs`.
report:
  dpi: 300                   # PNG resolution (>= 200)
  column_width_in: 3.5       # one IEEE column: Fig. 6, 7 and our own figures
  text_width_in: 7.16        # figure* width: Fig. 4 (as in the paper)
  font_size_pt: 7.0
  # controllers, levels and Fig. 6(a)'s snapshots: evaluate.controllers, .tracking.levels, .gating.snapshots
  obstacle_snapshots: 5      # evenly spaced snapshots in Fig. 7(a)
  tracking_example_target: 0 # which target per level Fig. 4 draws in its left column
  required: [tracking]       # missing -> error naming the file; the rest is optional (RESULTS.md says what is missing)
  inputs:
    tracking: reports/metrics/tracking.json
    obstacle: reports/metrics/obstacle.json
    gating: reports/metrics/gating.json
    twin_fidelity: reports/metrics/twin_fidelity.json
    curation: reports/metrics/curation.json
    funnel: reports/metrics/curation_funnel.json
    one_step: reports/metrics/one_step.json
    train_metrics: reports/metrics/train     # <mode>.json
    train_curves: reports/plots/train        # <mode>.csv, per epoch
    eval_dir: data/eval                      # <label>/<task>/episodes.parquet
    collect: data/raw/collect.json           # the data source and its sessions (provenance)
    features: data/features/summary.json     # which sessions went to train / val / test (provenance)
    jacobian_audit: reports/metrics/jacobian_audit.json   # every controller's Jacobian vs the oracle (twin only)
    tracking_runs: reports/metrics/tracking_runs.json     # one record per tracking run: outcome class, limits
  animation:                 # one Extreme tracking run seen by the twin's camera, target overlaid
    experiment: tracking
    controller: HYBRID
    level: extreme
    target: 0                # index among that level's targets
    seed: null               # null: the first seed
    stride: 4                # every 4th control step becomes a frame
    max_frames: 90
    fps: 12.0
    clean: true              # sensor noise and flicker off (keeps the GIF small)
    width_px: 480
    format: gif              # gif | mp4
  claims:                    # thresholds that turn numbers into verdicts (RESULTS.md shows each criterion)
    alpha: 0.05              # paired Wilcoxon test
    magnitude_fraction: 0.5  # "up to X %": reproduced at >= 0.5 X
    gate_high: 0.8           # "β near 1"
    gate_low: 0.5
    predominant_fraction: 0.5
    neutral_window: [90, 150]    # steps around T = 120 (near-neutral shape)
    smooth_window: [240, 400]    # smooth curved shapes
    beta_rise_min: 0.05          # "widespread increase": smooth-window mean β at least this much higher
    obstacle_tolerance: 0.25     # twin tip errors may exceed the paper's by 25 %
    final_tip_error_mm: 5.0
    headroom_margin_mm: 1.0
  log_mlflow: true

# System identification of the twin's plant from curated sessions (robot/sysid; docs/system_id.md):
# replay the plant on the recorded commands, least squares on the node positions.
system_id:
  parameters:                    # candidates (sim.plant block.field); the non-identifiable are reported and kept
    - stiffening.gain
    - forced_bending.gain_pos
    - forced_bending.gain_neg
    - forced_bending.theta0_rad
    - friction.compliance_rad_per_mm
    - friction.relax_s
    - actuators.tau_s
    - actuators.backlash_mm
  bounds:                        # absolute search range per candidate
    stiffening.gain: [0.0, 0.5]
    forced_bending.gain_pos: [0.0, 30.0]
    forced_bending.gain_neg: [0.0, 30.0]
    forced_bending.theta0_rad: [0.05, 0.8]
    friction.compliance_rad_per_mm: [0.0, 1.0e-4]
    friction.relax_s: [0.005, 1.0]
    actuators.tau_s: [0.001, 0.3]
    actuators.backlash_mm: [0.0, 3.0]
  model_effects: [stiffening, forced_bending, friction, actuators]  # E5 slip, E7 limits, E8 drift: not replayed
  sessions: [sim-000, sim-001, sim-002, sim-003, sim-004, sim-005]  # the twin's healthy robot ([] = all;
                                 # bench: [] or your ids). The degraded sessions are the monitor's business
  holdout_sessions: [sim-005]    # held out for the before/after check (the last holdout_count if none exists)
  holdout_count: 1
  max_sessions: 3                # fit sessions (evenly spread): cost knob
  max_steps_per_session: 400     # replayed steps per session: cost knob
  window_steps: 200              # each window starts at rest at its first command
  burn_in_steps: 20              # replayed, not scored (servo and friction states settle)
  after_snap: offsets            # windows after a possible snap fit 2N rack offsets (nuisance); skip: drop them
  snap_guard_steps: 15
  max_offset_mm: 10.0            # bound of each rack offset (the twin slips 3 mm per snap)
  max_time_shift_ms: 40.0        # each session's observation time shift, fitted with the plant (what curation's latency
                                 # estimate got wrong: it trades off against the servo lag; docs/system_id.md); 0: none
  min_window_valid: 40
  diff_step: 0.02                # relative finite-difference step (the plant has quantisation, stick-slip)
  max_nfev: 10
  max_rel_sd: 0.25               # predicted relative sd above this at the prior: not identifiable
  settle_steps: 5                # command unchanged this long: at rest (noise floor)
  min_settled: 50
  adequacy_ratio: 5.0            # held-out RMS above this x the floor: "model inadequate" (exact twin on its own data: 2.8)
  seed: 0
  consistency_parameters: [actuators.tau_s]  # refitted on each held-out session alone: disagreement widens the sd

# Drift monitor (robot/sysid/drift.py; docs/system_id.md): each session against the training split.
monitor:
  pcc_max_bend_rad: 0.30         # PCC residual over steps below the forced-bending clearance
  refit_parameters: [stiffening.gain, friction.compliance_rad_per_mm]
  max_steps_per_session: 400     # two replay windows per session (one is too few: tested): cost knob
  max_nfev: 12
  abs_floor:                     # spread floors (metric units): below them a change is noise
    pcc_residual_mm: 0.3
    fit.stiffening.gain: 0.003   # the refits' scatter over the twin's healthy sessions (0.040-0.047)
    fit.friction.compliance_rad_per_mm: 1.0e-6   # ditto (3.7e-6 - 5.5e-6)
    latency_ms: 3.0
    servo_lag_ms: 3.0
    jam_onset_margin_mm: 0.5
  rel_floor: 0.05                # and 5 % of the reference median
  drifting_z: 3.0
  retrain_z: 6.0
  min_reference: 3
  reference_sessions: []         # [] = the training split (data/features/summary.json); or pinned ids

# Plant sweep (robot/experiments/plants.py, docs/plants.md): the whole pipeline on K plants drawn
# around the default twin, one DVC experiment each: `python -m robot.profiles plants --run`.
plants:
  k: 5                           # plants drawn (a Latin hypercube over the ranges)
  seed: 27
  include_default: false         # true: also the default plant at the sweep's sizes (Table I is its own, at 20 runs per level)
  profile: sweep                 # profiles/<name>.yaml: the sizes of each plant's run (sweep: 8 paired runs per level)
  name_prefix: plants            # experiments <prefix>-<sweep>-p<i> (p0 = the default plant when included)
  ranges:                        # sim.plant block.field: [low, high], uniform; inside system_id.bounds (checked)
    forced_bending.theta0_rad: [0.25, 0.35]    # default 0.30
    forced_bending.gain_pos: [4.0, 8.0]        # 6.0 (8/5 gave more J_phy failures: docs/twin.md)
    forced_bending.gain_neg: [2.5, 5.0]        # 3.5
    stiffening.gain: [0.02, 0.08]              # 0.04
    friction.compliance_rad_per_mm: [3.0e-6, 1.2e-5]   # 6e-6 (x0.5 - x2)
    actuators.tau_s: [0.02, 0.06]              # 0.03; collect draws sessions' lags in this range by default
    actuators.backlash_mm: [0.1, 0.6]          # 0.3
  significant_digits: 3          # drawn values rounded (readable overrides)
  fixed_servo_lag: true          # every session of a plant runs with its drawn servo lag (collect.servo_tau_s: [])
  headroom_ratio: 0.5            # headroom: ORACLE's Extreme e_mean <= 0.5 x PHY's in the same loop (issue 27)
  advantage_ratio: 0.6           # learned advantage: best learned Extreme mean <= 0.6 x PHY's ...
  alpha: 0.05                    # ... Holm-adjusted p below this ...
  easy_tolerance_mm: 0.3         # ... and Easy mean within +0.3 mm of PHY's

# Training seed as a measured factor (robot/studies/seeds.py; docs/experiments.md "Seeds"): not a DVC
# stage (the default `dvc repro` trains train.fit.seed only); run `python -m robot.profiles seeds --run`.
seeds:
  train_seeds: [0, 1, 2]         # K >= 3 values of train.fit.seed per trained mode
  tasks: [tracking, gating, obstacle]   # per seed (gating and obstacle feed HYBRID's claims C9-C14)
  out_dir: data/seeds            # per-seed models, items and summaries (git- and DVC-ignored)
  summary: reports/metrics/seeds.json
  train_workers: 0               # trainings at once (each single-threaded in its own process; 0: all cores)
  rerun_rel: 0.01                # a rerun of the default seed agrees when each e_mean mean is within 1 %
  rerun_abs_mm: 0.05             # ... or 0.05 mm (issue 25; robot/studies/rerun.py)
  bootstrap: 2000                # two-way (seeds x targets) bootstrap resamples
  seed: 0
  level: 0.95
