# The pipeline: raw camera logs → curated Parquet → models → bench evaluation → every table and figure.
# Stages are thin scripts in stages/; every knob is in params.yaml (one section per stage).
# Order: twin_fidelity | collect → calibrate → curate → features → train@<mode> → one_step
#        → evaluate@<controller×task> → evaluate_summary → report
stages:
