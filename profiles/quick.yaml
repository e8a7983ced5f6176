# Quick profile (robot/profiles.py): the whole pipeline at a fraction of the default's size, to
# try the project or check a change end to end. Run it as a DVC experiment so the committed
# results stay as they are:
#   python -m robot.profiles quick --run       # = dvc exp run --temp -n quick-<time> -S profile=quick -S ...
# Same code, stages, controllers and metrics as the default; fewer and shorter sessions, epochs,
# targets and episode steps, so its numbers are noisier and are not the committed results.
# Aimed at ≤ 10 min on the 2-core machine (issue 31); measured 7.2 min on the idle machine (README "How long,
# how big": per-stage imports and DVC's dvc.lock handling dominate, not these sizes). `python -m benchmarks profile_quick` times
# it stage by stage (reports/bench/profile_quick.json; README "How long, how big").
collect:
  n_sessions: 6
  steps_per_session: 1000
  degraded_sessions: [3, 4, 5]
features:
  val_sessions: [sim-002]
  test_sessions: [sim-005]
train:
  fit:
    max_epochs: 4
    patience: 2
fidelity:
  n_configs: 40
  headroom:
    n_targets: 4
    steps: 200
  ladder:                  # one Extreme target through every rung (the stage, not its statistics)
    targets_per_level: 1
jacobian_audit:
  n_states: 50
system_id:                 # half the replay (two windows of 100 steps per session), two fit sessions
  max_sessions: 2
  max_steps_per_session: 200
  window_steps: 100
  max_nfev: 4
monitor:                   # one refitted parameter, as the tiny profile
  refit_parameters: [stiffening.gain]
  max_steps_per_session: 200
  max_nfev: 4
evaluate:
  settle_steps: 10
  tracking:
    seeds: [0]
    targets_per_level: 2
    steps: 120
    steady_window: 30
  gating:                  # the default's schedule at half the steps (waypoints and snapshots scaled with it)
    steps: 200
    snapshots: [0, 60, 120, 155, 200]
    waypoints:
      - {step: 0, mean_mm: 10.0, bend_deg: 0.0}
      - {step: 60, mean_mm: 90.0, bend_deg: -70.0, alt_deg: 6.0}
      - {step: 120, mean_mm: 100.0, bend_deg: -250.0}
      - {step: 155, mean_mm: 110.0, bend_deg: -150.0}
      - {step: 200, mean_mm: 120.0, bend_deg: -60.0, taper: -0.5}
  obstacle:                # the default's passage at half the steps
    steps: 200
    t_in: [10, 75]
    t_out: [115, 165]
  stats:
    bootstrap: 500
report:
  dpi: 200
  animation: {stride: 6}
