# Plant-sweep profile (plants.profile; docs/plants.md): the sizes of each plant's run in
# `python -m robot.profiles plants --run`. The quick profile is sized to be quick (2 targets per
# level, 120-step episodes: nothing a paired test can separate); the sweep's verdicts need a Holm-
# adjusted p per plant below plants.alpha, so its evaluation keeps 16 paired runs per level on
# 300-step episodes: an exact two-sided Wilcoxon test on n pairs cannot go below 2 / 2^n, and
# tracking.json's Holm adjustment multiplies the smallest p by its family, every pair of the 8
# controllers (28), so n = 8 (this profile until 2026-12-22) could never pass (28 x 2 / 256 = 0.22:
# robot/studies/plant_reasons.py says so per plant); n = 16 can (28 x 2 / 65536). Data and training are
# the quick profile's earlier sizes
# (6 sessions x 2500 steps, <= 12 epochs). Cost: 25 min per plant at n = 16 on the 2-core machine
# beside one test run (sweep s16, p0; docs/plants.md, Cost).
collect:
  n_sessions: 6
  steps_per_session: 2500
  degraded_sessions: [3, 4, 5]
features:
  val_sessions: [sim-002]
  test_sessions: [sim-005]
train:
  fit:
    max_epochs: 12
    patience: 4
fidelity:
  n_configs: 40
  headroom:
    n_targets: 8
    steps: 300
  ladder:
    targets_per_level: 1
jacobian_audit:
  n_states: 100
system_id:
  max_sessions: 2
  max_steps_per_session: 400
  window_steps: 200
  max_nfev: 6
monitor:
  refit_parameters: [stiffening.gain]
  max_steps_per_session: 200
  max_nfev: 4
evaluate:
  settle_steps: 10
  tracking:
    seeds: [0, 1]
    targets_per_level: 16
    steps: 300
  stats:
    bootstrap: 1000
report:
  dpi: 200
  animation: {stride: 6}
