# Tiny profile: deep-merged over params.yaml by the end-to-end test (tests/test_pipeline_e2e.py)
# so that `dvc repro` runs every stage in minutes. Each stage's section shrinks here.
report:
  dpi: 200
  animation: {stride: 25, max_frames: 8, width_px: 240}
model:
  expert_hidden: 16
  expert_blocks: 1
  gru_hidden: 8
  head_hidden: 16
train:
  fit:
    batch_size: 256
    max_epochs: 2
    max_train_s: 30.0
fidelity:
  n_configs: 16
  headroom:
    n_targets: 3
    steps: 120
vision:
  calib_frames_per_session: 4
  calib_max_sessions: 2
