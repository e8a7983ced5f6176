# Quick profile (robot/profiles.py): the whole pipeline at a fraction of the default's size, to
# try the project or check a change end to end. Run it as a DVC experiment so the committed
# results stay as they are:
#   python -m robot.profiles quick --run       # = dvc exp run --temp -n quick-<time> -S profile=quick -S ...
# Same code, stages and metrics as the default; fewer sessions, epochs and targets, so its
# numbers are noisier and are not the committed results.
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
  n_configs: 60
  headroom:
    n_targets: 6
evaluate:
  tracking:
    seeds: [0]
    targets_per_level: 3
    steps: 300
  stats:
    bootstrap: 1000
