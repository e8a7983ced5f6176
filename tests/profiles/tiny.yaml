# Tiny profile: deep-merged over params.yaml by the end-to-end test (tests/test_pipeline_e2e.py)
# so that `dvc repro` runs every stage in minutes. Each stage's section shrinks here.
report:
  dpi: 200
  animation: {stride: 25, max_frames: 8, width_px: 240}
