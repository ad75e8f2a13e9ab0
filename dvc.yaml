# The pipeline for DVC users: `dvc repro` runs it offline from params.yaml (see
# docs/dvc.md; DVC is installed beside the project, not in it).  Each stage
# declares the params.yaml keys it reads, so changing one re-runs only the
# stages that depend on it (sweep.seeds: only the sweep; poilc.gamma: all).
# The run's outputs are listed per design: edit `run.outs` if you change `designs`.
stages:
  run:
    cmd: python -m pipeline run --force --log-only --no-progress
    deps:
      - pipeline
      - stages
    params:
      - seed
      - spawn_key
      - trials
      - N
      - designs
      - out
      - plant
      - reference
      - initial_input
      - measurement
      - uncertainty
      - update
      - analysis
      - poilc
      - ptype
      - ddoilc
      - ddpilc
    # persist: DVC leaves them for `run --force` to replace (it refuses a run
    # directory without its manifest, and clears the later stages' files too)
    outs:
      - ${out}/manifest.json:
          persist: true
      - ${out}/poilc.mcap:
          persist: true
      - ${out}/ptype.mcap:
          persist: true
      - ${out}/ddoilc.mcap:
          persist: true
      - ${out}/ddpilc.mcap:
          persist: true
  analyse:
    cmd: python -m pipeline analyse ${out}
    deps:
      - ${out}/manifest.json
      - ${out}/poilc.mcap
      - ${out}/ptype.mcap
      - ${out}/ddoilc.mcap
      - ${out}/ddpilc.mcap
      - pipeline/analysis
      - pipeline/store
    outs:
      - ${out}/metrics.parquet
      - ${out}/samples.parquet
      - ${out}/bounds.parquet
  figures:
    cmd: python -m pipeline figures ${out}
    deps:
      - ${out}/metrics.parquet
      - ${out}/samples.parquet
      - ${out}/bounds.parquet
      - pipeline/outputs/figures.py
      - pipeline/outputs/palette.py
      - pipeline/store/rundir.py
      - pipeline/store/reading.py
    outs:
      - ${out}/figures
  view:
    cmd: python -m pipeline view ${out}
    deps:
      - ${out}/manifest.json
      - ${out}/poilc.mcap
      - ${out}/ptype.mcap
      - ${out}/ddoilc.mcap
      - ${out}/ddpilc.mcap
      - ${out}/metrics.parquet
      - pipeline/outputs/timeline.py
      - pipeline/outputs/blueprint.py
      - pipeline/outputs/palette.py
      - pipeline/store/rundir.py
      - pipeline/store/reading.py
      - pipeline/analysis/restore.py
    outs:
      - ${out}/run.rrd
  sweep:
    # one run per seed (sweep.seeds) and grid point (sweep.grid) on a local Dask
    # cluster, then the statistics and figures, all in sweep.out; not cached
    # (a sweep of 64 runs is about 470 MB).  DVC deletes it before re-running
    # the stage, so any change it depends on re-does every run (64 seeds: ~7 min);
    # sweep.workers is not declared: the cluster size does not change the result
    cmd: python -m pipeline sweep --no-progress
    deps:
      - pipeline
      - stages
    params:
      - seed
      - trials
      - N
      - designs
      - plant
      - reference
      - initial_input
      - measurement
      - uncertainty
      - update
      - analysis
      - poilc
      - ptype
      - ddoilc
      - ddpilc
      - sweep.seeds
      - sweep.grid
      - sweep.out
    outs:
      - ${sweep.out}:
          cache: false
