# The pipeline: raw camera logs → curated Parquet → models → bench evaluation → every table and figure.
# Stages are thin scripts in stages/; every knob is in params.yaml (one section per stage).
# Order: twin_fidelity | collect → calibrate → curate → features → train@<mode> → one_step
#        → evaluate@<controller×task> → evaluate_summary → report
# Curves for `dvc plots show` / `dvc plots diff` (stage-level plots take a single y; several series
# need these top-level entries). Written by train@<mode> and by the report stage.
plots:
  - reports/plots/report/tracking_e_t_easy.csv:
      x: step
      y: [PHY, PURE_NN, HYBRID]
      title: "Tracking, Easy: median e(t) over targets x seeds"
      x_label: control step
      y_label: e(t) (mm)
  - reports/plots/report/tracking_e_t_medium.csv:
      x: step
      y: [PHY, PURE_NN, HYBRID]
      title: "Tracking, Medium: median e(t) over targets x seeds"
      x_label: control step
      y_label: e(t) (mm)
  - reports/plots/report/tracking_e_t_extreme.csv:
      x: step
      y: [PHY, PURE_NN, HYBRID]
      title: "Tracking, Extreme: median e(t) over targets x seeds"
      x_label: control step
      y_label: e(t) (mm)
  # The paper's figures as image plots: `dvc plots diff <exp-a> <exp-b>` shows them side by side.
  - reports/figures/fig4_tracking.png
  - reports/figures/fig6_gating.png
  - reports/figures/fig7_obstacle.png
  - reports/figures/twin_headroom.png
  - reports/figures/training_curves.png
  - training_total_loss:
      title: "Training: total loss per epoch (train and validation)"
      x: epoch
      y:
        reports/plots/train/hybrid.csv: [train_total, val_total]
        reports/plots/train/pure_nn.csv: [train_total, val_total]
      x_label: epoch
      y_label: total loss
  - training_node_error:
      title: "Training: validation node error per epoch"
      x: epoch
      y:
        reports/plots/train/phy.csv: val_node_err_mm
        reports/plots/train/hybrid.csv: val_node_err_mm
        reports/plots/train/pure_nn.csv: val_node_err_mm
      x_label: epoch
      y_label: node error (mm)

