# The pipeline: raw camera logs → curated Parquet → models → bench evaluation → every table and figure.
# Stages are thin scripts in stages/; every knob is in params.yaml (one section per stage).
# Order: twin_fidelity | collect → calibrate → curate → features → train@<mode> → one_step
#        → evaluate@<controller×task> → evaluate_summary → report
stages:

  # Closed-loop evaluation on the bench (the twin by default): one item per controller × task.
  evaluate:
    matrix:
      controller: [phy, pure_nn, hybrid]
      task: [tracking, gating, obstacle]
    cmd: python stages/evaluate.py --controller ${item.controller} --task ${item.task}
    deps:
      - stages/evaluate.py
      - robot/control
      - robot/experiments
      - models/${item.controller}/model.pt
      - data/calibration/camera.json
    params:
      - robot
      - camera
      - sim
      - difficulty
      - vision
      - control
      - evaluate
    outs:
      - data/eval/${item.controller}/${item.task}

  # Aggregates every evaluate item into the three metrics files (paired tests across controllers).
  evaluate_summary:
    cmd: python stages/evaluate.py --summary
    deps:
      - stages/evaluate.py
      - data/eval
    params:
      - evaluate
    metrics:
      - reports/metrics/tracking.json:
          cache: false
      - reports/metrics/obstacle.json:
          cache: false
      - reports/metrics/gating.json:
          cache: false
