# The pipeline for DVC users (install DVC beside the project: see README.md).
# `dvc repro` runs the case study offline into data/runs/paper (logs, tables,
# figures, run.rrd); it re-runs when the code or any parameter changes.
stages:
  run:
    cmd: python -m pipeline run --force --no-progress
    deps:
      - pipeline
      - stages
    params:
      - seed
      - trials
      - N
      - designs
      - out
      - plant
      - reference
      - initial_input
      - poilc
      - ptype
      - ddoilc
      - ddpilc
    outs:
      - data/runs/paper:
          cache: true