stages:

  # The twin against PCC per difficulty level, and the headroom it leaves a learned Jacobian
  # (SPEC §4, docs/twin.md). Independent of the rest of the pipeline.
  twin_fidelity:
    cmd: python stages/twin_fidelity.py
    deps:
      - stages/twin_fidelity.py
      - robot/sim/__init__.py
      - robot/sim/plant.py
      - robot/sim/config.py
      - robot/sim/fidelity.py
      - robot/bench/__init__.py
      - robot/bench/base.py
      - robot/types.py
      - robot/kinematics
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - robot/session
      - robot/data/sources.py
    params:
      - robot
      - sim.plant
      - difficulty
      - fidelity
      - collect.source       # bench data: skipped (twin-only), outputs say so
    outs:
      - reports/figures/twin_fidelity.png:
          cache: false
      - reports/metrics/twin_fidelity.json:
          cache: false

  # Every controller's Jacobian against the twin plant's oracle (issue 12, docs/control.md): at fresh
  # states at rest, and on the states the evaluation's tracking episodes visited (issue 24), with the J
  # each controller used there (data/eval/<label>/tracking/jacobians.npz): it runs after the evaluate
  # items and nothing upstream of them reads its outputs (the report does), so the DAG stays acyclic.
  # Twin only: with collect.source: bench both outputs say "skipped".
  jacobian_audit:
    cmd: python stages/jacobian_audit.py
    deps:
      - stages/jacobian_audit.py
      - robot/experiments/audit.py
      - data/eval                # the evaluate items' jacobians.npz (tracking)
      - robot/control
      - robot/model
      - robot/sim
      - robot/kinematics
      - robot/config.py
      - robot/params.py
      - robot/data/sources.py
      - robot/data/schema.py
      - robot/io.py
      - robot/tracking.py
      - robot/experiments/registry.py
      - robot/pipeline.py
      - robot/session
      - robot/types.py
      - models                 # every trained model a controller of evaluate.controllers uses
    params:
      - robot
      - sim.plant
      - difficulty
      - fidelity
      - control
      - evaluate.controllers
      - evaluate.tasks
      - evaluate.tracking.levels
      - jacobian_audit
      - collect.source       # bench data: skipped (twin-only), outputs say so
      - sim.capture          # control.model_less's dead-band reads the frame timing jitter
      - camera.fps           # and the frame period
    outs:
      - reports/metrics/jacobian_audit.json:
          cache: false
      - reports/figures/jacobian_audit.png:
          cache: false

  # The controllers of evaluate.controllers, frozen: data/controllers/<label>/spec.json plus a copy of
  # its trained model where it has one. Each evaluate item depends on its own folder, so a changed
  # model re-runs exactly the items that use it (DVC cannot look up a label's model in a matrix).
  controllers:
    cmd: python stages/evaluate.py --freeze
    deps:
      - stages/evaluate.py    # one script for controllers, items and summary: it imports all their code
      - robot/control
      - robot/experiments
      - robot/bench
      - robot/cameras
      - robot/motors
      - robot/sim
      - robot/session
      - robot/vision
      - robot/model
      - robot/kinematics
      - robot/data/schema.py
      - robot/data/recording.py
      - robot/types.py
      - robot/clock.py
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - models
    params:
      - evaluate.controllers
    outs:
      - data/controllers

  # Closed-loop evaluation on evaluate.bench (sim: the twin; emulator; serial: the robot): one item
  # per controller label, running every task of evaluate.tasks in turn (one process start, one
  # dvc.lock rewrite per controller, not per task: issue 30); each task keeps its own folder and MLflow run.
  evaluate:
    matrix:
      controller: ${evaluate.controllers}
    cmd: python stages/evaluate.py --controller ${item.controller}
    deps:
      - stages/evaluate.py
      - robot/control
      - robot/experiments
      - robot/bench
      - robot/cameras
      - robot/motors
      - robot/sim
      - robot/session
      - robot/vision
      - robot/model
      - robot/kinematics
      - robot/data/schema.py
      - robot/data/recording.py
      - robot/types.py
      - robot/clock.py
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - data/controllers/${item.controller}
      - data/calibration/camera.json
      - data/calibration/bounds.json
    params:
      - robot
      - camera
      - sim
      - difficulty
      - vision
      - control
      - evaluate
      - bench
      - jacobian_audit.visited_stride   # tracking items keep the J used every this many steps
    outs:
      - data/eval/${item.controller}     # <task>/{episodes.parquet, metrics.json[, jacobians.npz]}

  # The loop ladder (issue 24; docs/control.md "Where the loop loses"): the headroom loop of twin_fidelity
  # and the evaluation's tracking loop on the same targets, one difference restored per rung. Twin only.
  loop_ladder:
    cmd: python stages/loop_ladder.py --no-progress
    deps:
      - stages/loop_ladder.py
      - robot/control
      - robot/experiments
      - robot/bench
      - robot/cameras
      - robot/motors
      - robot/sim
      - robot/session
      - robot/vision
      - robot/model
      - robot/kinematics
      - robot/data/schema.py
      - robot/data/recording.py
      - robot/data/sources.py
      - robot/types.py
      - robot/clock.py
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - data/calibration/camera.json
      - data/calibration/bounds.json
    params:
      - robot
      - camera
      - sim
      - difficulty
      - vision
      - control
      - evaluate
      - fidelity
      - collect.source
    outs:
      - reports/metrics/loop_ladder.json:
          cache: false

  # Aggregates every evaluate item into the metrics files (paired tests across controllers, one record per run).
  evaluate_summary:
    cmd: python stages/evaluate.py --summary
    deps:
      - stages/evaluate.py    # one script for controllers, items and summary: it imports all their code
      - robot/control
      - robot/experiments
      - robot/bench
      - robot/cameras
      - robot/motors
      - robot/sim
      - robot/session
      - robot/vision
      - robot/model
      - robot/kinematics
      - robot/data/schema.py
      - robot/data/recording.py
      - robot/types.py
      - robot/clock.py
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - data/eval
      - data/calibration/bounds.json   # racks at a limit in episodes that did not log n_at_limit
    params:
      - evaluate
      - robot                          # the bounds when data/calibration/bounds.json is not in force
    outs:   # detail JSON: plain outputs (the DVC metrics are reports/metrics/headline.json)
      - reports/metrics/tracking.json:
          cache: false
      - reports/metrics/tracking_runs.json:   # one record per tracking run (outcome class, limits)
          cache: false
      - reports/metrics/obstacle.json:
          cache: false
      - reports/metrics/gating.json:
          cache: false

  # Every paper table and figure + our own, RESULTS.md, one MLflow run (robot/reports, docs/reports.md).
  # Results are cache: false so they can be committed and browsed (README links reports/RESULTS.md).
  report:
    cmd: python stages/report.py
    deps:
      - stages/report.py
      - robot/reports
      - robot/studies/__init__.py
      - robot/studies/sections.py    # RESULTS.md's sections of the studies run after dvc repro
      - robot/studies/plant_reasons.py   # the plant sweep's measured reasons (its RESULTS.md lines)
      - robot/experiments/stats.py   # ... their paired test
      - robot/seed_report.py
      - robot/experiments/__init__.py
      - robot/experiments/plants.py
      - robot/profiles.py
      - robot/bench/__init__.py # robot.bench.names: evaluate.bench's names (old "sim" read as twin)
      - robot/bench/base.py
      - robot/bench/names.py
      - robot/sim               # the animation renders frames with the twin's camera
      - robot/session
      - robot/types.py
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - reports/metrics/tracking.json
      - reports/metrics/tracking_runs.json
      - reports/metrics/obstacle.json
      - reports/metrics/gating.json
      - reports/metrics/jacobian_audit.json
      - reports/figures/jacobian_audit.png
      - reports/metrics/twin_fidelity.json
      - reports/metrics/curation.json
      - reports/metrics/curation_funnel.json
      - reports/metrics/train
      - reports/plots/train
      - reports/metrics/one_step.json
      - data/eval
      - data/raw/collect.json          # provenance: the data source and its sessions
      - data/features/summary.json     # provenance: the sessions of each split
      - data/features                  # the seeds summary says whether it was made on these feature tables
      - reports/metrics/seeds.json     # the seeds study (python -m robot.profiles seeds --run), or its placeholder
      - reports/metrics/plants.json    # the plant sweep (python -m robot.profiles plants --run), or its placeholder
    params:
      - report
      - tracking
      - profile
      - evaluate.controllers
      - evaluate.bench
      - evaluate.tracking.levels
      - evaluate.gating.snapshots
      - collect.source
      - collect.bench_dir
      - camera
      - sim.camera
    outs:
      - reports/tables:
          cache: false
      # one by one: reports/figures is shared with twin_fidelity (its twin_fidelity.png); a figure
      # whose inputs are missing is a placeholder that says why (RESULTS.md says it too)
      - reports/figures/fig4_tracking.png:
          cache: false
      - reports/figures/fig6_gating.png:
          cache: false
      - reports/figures/fig7_obstacle.png:
          cache: false
      - reports/figures/twin_headroom.png:
          cache: false
      - reports/figures/curation_funnel.png:
          cache: false
      - reports/figures/training_curves.png:
          cache: false
      - reports/figures/ablation.png:
          cache: false
      - reports/figures/animation.gif:   # report.animation.format: gif
          cache: false
      - reports/RESULTS.md:
          cache: false
      - reports/plots/report:
          cache: false
      - reports/metrics/report.json:
          cache: false
    metrics:   # the one DVC metrics file: tens of numbers (robot/reports/headline.py, SPEC §9)
      - reports/metrics/headline.json:
          cache: false
  # SpatioCoupledNet per gate mode (docs/model.md). Ablations: add them to train.modes.
  train:
    matrix:
      mode: ${train.modes}
    cmd: python stages/train.py --mode ${item.mode} --no-progress
    deps:
      - stages/train.py
      - robot/model
      - robot/kinematics
      - robot/data/schema.py
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - data/features
    params:
      - model
      - train.loss
      - train.fit
    outs:
      - models/${item.mode}/model.pt
      - models/${item.mode}/config.json
      - models/${item.mode}/checkpoint.pt
      - reports/metrics/train/${item.mode}.json:
          cache: false
    plots:
      - reports/plots/train/${item.mode}.csv:
          cache: false
          x: epoch
          y: val_total
  # One-step prediction error of every trained mode on the test split, per difficulty level.
  one_step:
    cmd: python stages/one_step.py
    deps:
      - stages/one_step.py
      - robot/model
      - robot/kinematics
      - robot/data/schema.py
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - data/features/test.parquet
      - models
    params:
      - one_step
      - model          # the phy mode is built from it when models/phy has no file
      - train.modes
    outs:
      - reports/metrics/one_step.json:
          cache: false
      - reports/metrics/one_step_detail.json:
          cache: false

  # Camera-to-table mapping from the board tags and rack bounds refitted from the sessions'
  # jam/snap events (docs/vision.md). Reads the sessions of `collect` (twin or bench: collect.source).
  calibrate:
    cmd: python stages/calibrate.py
    deps:
      - stages/calibrate.py
      - robot/data/sources.py
      - robot/session
      - robot/vision
      - robot/bench/__init__.py
      - robot/bench/base.py
      - robot/types.py
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - ${calibrate.raw_dir}
    params:
      - calibrate
      - camera
      - vision
      - robot
    outs:
      - data/calibration/camera.json
      - data/calibration/bounds.json

  # The pipeline's raw sessions (robot-session/1) in data/raw/<id>/ (docs/curation.md, SPEC §5).
  # collect.source twin: motor babbling on the twin. bench: the sessions `robot record` wrote into
  # collect.bench_dir (git-tracked folder, each session DVC-tracked), validated and mirrored here,
  # so every later stage reads data/raw whatever the source. data/raw is rebuilt on each run.
  collect:
    cmd: python stages/collect.py --no-progress
    deps:
      - stages/collect.py
      - robot/data/collect.py
      - robot/data/sources.py
      - robot/data/recording.py
      - robot/data/babbling.py
      - robot/bench/__init__.py
      - robot/bench/base.py
      - robot/types.py
      - robot/clock.py
      - ${collect.bench_dir}
      - robot/bench/sim.py
      - robot/sim
      - robot/session
      - robot/kinematics
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - robot/bench/serial.py
      - robot/bench/signals.py
      - robot/cameras
      - robot/motors
    params:
      - collect
      - bench.control_hz
      - robot
      - camera
      - sim
      - session
    outs:
      - data/raw

  # Boundary-aware curation: video → node poses, gates, latency, jams/snaps, labels, funnel.
  # Never reads truth.parquet (curate_validate does, after features).
  curate:
    cmd: python stages/curate.py --no-progress
    deps:
      - stages/curate.py       # one script with curate_validate: it imports that code too
      - robot/data/curation.py
      - robot/data/curation_signals.py
      - robot/data/curation_perception.py
      - robot/data/curation_validate.py
      - robot/data/features.py
      - robot/data/schema.py
      - robot/bench/__init__.py
      - robot/bench/base.py
      - robot/types.py
      - robot/config.py
      - robot/params.py
      - robot/data/funnel.py
      - robot/data/sources.py
      - robot/vision
      - robot/session
      - robot/kinematics
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - data/raw
      - data/calibration/camera.json
      - data/calibration/bounds.json
    params:
      - curate
      - robot
      - camera
      - vision
      - difficulty
      - collect.source
    outs:
      - data/curated
      - reports/figures/curation_funnel_sessions.png:
          cache: false
      - reports/metrics/curation_funnel.json:
          cache: false

  # Feature tables (schema robot/data/schema.py, docs/features.md), split by session.
  features:
    cmd: python stages/features.py
    deps:
      - stages/features.py
      - robot/data/features.py
      - robot/data/schema.py
      - robot/data/sources.py
      - robot/kinematics
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - robot/session
      - robot/types.py
      - data/curated
    params:
      - features
      - curate.boundary_margin_mm
      - robot
    outs:
      - data/features

  # Curation accuracy against the twin's truth (the only step that reads truth.parquet).
  curate_validate:
    cmd: python stages/curate.py --validate
    deps:
      - stages/curate.py
      - robot/data/curation.py
      - robot/data/curation_signals.py
      - robot/data/curation_perception.py
      - robot/data/curation_validate.py
      - robot/data/features.py
      - robot/data/schema.py
      - robot/bench/__init__.py
      - robot/bench/base.py
      - robot/types.py
      - robot/vision
      - robot/session
      - robot/kinematics
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - robot/data/funnel.py
      - robot/data/sources.py
      - data/raw
      - data/curated
      - data/calibration/bounds.json
      - data/features/summary.json
    params:
      - collect.source       # bench data: skipped (no truth.parquet), curation.json says so
    outs:
      - reports/metrics/curation.json:
          cache: false

  # The twin's plant identified from the curated sessions (bench or twin): replay least squares,
  # identifiable parameters only, held-out check (docs/system_id.md). `dvc exp run
  # $(cat data/system_id/dvc_exp_args.txt)` runs the pipeline on the identified twin.
  system_id:
    cmd: python stages/system_id.py
    deps:
      - stages/system_id.py
      - robot/sysid
      - robot/sim/plant.py
      - robot/sim/config.py
      - robot/data/features.py
      - robot/kinematics
      - robot/sim/__init__.py
      - robot/data/babbling.py
      - robot/data/schema.py
      - robot/types.py
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - data/curated
    params:
      - system_id
      - sim.plant
      - robot
      - features.max_interp_gap_s
    outs:
      - data/system_id
      - reports/metrics/system_id.json:
          cache: false
      - reports/figures/system_id_holdout.png:
          cache: false

  # Drift monitor: each curated session against the training split (ok / drifting / retrain).
  monitor:
    cmd: python stages/monitor.py
    deps:
      - stages/monitor.py
      - robot/sysid
      - robot/sim/plant.py
      - robot/sim/config.py
      - robot/data/features.py
      - robot/kinematics
      - robot/sim/__init__.py
      - robot/data/babbling.py
      - robot/data/schema.py
      - robot/types.py
      - robot/config.py
      - robot/params.py
      - robot/io.py
      - robot/tracking.py
      - robot/pipeline.py
      - data/curated
      - data/features/summary.json
    params:
      - monitor
      - system_id
      - sim.plant
      - robot
      - features.max_interp_gap_s
    outs:
      - reports/metrics/drift.json:
          cache: false
      - reports/figures/drift.png:
          cache: false
